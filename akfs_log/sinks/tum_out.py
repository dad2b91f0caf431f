"""Writes TUM RGB-D benchmark folders: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``,
``groundtruth.txt`` (three ``#`` comment lines each), ``camera.json`` and, where asked (the
export), ``associations.txt`` (one colour-depth pair a line, as TUM's associate.py writes it).

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..errors import ProcessingError
from ..frames import CameraModel, matrix_quaternion

DEPTH_FACTOR = 5000.0


class DepthUnits:
    """Metres as 16-bit depth at ``per_metre`` units (TUM 5000, nerfstudio 1000), counting what
    16 bits cannot hold (beyond 65535 / per_metre: 13.107 m for TUM): such a pixel is written 0,
    no depth, as every reader of these formats takes it, never clipped to a wrong distance."""

    def __init__(self, per_metre: float) -> None:
        self.per_metre, self.beyond, self.frames_beyond = per_metre, 0, 0

    def __call__(self, metres: np.ndarray) -> np.ndarray:
        units = np.rint(np.nan_to_num(metres, nan=0.0, posinf=0.0, neginf=0.0) * self.per_metre)
        too_far = units > 65535
        if too_far.any():
            self.beyond += int(np.count_nonzero(too_far))
            self.frames_beyond += 1
            units[too_far] = 0
        return np.clip(units, 0, 65535).astype(np.uint16)

    def report(self, what: str) -> str | None:
        """The warning a user needs, or None when everything fitted."""
        if not self.beyond:
            return None
        return (
            f"{self.beyond} depth pixels in {self.frames_beyond} keyframes lie beyond "
            f"{65535 / self.per_metre:.3f} m, the farthest {what}'s 16-bit depth at "
            f"{self.per_metre:g} per metre holds: written as 0 (no depth)"
        )


def stamp_text(seconds: float) -> str:
    """Seconds with exactly six decimals, from whole microseconds (as the TUM lists write them)."""
    micros = round(seconds * 1e6)
    return f"{micros // 1_000_000}.{micros % 1_000_000:06d}"


def pose_line(t: float | str, xyz, quat) -> str:
    """One groundtruth.txt line: ``t tx ty tz qx qy qz qw`` (unit quaternion, x y z w); a float
    ``t`` is written with four decimals like the benchmark's own files."""
    x, y, z = xyz
    q = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    t = t if isinstance(t, str) else f"{t:.4f}"
    return f"{t} {x:.9f} {y:.9f} {z:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"


def pose_line_of(t: float | str, pose: np.ndarray) -> str:
    return pose_line(t, pose[:3, 3], matrix_quaternion(pose[:3, :3]))


def write_png(path: Path, image: np.ndarray) -> None:
    """Encodes in memory and writes with Python, so a full disk is an OSError (ENOSPC) like any
    other write, not a libpng message on stderr."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ProcessingError(f"PNG encoding of {path.name} failed")
    path.write_bytes(data.tobytes())


class TumWriter:
    """Collects images into ``root`` and the lists in memory; :meth:`finish` writes the lists."""

    def __init__(self, root: Path, origin: str, associations: bool = False) -> None:
        self.root = Path(root)
        self.associations = associations  # also associations.txt (TUM's associate.py output)
        (self.root / "rgb").mkdir(parents=True, exist_ok=True)
        (self.root / "depth").mkdir(parents=True, exist_ok=True)
        header = f"# file: '{origin}'\n"
        self.rgb_lines = ["# color images\n", header, "# timestamp filename\n"]
        self.depth_lines = ["# depth maps\n", header, "# timestamp filename\n"]
        self.pair_lines = [
            "# colour and depth pairs\n",
            header,
            "# rgb_timestamp rgb_filename depth_timestamp depth_filename\n",
        ]
        self.gt_lines = [
            "# ground truth trajectory\n",
            header,
            "# timestamp tx ty tz qx qy qz qw\n",
        ]

    def add(
        self, rgb_stamp: str, rgb: np.ndarray | bytes, depth_stamp: str, depth16: np.ndarray
    ) -> None:
        """``rgb``: HxWx3 RGB uint8, or the bytes of a PNG to store as they are."""
        path = self.root / "rgb" / f"{rgb_stamp}.png"
        if isinstance(rgb, bytes):
            path.write_bytes(rgb)
        else:
            write_png(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        write_png(self.root / "depth" / f"{depth_stamp}.png", depth16)
        self.rgb_lines.append(f"{rgb_stamp} rgb/{rgb_stamp}.png\n")
        self.depth_lines.append(f"{depth_stamp} depth/{depth_stamp}.png\n")
        self.pair_lines.append(
            f"{rgb_stamp} rgb/{rgb_stamp}.png {depth_stamp} depth/{depth_stamp}.png\n"
        )

    def add_pose(self, line: str) -> None:
        self.gt_lines.append(line)

    def finish(self, camera: CameraModel, depth_scale: float = DEPTH_FACTOR) -> None:
        (self.root / "rgb.txt").write_text("".join(self.rgb_lines))
        (self.root / "depth.txt").write_text("".join(self.depth_lines))
        (self.root / "groundtruth.txt").write_text("".join(self.gt_lines))
        if self.associations:
            (self.root / "associations.txt").write_text("".join(self.pair_lines))
        info = {
            "width": camera.width,
            "height": camera.height,
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
            "distortion": list(camera.distortion) if camera.distortion else None,
            "depth_scale": depth_scale,
        }
        (self.root / "camera.json").write_text(json.dumps(info, indent=2) + "\n")
