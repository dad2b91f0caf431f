"""The keyframes of a log in one call, for a notebook or a training script: ``akfs_log.select``.

It runs what ``akfs-log process`` runs to decide (the same strategy, budget matching and plan),
without writing anything: the keyframes, each frame's cost and the figures a summary holds.

May import converters, selection and the frame model; never click or rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..converters import FrameSource, SourceOptions, open_source
from ..errors import ConfigError, InputError
from ..frames import Frame
from ..progress import NO_PROGRESS, Progress
from ..selection.base import SelectorConfig
from ..selection.registry import DEFAULT_STRATEGY, StrategySpec
from ..selection.registry import strategy as registered
from .select import build_selector, prefetch


@dataclass(frozen=True)
class Selection:
    """What a selection kept, frame by frame.

    ``frame_indices``, ``timestamps_ns`` and ``frame_costs`` hold one entry a frame, in order:
    a keyframe's cost is 0, a dropped frame's what its keyframes leave unexplained (the default
    strategy: the plan's cost of explaining it from its two keyframes; the online strategies:
    the error against the keyframe it was compared with)."""

    keyframe_indices: list[int]
    keyframe_timestamps_ns: list[int]
    frame_indices: list[int]
    timestamps_ns: list[int]
    frame_costs: list[float]
    strategy: str
    params: dict[str, float | int]
    skipped: dict[str, int] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.frame_indices)

    @property
    def kfcr(self) -> float:
        """The keyframe compression ratio: dropped frames, in percent of all."""
        return 100.0 * (1 - len(self.keyframe_indices) / self.frames) if self.frames else 0.0

    @property
    def summary(self) -> dict[str, Any]:
        """The figures ``process`` prints of a run: counts, KFCR, the worst dropped frame's cost
        and the mean over dropped frames, the strategy and its parameters, what was skipped."""
        kept = set(self.keyframe_indices)
        dropped = [c for i, c in zip(self.frame_indices, self.frame_costs, strict=True)
                   if i not in kept]  # fmt: skip
        return {
            "frames": self.frames,
            "keyframes": len(self.keyframe_indices),
            "kfcr": self.kfcr,
            "worst_frame_cost": max(dropped, default=0.0),
            "mean_frame_cost": sum(dropped) / len(dropped) if dropped else 0.0,
            "strategy": self.strategy,
            "params": dict(self.params),
            "skipped": dict(self.skipped),
        }


def select(
    source: str | Path | Iterable[Frame],
    *,
    keyframes: int | None = None,
    target_kfcr: float | None = None,
    max_frame_error: float | None = None,
    strategy: str = DEFAULT_STRATEGY,
    config: SelectorConfig | None = None,
    progress: Progress = NO_PROGRESS,
    **source_options: Any,
) -> Selection:
    """The keyframes ``strategy`` (the default: the offline optimum) keeps of ``source``: a log
    or a dataset folder (read as ``process`` reads it; ``source_options`` are
    :class:`~akfs_log.converters.SourceOptions` fields, e.g. ``rgb_topic``), or frames
    (:class:`~akfs_log.Frame`, kept in memory for the two passes).

    A budget is one of ``keyframes`` (a count), ``target_kfcr`` (percent of frames dropped) or
    ``max_frame_error`` (the fewest keyframes that keep every frame's cost under it; the default
    strategy only); none: the strategy's own defaults. Bad options are a
    :class:`~akfs_log.ConfigError`, a bad input an :class:`~akfs_log.InputError`."""
    params = {"max_frame_error": max_frame_error} if max_frame_error is not None else {}
    spec = StrategySpec(
        strategy, params, config or SelectorConfig(), keyframes=keyframes, target_kfcr=target_kfcr
    )
    opened: list[FrameSource] = []  # the sources read, the last of which is the selection's
    open_frames = _opener(source, source_options, opened)
    selector, resolved = build_selector(spec, open_frames, False, progress)
    offline = registered(spec.name).offline
    indices: list[int] = []
    stamps: list[int] = []
    keys: list[int] = []
    key_stamps: list[int] = []
    costs: dict[int, float] = {}
    frames = open_frames()
    progress.begin(f"select ({spec.name})", getattr(frames, "length", lambda: None)())
    for frame, decision in selector.decisions(prefetch(frames)):
        indices.append(frame.index)
        stamps.append(frame.timestamp_ns)
        if decision.is_keyframe:
            keys.append(decision.frame_index)
            key_stamps.append(decision.timestamp_ns)
        if offline:  # the plan settles its frames' costs as their next keyframes come
            costs.update((c.frame_index, float(c.cost)) for c in decision.costs)
        else:
            costs[decision.frame_index] = 0.0 if decision.is_keyframe else float(decision.error)
        progress.step(keyframe=decision.is_keyframe)
    if not indices:
        raise InputError(f"{_name(source)}: no usable frames to select from")
    skipped = Counter(getattr(opened[-1], "skipped", {})) if opened else Counter()
    return Selection(
        keys, key_stamps, indices, stamps, [costs.get(i, 0.0) for i in indices], spec.name,
        dict(resolved), dict(skipped),
    )  # fmt: skip


def _name(source: object) -> str:
    return str(source) if isinstance(source, str | Path) else "the frames given"


def _opener(
    source: str | Path | Iterable[Frame], options: dict[str, Any], opened: list[FrameSource]
) -> Callable[[], Iterable[Frame]]:
    """What reads ``source`` again for each pass: the log opened anew, or the frames kept."""
    if isinstance(source, str | Path):
        fields = {f.name for f in dataclasses.fields(SourceOptions)}
        unknown = sorted(set(options) - fields)
        if unknown:
            raise ConfigError(
                f"unknown source option {', '.join(map(repr, unknown))}; the options are the "
                f"fields of SourceOptions: {', '.join(sorted(fields))}"
            )
        path, chosen = Path(source), SourceOptions(**options)

        def read() -> Iterable[Frame]:
            opened.append(open_source(path, chosen))
            return opened[-1]

        return read
    if options:
        raise ConfigError("source options apply to a path; frames given are read as they are")
    kept = list(source)
    return lambda: kept
