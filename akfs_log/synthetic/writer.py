"""Writes a rendered scene as a TUM RGB-D benchmark folder, plus camera.json and truth/.

Layout (as the real dataset): ``rgb/<stamp>.png`` (8-bit RGB), ``depth/<stamp>.png`` (16-bit,
value / 5000 = metres, 0 = no data), ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (three ``#``
comment lines each; ground truth at 100 Hz on its own clock, spanning the images). Extras:
``camera.json`` (intrinsics, depth scale) and ``truth/`` (``masks/<index>.png`` dynamic-object
masks, ``labels.csv`` per-frame phase, ``scene.json`` the scene description). The folder is built
beside ``out_dir`` and renamed into place, so an interrupted run leaves nothing behind.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import ConfigError, ProcessingError
from .scene import DEPTH_FACTOR, DEPTH_MAX, DEPTH_MIN, IMAGE_NOISE, RenderedFrame, Renderer

GT_RATE = 100.0
GT_CLOCK_OFFSET = 0.0037  # s: the mocap clock does not tick in step with the camera


def _stamp(seconds: float) -> str:
    micros = round(seconds * 1e6)
    return f"{micros // 1_000_000}.{micros % 1_000_000:06d}"


def _pose_line(t: float, xyz, quat) -> str:
    """One groundtruth.txt line: ``t tx ty tz qx qy qz qw`` (unit quaternion, x y z w)."""
    x, y, z = xyz
    q = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return f"{t:.4f} {x:.6f} {y:.6f} {z:.6f} {q[0]:.6f} {q[1]:.6f} {q[2]:.6f} {q[3]:.6f}\n"


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise ProcessingError(f"could not write {path}")


def write_tum_folder(renderer: Renderer, out_dir: Path, seed: int, force: bool = False,
                     progress: Callable[[RenderedFrame], None] | None = None) -> Path:
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise ConfigError(f"{out_dir} already exists; pass --force to replace it")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        _write(renderer, tmp, seed, progress)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _write(renderer: Renderer, root: Path, seed: int,
           progress: Callable[[RenderedFrame], None] | None) -> None:
    scene, cam = renderer.scene, renderer.camera
    for sub in ("rgb", "depth", "truth/masks"):
        (root / sub).mkdir(parents=True)
    header = "# file: 'akfs-log synth {}'\n".format(scene.name)
    rgb_lines = ["# color images\n", header, "# timestamp filename\n"]
    depth_lines = ["# depth maps\n", header, "# timestamp filename\n"]
    labels = ["index,rgb_timestamp,depth_timestamp,phase,dynamic_fraction\n"]
    first = last = None
    for item in renderer:
        f = item.frame
        rgb_t = _stamp(f.timestamp_ns / 1e9)
        depth_t = _stamp(item.depth_time)
        _write_png(root / "rgb" / f"{rgb_t}.png", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
        _write_png(root / "depth" / f"{depth_t}.png", item.depth_png)
        _write_png(root / "truth" / "masks" / f"{f.index:06d}.png",
                   item.dynamic_mask.astype(np.uint8) * 255)
        rgb_lines.append(f"{rgb_t} rgb/{rgb_t}.png\n")
        depth_lines.append(f"{depth_t} depth/{depth_t}.png\n")
        labels.append(f"{f.index},{rgb_t},{depth_t},{item.phase},{item.dynamic_mask.mean():.6f}\n")
        first = f.timestamp_ns / 1e9 if first is None else first
        last = f.timestamp_ns / 1e9
        if progress is not None:
            progress(item)
    gt_lines = ["# ground truth trajectory\n", header, "# timestamp tx ty tz qx qy qz qw\n"]
    if scene.ground_truth is not None:  # a real trajectory: publish its own samples
        for row in scene.ground_truth:
            gt_lines.append(_pose_line(row[0], row[1:4], row[4:8]))
    else:
        t = np.arange(first - 0.05 + GT_CLOCK_OFFSET, last + 0.05, 1.0 / GT_RATE)
        for ts in t:
            pose = scene.pose_at(ts - scene.start_time)
            gt_lines.append(_pose_line(ts, pose[:3, 3], Rotation.from_matrix(pose[:3, :3]).as_quat()))
    (root / "rgb.txt").write_text("".join(rgb_lines))
    (root / "depth.txt").write_text("".join(depth_lines))
    (root / "groundtruth.txt").write_text("".join(gt_lines))
    (root / "truth" / "labels.csv").write_text("".join(labels))
    camera = {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx,
              "cy": cam.cy, "distortion": None, "depth_scale": DEPTH_FACTOR}
    (root / "camera.json").write_text(json.dumps(camera, indent=2) + "\n")
    description = {
        "scene": scene.name, "seed": seed, "frames": len(scene.times),
        "size": [cam.width, cam.height], "fps": round(1 / np.median(np.diff(scene.times)), 3)
        if len(scene.times) > 1 else None,
        "noise": renderer.noise, "motion_blur": renderer.motion_blur,
        "image_noise_std": IMAGE_NOISE if renderer.noise else 0.0,
        "depth_noise": "sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m" if renderer.noise else None,
        "depth_valid_range_m": [DEPTH_MIN, DEPTH_MAX],
        "room": list(scene.room), "world_from_room": scene.world_from_room.tolist(),
        **scene.description,
    }
    (root / "truth" / "scene.json").write_text(json.dumps(description, indent=2) + "\n")
