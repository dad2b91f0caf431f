"""Training-ready exports of keyframes: nerfstudio, COLMAP (text model) and a CSV of decisions.

Conventions (docs/OUTPUT.md, "Exports"):

* Principal points: akfs-log (OpenCV) puts the centre of the top-left pixel at (0, 0); COLMAP and
  nerfstudio at (0.5, 0.5), so both get ``cx + 0.5``, ``cy + 0.5``.
* nerfstudio's ``transform_matrix`` is camera-to-world in the OpenGL/Blender convention (x right,
  y up, z backwards): the optical-frame pose times ``diag(1, -1, -1, 1)``. Depth is a 16-bit PNG
  in millimetres (nerfstudio's default ``depth_unit_scale_factor`` of 1e-3).
* COLMAP's ``images.txt`` holds world-to-camera rotations (``QW QX QY QZ``) and translations.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..frames import CameraModel, Frame, matrix_quaternion
from .tum_out import DepthUnits, write_png

OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
MM = 1000.0  # nerfstudio depth PNG units per metre


def image_bytes(frame: Frame) -> tuple[bytes, str]:
    """The colour image as the input stored it when PNG or JPEG (no re-encoding), else a PNG;
    and its file extension."""
    encoded = frame.source.rgb_encoded if frame.source else None
    if encoded is not None and encoded.encoding in ("png", "jpeg", "jpg"):
        return encoded.data, "png" if encoded.encoding == "png" else "jpg"
    ok, buf = cv2.imencode(".png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    assert ok, "PNG encoding of an RGB image cannot fail"
    return buf.tobytes(), "png"


def _distortion(camera: CameraModel) -> tuple[float, float, float, float, float]:
    d = tuple(camera.distortion or ()) + (0.0,) * 5
    return d[0], d[1], d[2], d[3], d[4]


class NerfstudioWriter:
    """``transforms.json`` with ``images/`` and ``depth/`` beside it."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        (self.root / "images").mkdir(parents=True, exist_ok=True)
        (self.root / "depth").mkdir(parents=True, exist_ok=True)
        self.frames: list[dict] = []
        self.depth_units = DepthUnits(MM)

    def add(self, frame: Frame, record: dict) -> None:
        name = f"frame_{len(self.frames) + 1:05d}"
        data, ext = image_bytes(frame)
        (self.root / "images" / f"{name}.{ext}").write_bytes(data)
        write_png(self.root / "depth" / f"{name}.png", self.depth_units(frame.depth))
        self.frames.append(
            {
                "file_path": f"images/{name}.{ext}",
                "depth_file_path": f"depth/{name}.png",
                "transform_matrix": (frame.pose @ OPENGL_FROM_OPENCV).tolist(),
                "akfs_frame_index": frame.index,
                "akfs_timestamp_ns": frame.timestamp_ns,
            }
        )

    def finish(self, camera: CameraModel) -> None:
        k1, k2, p1, p2, k3 = _distortion(camera)
        transforms = {
            "camera_model": "OPENCV",
            "fl_x": camera.fx,
            "fl_y": camera.fy,
            "cx": camera.cx + 0.5,
            "cy": camera.cy + 0.5,
            "w": camera.width,
            "h": camera.height,
            "k1": k1,
            "k2": k2,
            "k3": k3,
            "p1": p1,
            "p2": p2,
            "depth_unit_scale_factor": 1.0 / MM,
            "frames": self.frames,
        }
        (self.root / "transforms.json").write_text(json.dumps(transforms, indent=2) + "\n")


class ColmapWriter:
    """A COLMAP text model in ``sparse/0`` (``cameras.txt``, ``images.txt``, an empty
    ``points3D.txt``) and the images in ``images/``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        (self.root / "images").mkdir(parents=True, exist_ok=True)
        self.lines = [
            "# Image list with two lines of data per image:\n",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
        ]
        self.count = 0

    def add(self, frame: Frame, record: dict) -> None:
        self.count += 1
        data, ext = image_bytes(frame)
        name = f"frame_{self.count:05d}.{ext}"
        (self.root / "images" / name).write_bytes(data)
        rot = frame.pose[:3, :3].T  # world -> camera
        t = -rot @ frame.pose[:3, 3]
        x, y, z, w = matrix_quaternion(rot)
        q = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
        values = " ".join(f"{v:.12g}" for v in (*q, *t))
        self.lines += [f"{self.count} {values} 1 {name}\n", "\n"]

    def finish(self, camera: CameraModel) -> None:
        sparse = self.root / "sparse" / "0"
        sparse.mkdir(parents=True, exist_ok=True)
        c = camera
        pinhole = f"{c.fx:.12g} {c.fy:.12g} {c.cx + 0.5:.12g} {c.cy + 0.5:.12g}"
        k1, k2, p1, p2, k3 = _distortion(c)
        if c.distortion is None or not any((k1, k2, p1, p2, k3)):
            model = f"1 PINHOLE {c.width} {c.height} {pinhole}"
        elif k3 == 0:
            model = (
                f"1 OPENCV {c.width} {c.height} {pinhole} {k1:.12g} {k2:.12g} {p1:.12g} {p2:.12g}"
            )
        else:
            model = (
                f"1 FULL_OPENCV {c.width} {c.height} {pinhole} {k1:.12g} {k2:.12g} {p1:.12g} "
                f"{p2:.12g} {k3:.12g} 0 0 0"
            )
        header = "# Camera list with one line of data per camera:\n"
        (sparse / "cameras.txt").write_text(header + model + "\n")
        (sparse / "images.txt").write_text("".join(self.lines))
        (sparse / "points3D.txt").write_text("# 3D point list: empty (poses from the log)\n")


CSV_COLUMNS = ("frame_index", "timestamp_ns", "reason", "error", "threshold", "tx", "ty", "tz",
               "qx", "qy", "qz", "qw")  # fmt: skip


class ExportWriter(Protocol):
    """What every export format implements (the TUM writer too, in ``app.export``)."""

    def add(self, frame: Frame, record: dict) -> None: ...

    def finish(self, camera: CameraModel) -> None: ...


class CsvWriter:
    """``keyframes.csv``: one row per keyframe, like PySceneDetect's stats file."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict] = []

    def add(self, frame: Frame, record: dict) -> None:
        qx, qy, qz, qw = matrix_quaternion(frame.pose[:3, :3])
        tx, ty, tz = frame.pose[:3, 3]
        pose = dict(zip(CSV_COLUMNS[5:], (tx, ty, tz, qx, qy, qz, qw), strict=True))
        self.rows.append(
            {
                "frame_index": record.get("frame_index", frame.index),
                "timestamp_ns": frame.timestamp_ns,
                "reason": record.get("reason", ""),
                "error": record.get("error", float("nan")),
                "threshold": record.get("threshold", float("nan")),
                **{k: f"{v:.9f}" for k, v in pose.items()},
            }
        )

    def finish(self, camera: CameraModel) -> None:
        with open(self.root / "keyframes.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
            writer.writeheader()
            writer.writerows(self.rows)


__all__ = ["ColmapWriter", "CsvWriter", "ExportWriter", "NerfstudioWriter", "image_bytes"]
