"""``convert``, ``inspect`` and ``synth``: frame streams in and out, no selection."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..converters import SourceOptions, open_source
from ..progress import NO_PROGRESS, Progress
from ..sinks.atomic import atomic_file, check_paths
from .specs import OutputOptions, SynthSpec


@dataclass(frozen=True)
class Written:
    """What a writing command wrote."""

    path: Path
    frames: int
    seconds: float
    skipped: dict[str, int]

    @property
    def skipped_text(self) -> str:
        return ", ".join(f"{k}: {v}" for k, v in self.skipped.items()) or "none"


def convert(
    input_path: Path,
    output: OutputOptions,
    source: SourceOptions | None = None,
    progress: Progress = NO_PROGRESS,
) -> Written:
    """``INPUT`` (any format) as one MCAP frame stream with Foxglove schemas."""
    from ..sinks.mcap_frames import write_frames

    out = Path(output.path)
    check_paths({"OUT": out}, [input_path], output.force)
    stream = open_source(input_path, source or SourceOptions())
    start = time.perf_counter()
    progress.begin(f"convert: {Path(input_path).name}", stream.length())
    with atomic_file(out) as tmp:
        n = write_frames(
            stream,
            tmp,
            output.compression,
            output.chunk_size,
            progress,
            metadata={"input": str(input_path), "format": stream.format_name},
        )
    return Written(out, n, time.perf_counter() - start, dict(stream.skipped))


def inspect(input_path: Path, source: SourceOptions | None = None) -> dict[str, Any]:
    """What akfs-log reads from ``input_path``: format, topics and roles, camera, poses, and the
    frames it would yield and skip."""
    stream = open_source(input_path, source or SourceOptions())
    info = stream.describe()
    frames, skipped = stream.preview()
    info["frames"] = frames
    info["skipped"] = dict(skipped)
    return info


def synth(
    out: Path, spec: SynthSpec, force: bool = False, progress: Progress = NO_PROGRESS
) -> Written:
    """Renders ``spec`` into a TUM-layout folder ``out`` with ground truth."""
    from ..synthetic import Renderer, build_scene, kinect_camera
    from ..synthetic.writer import write_tum_folder

    check_paths({"OUT": Path(out)}, [spec.trajectory_dir, spec.trajectory, spec.stamps], force)
    options: dict[str, Path | None] = {}
    if spec.scene == "tum-fr1-xyz":
        options = {"trajectory_dir": spec.trajectory_dir}
    elif spec.scene == "trajectory":
        options = {"trajectory": spec.trajectory, "stamps": spec.stamps}
    scene = build_scene(spec.scene, spec.frames, **options)
    renderer = Renderer(
        scene,
        kinect_camera(*spec.width_height),
        seed=spec.seed,
        noise=spec.noise,
        motion_blur=spec.motion_blur,
    )
    start = time.perf_counter()
    progress.begin(f"synth: {spec.scene}", len(scene.times))
    write_tum_folder(renderer, out, spec.seed, force=force, progress=progress)
    return Written(Path(out), len(scene.times), time.perf_counter() - start, {})


__all__ = ["Written", "convert", "inspect", "synth"]
