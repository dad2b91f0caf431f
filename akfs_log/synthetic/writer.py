"""Writes a rendered scene as a TUM RGB-D benchmark folder, plus camera.json and truth/.

Layout (as the real dataset): ``rgb/<stamp>.png`` (8-bit RGB), ``depth/<stamp>.png`` (16-bit,
value / 5000 = metres, 0 = no data), ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (three ``#``
comment lines each; ground truth at 100 Hz on its own clock, spanning the images). Extras:
``camera.json`` (intrinsics, depth scale) and ``truth/`` (``masks/<index>.png`` dynamic-object
masks, ``labels.csv`` per-frame phase, ``scene.json`` the scene description). The folder is built
beside ``out_dir`` and renamed into place, so an interrupted run leaves nothing behind.

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..progress import NO_PROGRESS, Progress
from ..sinks.atomic import atomic_dir
from ..sinks.tum_out import TumWriter, pose_line, pose_line_of, stamp_text, write_png
from .scene import DEPTH_FACTOR, DEPTH_MAX, DEPTH_MIN, IMAGE_NOISE, RenderedFrame, Renderer

GT_RATE = 100.0
GT_CLOCK_OFFSET = 0.0037  # s: the mocap clock does not tick in step with the camera


def write_tum_folder(
    renderer: Renderer,
    out_dir: Path,
    seed: int,
    force: bool = False,
    progress: Progress = NO_PROGRESS,
) -> Path:
    with atomic_dir(out_dir, force, f"akfs-log synth {renderer.scene.name}") as tmp:
        _write(renderer, tmp, seed, progress)
    return Path(out_dir)


def _write(renderer: Renderer, root: Path, seed: int, progress: Progress) -> None:
    folder = RenderedFolder(renderer, root, seed)
    for item in renderer:
        folder.add(item)
        progress.step()
    folder.finish()


class RenderedFolder:
    """The TUM folder of a renderer's frames, written frame by frame (:meth:`add`), then the
    ground truth, camera.json and truth/ (:meth:`finish`)."""

    def __init__(self, renderer: Renderer, root: Path, seed: int) -> None:
        self.renderer, self.root, self.seed = renderer, root, seed
        self.tum = TumWriter(root, f"akfs-log synth {renderer.scene.name}")
        (root / "truth" / "masks").mkdir(parents=True)
        self.labels = ["index,rgb_timestamp,depth_timestamp,phase,dynamic_fraction\n"]
        self.first: float | None = None
        self.last = 0.0

    def add(self, item: RenderedFrame) -> None:
        f = item.frame
        rgb_t = stamp_text(f.timestamp_ns / 1e9)
        depth_t = stamp_text(item.depth_time)
        self.tum.add(rgb_t, f.rgb, depth_t, item.depth_png)
        write_png(
            self.root / "truth" / "masks" / f"{f.index:06d}.png",
            item.dynamic_mask.astype(np.uint8) * 255,
        )
        phase, dynamic = item.phase, item.dynamic_mask.mean()
        self.labels.append(f"{f.index},{rgb_t},{depth_t},{phase},{dynamic:.6f}\n")
        self.first = f.timestamp_ns / 1e9 if self.first is None else self.first
        self.last = f.timestamp_ns / 1e9

    def finish(self) -> None:
        renderer, root, seed, tum = self.renderer, self.root, self.seed, self.tum
        scene, cam = renderer.scene, renderer.camera
        if scene.ground_truth is not None:  # a real trajectory: publish its own samples
            for row in scene.ground_truth:
                tum.add_pose(pose_line(row[0], row[1:4], row[4:8]))
        else:
            assert self.first is not None, "a scene has at least one frame"
            end = self.last + 0.05
            for ts in np.arange(self.first - 0.05 + GT_CLOCK_OFFSET, end, 1.0 / GT_RATE):
                tum.add_pose(pose_line_of(ts, scene.pose_at(ts - scene.start_time)))
        tum.finish(cam, DEPTH_FACTOR)
        (root / "truth" / "labels.csv").write_text("".join(self.labels))
        description = {
            "scene": scene.name,
            "seed": seed,
            "frames": len(scene.times),
            "size": [cam.width, cam.height],
            "fps": round(1 / np.median(np.diff(scene.times)), 3) if len(scene.times) > 1 else None,
            "noise": renderer.noise,
            "motion_blur": renderer.motion_blur,
            "image_noise_std": IMAGE_NOISE if renderer.noise else 0.0,
            "depth_noise": "sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m" if renderer.noise else None,
            "depth_valid_range_m": [DEPTH_MIN, DEPTH_MAX],
            "room": list(scene.room),
            "world_from_room": scene.world_from_room.tolist(),
            **scene.description,
        }
        (root / "truth" / "scene.json").write_text(json.dumps(description, indent=2) + "\n")
