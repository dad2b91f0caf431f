"""What ``process`` records of a run: the output's ``akfs`` metadata record (docs/OUTPUT.md) and
the summary it returns, prints and writes as JSON.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import __version__
from ..converters import FrameSource
from ..selection.base import Decision, Plan, Selector
from .specs import OutputOptions
from .text import path_size, size_text, value_text


@dataclass
class ProcessSummary:
    input: str
    output: str
    strategy: str
    frames: int
    keyframes: int
    kfcr: float
    skipped: dict[str, int]
    wall_seconds: float
    frames_per_second: float
    input_bytes: int
    output_bytes: int
    keyframes_only: bool
    annotations_only: bool = False
    keyframes_by_reason: dict[str, int] = field(default_factory=dict)
    keyframe_indices: list[int] = field(default_factory=list)
    keyframe_timestamps_ns: list[int] = field(default_factory=list)
    salvaged: str | None = None  # with allow_truncated: what could be copied of a damaged input
    # an offline plan's predicted cost of a dropped frame: the worst, the mean, the bound asked
    frame_cost: dict[str, float | None] | None = None
    poses: str | None = None  # where the poses were estimated: how (RGB-D odometry)
    reencoded: str | None = None  # keyframes only, video colour: what became of its frames
    # of wall_seconds, compiling kernels (a first run after an install): frames_per_second
    # leaves it out
    compile_seconds: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def _kind(self) -> str:
        if self.annotations_only:
            return " (annotations only)"
        return " (keyframes only)" if self.keyframes_only else ""

    def describe(self) -> list[tuple[str, str]]:
        """The summary in words, one (name, value) pair per line."""
        skipped, reasons = value_text(self.skipped), self.keyframes_by_reason
        sizes = f"input {size_text(self.input_bytes)} -> output {size_text(self.output_bytes)}"
        sizes += self._kind
        if self.reencoded and self.output_bytes > self.input_bytes:
            sizes += ", larger than the input: its video frames are kept as lossless images"
        return [
            ("output", self.output), ("frames", str(self.frames)),
            ("keyframes", f"{self.keyframes}" + (f" ({value_text(reasons)})" if reasons else "")),
            ("KFCR", f"{self.kfcr:.1f} %"),
            ("skipped", skipped),
            ("wall time", self._wall()),
            ("sizes", sizes),
        ] + ([("salvaged", self.salvaged)] if self.salvaged else []) + self._cost() + (
            [("poses", self.poses)] if self.poses else []
        ) + ([("re-encoded", self.reencoded)] if self.reencoded else [])  # fmt: skip

    def _wall(self) -> str:
        rate = f"{self.frames_per_second:.1f} frames/s"
        if self.compile_seconds < 0.05:
            return f"{self.wall_seconds:.2f} s ({rate})"
        return (
            f"{self.wall_seconds:.2f} s, {self.compile_seconds:.1f} s of it compiling kernels "
            f"(first run only; {rate} without it)"
        )

    def _cost(self) -> list[tuple[str, str]]:
        c = self.frame_cost
        if c is None or c["worst"] is None or c["mean"] is None:
            return []
        bound = "" if c["bound"] is None else f" (at most {c['bound']:.4g} asked)"
        return [("frame cost", f"worst {c['worst']:.4g}, mean {c['mean']:.4g}{bound}")]


def run_metadata(
    input_path: Path,
    source: FrameSource,
    selector: Selector,
    params: Mapping[str, object] | None,
    decisions: list[Decision],
    output: OutputOptions,
) -> dict[str, str]:
    """The output's ``akfs`` metadata record (docs/OUTPUT.md)."""
    keyframes = sum(d.is_keyframe for d in decisions)
    kfcr = 100.0 * (1 - keyframes / len(decisions)) if decisions else 0.0
    skipped = dict(source.skipped)
    metadata = {
        "tool": "akfs-log",
        "version": __version__,
        "input": input_path.name,
        "input_format": source.format_name,
        "strategy": selector.name,
        "frames": str(len(decisions)),
        "keyframes": str(keyframes),
        "skipped": str(sum(skipped.values())),
        "skipped_by_reason": json.dumps(skipped),
        "kfcr": f"{kfcr:.4f}",
        "keyframes_only": str(output.keyframes_only).lower(),
    }
    config = getattr(selector, "config", None)
    if config is not None:
        metadata.update({f"param.{k}": str(v) for k, v in config.as_dict().items()})
    for k, v in (params or {}).items():
        metadata[f"param.{k}"] = str(v)
    if output.annotations_only:
        metadata["annotations_only"] = "true"
    if poses := estimated_poses(source):
        metadata["poses_estimated"] = poses
    return metadata


def run_summary(
    input_path: Path,
    out: Path,
    written: Path,
    output: OutputOptions,
    source: FrameSource,
    selector: Selector,
    decisions: list[Decision],
    start: float,
) -> ProcessSummary:
    from ..jit import compile_seconds  # (numba: every run that selects has imported it)

    keyframes = [d for d in decisions if d.is_keyframe]
    seconds = time.perf_counter() - start
    compiling = min(compile_seconds(start), seconds)
    working = seconds - compiling
    return ProcessSummary(
        str(input_path),
        str(out),
        selector.name,
        len(decisions),
        len(keyframes),
        100.0 * (1 - len(keyframes) / len(decisions)) if decisions else 0.0,
        dict(source.skipped),
        seconds,
        len(decisions) / working if working > 0 else 0.0,
        path_size(input_path),
        path_size(written),
        output.keyframes_only,
        output.annotations_only,
        dict(Counter(str(d.reason) for d in keyframes)),
        [d.frame_index for d in keyframes],
        [d.timestamp_ns for d in keyframes],
        frame_cost=plan_cost(selector),
        poses=estimated_poses(source),
        compile_seconds=compiling,
    )


def estimated_poses(source: FrameSource) -> str | None:
    """How the poses were estimated, where the log had none (None: read from the log)."""
    return getattr(source, "pose_source", None) if getattr(source, "estimated", False) else None


def plan_cost(selector: Selector) -> dict[str, float | None] | None:
    """An offline strategy's predicted cost of a dropped frame: ``worst``, ``mean`` and the
    ``bound`` it was asked (None for a strategy without a plan)."""
    plan = getattr(selector, "plan", None)
    if not isinstance(plan, Plan):
        return None
    finite = lambda x: x if math.isfinite(x) else None  # noqa: E731
    return {"worst": finite(plan.worst), "mean": finite(plan.mean), "bound": plan.bound}
