"""What every selection strategy shares: its parameters, its decisions, its interface, and the
plan an offline strategy makes.

It imports only the frame model, the errors and the threshold's decay modes (nothing under
``selection/`` imports back here in a circle: an import-linter contract), and neither numba nor
OpenCV, so the command line and the specs can read the defaults without loading the kernels.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from ..errors import ConfigError
from ..fields import option
from ..frames import Frame
from .threshold import DECAY_MODES


@dataclass(frozen=True)
class SelectorConfig:
    """Parameters of the paper's selector (defaults: the paper's and the authors' code)."""

    alpha: float = option(0.7, "Weight of the photometric (L1) error.")
    beta: float = option(0.3, "Weight of the SSIM error.")
    window: int = option(5, "W: number of recent errors in the sliding window.")
    k: float = option(1.5, "Sensitivity: theta = max(theta0, mean + k * std).")
    decay: float = option(0.95, "gamma: post-selection decay factor.")
    decay_mode: str = option(
        "refractory",
        "'refractory' (authors' code) or 'paper' (Eq. 7 read literally).",
        choices=DECAY_MODES,
    )
    theta0: float = option(0.05, "Base threshold.")
    theta_init: float = option(0.15, "Threshold at the start of the warm-up.")
    scale: float = option(1.0, "Processing scale; 1.0 is exact, 0.5 runs the math at half size.")

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "k", "theta0", "theta_init"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"`{name}` must be a finite number >= 0, got {value!r}")
        for name in ("alpha", "beta"):  # weights of the hybrid error: fractions
            if getattr(self, name) > 1:
                raise ConfigError(f"`{name}` must be in [0, 1], got {getattr(self, name)!r}")
        if self.alpha == 0 and self.beta == 0:
            raise ConfigError("`alpha` and `beta` cannot both be 0: the error would always be 0")
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ConfigError(f"`window` must be an integer >= 1, got {self.window!r}")
        if not 0 < self.decay <= 1:
            raise ConfigError(f"`decay` must be in (0, 1], got {self.decay!r}")
        if self.decay_mode not in DECAY_MODES:
            raise ConfigError(
                f"`decay_mode` must be one of {', '.join(DECAY_MODES)}, got {self.decay_mode!r}"
            )
        if not 0 < self.scale <= 1:
            raise ConfigError(f"`scale` must be in (0, 1], got {self.scale!r}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class Reason(StrEnum):
    """Why a frame was, or was not, selected: a closed set (docs/OUTPUT.md lists it)."""

    FIRST = "first"  # the first frame of a run
    ERROR = "error>threshold"  # the paper's rule: e_t > theta_eff
    BELOW = "below-threshold"  # not selected
    NO_OVERLAP = "no-overlap"  # no pixel of the keyframe lands in the view
    LOW_OVERLAP = "low-overlap"  # adaptive+: co-visible fraction below min_overlap
    MAX_GAP = "max-gap"  # adaptive+: max_gap_frames or max_gap_s passed
    EVERY_N = "every-n"  # uniform
    INTERVAL = "interval"  # interval: dt seconds of log time passed
    MOTION = "motion"  # pose: moved or turned enough
    OVERLAP = "overlap"  # overlap: co-visible fraction below tau
    PLANNED = "planned"  # optimal: chosen by the budgeted programme over the whole log


@dataclass(frozen=True, eq=False)
class DebugImages:
    """Per-frame images for the Rerun recorder (only produced when asked for)."""

    current: np.ndarray  # gray I_t, float32 in [0, 1]
    warped: np.ndarray  # warped keyframe I^_k, 0 where invalid
    ssim_map: np.ndarray  # SSIM map (1 = identical)
    mask: np.ndarray  # valid mask M (bool)

    @property
    def residual(self) -> np.ndarray:
        """|I_t - I^_k| on M, 0 elsewhere."""
        return residual_map(self.current, self.warped, self.mask)

    @property
    def ssim(self) -> np.ndarray:
        """SSIM dissimilarity (1 - SSIM) / 2, in [0, 1]."""
        return dissimilarity(self.ssim_map)


def residual_map(current: np.ndarray, warped: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask, np.abs(current - warped), 0.0).astype(np.float32)


def dissimilarity(ssim_map: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.clip((1.0 - ssim_map) / 2.0, 0.0, 1.0).astype(np.float32)
    return out


@dataclass(frozen=True)
class FrameCost:
    """What an offline plan counted for one frame: the mean over its pixels of the error of
    explaining it from its keyframes (each pixel from the better of the two where both see it,
    the one that sees it where only one does, ``uncovered`` where neither does; the changed
    region from one of them as a whole), 0 for a keyframe; and ``change``, the fraction of its
    pixels in that changed region (where its two keyframes disagree about the scene: what the
    plan saw moving). A dropped frame's cost is known once its next keyframe is: it is settled
    by that keyframe's decision (after the last keyframe, by the frame's own)."""

    frame_index: int
    cost: float
    change: float = 0.0
    region: np.ndarray | None = field(default=None, compare=False, repr=False)  # analysis scale


@dataclass(frozen=True)
class KeyframeSaving:
    """What keeping one keyframe of a plan saved: the summed cost of the frames between its
    neighbouring keyframes with it and without it (``inf`` where it cannot go: the first frame,
    or a gap longer than the plan allows)."""

    previous: int | None  # frame index of the keyframe before it (None: it is the first)
    next: int | None  # ... after it (None: it is the last)
    cost_with: float
    cost_without: float
    price: float  # the penalty per keyframe the plan was found at

    @property
    def saving(self) -> float:
        return self.cost_without - self.cost_with

    def text(self) -> str:
        """What keeping the keyframe saved, in words."""
        if self.previous is None:
            return "the first frame: every plan keeps it"
        stretch = f"frames {self.previous}-{'end' if self.next is None else self.next}"
        if not math.isfinite(self.cost_without):
            return f"required: without it {stretch} would be a longer gap than the plan allows"
        return (
            f"saves {self.saving:.4g} ({stretch} cost {self.cost_with:.4g} with it, "
            f"{self.cost_without:.4g} without; price {self.price:.3g})"
        )


@dataclass(frozen=True)
class Decision:
    """One frame's selection decision and every figure that went into it."""

    frame_index: int
    timestamp_ns: int
    is_keyframe: bool
    reference_keyframe_index: int | None  # keyframe compared with (None for the first frame)
    error: float
    photo_error: float
    ssim_error: float
    threshold: float  # theta_eff, the value the error was compared with
    adaptive_threshold: float
    window_mean: float  # NaN during warm-up
    window_std: float  # NaN during warm-up
    refractory: float
    mask_ratio: float  # |M| / pixels
    reason: Reason
    detail: str = ""  # the figures behind the reason, e.g. "0.47 < 0.5" for low-overlap
    debug: DebugImages | None = field(default=None, compare=False, repr=False)
    # an offline plan's figures (empty for the other strategies): the frames whose plan cost this
    # decision settles, and for a keyframe what keeping it saved
    costs: tuple[FrameCost, ...] = ()
    saving: KeyframeSaving | None = None

    @property
    def reason_text(self) -> str:
        """``reason`` or ``reason (detail)``: what the annotated MCAP writes."""
        return f"{self.reason} ({self.detail})" if self.detail else str(self.reason)


@dataclass
class SelectionResult:
    """All decisions of a run."""

    decisions: list[Decision]

    @property
    def keyframe_indices(self) -> list[int]:
        return [d.frame_index for d in self.decisions if d.is_keyframe]

    @property
    def frames(self) -> int:
        return len(self.decisions)

    @property
    def keyframes(self) -> int:
        return sum(d.is_keyframe for d in self.decisions)

    @property
    def kfcr(self) -> float:
        """Keyframe compression ratio, ``100 * (1 - keyframes / frames)`` (the paper's KFCR)."""
        return 100.0 * (1.0 - self.keyframes / self.frames) if self.decisions else 0.0


class Selector:
    """The interface every selection strategy implements."""

    name = "selector"

    @property
    def mask(self) -> np.ndarray | None:
        """The valid mask M of the last update, for strategies that warp (else None)."""
        return None

    def reset(self) -> None:
        raise NotImplementedError

    def update(self, frame: Frame) -> Decision:
        raise NotImplementedError

    def decisions(self, frames: Iterable[Frame]) -> Iterator[tuple[Frame, Decision]]:
        """Reset, then ``(frame, decision)`` for every frame of ``frames`` in order: the one
        selection loop (``run``, ``process`` and ``view`` all go through it)."""
        self.reset()
        for frame in frames:
            yield frame, self.update(frame)

    def run(self, frames: Iterable[Frame]) -> SelectionResult:
        """Reset, then decide every frame of ``frames`` in order."""
        return SelectionResult([decision for _, decision in self.decisions(frames)])


class Analysis(Protocol):
    """What an offline strategy's pass over a log keeps: reusable for another budget over the
    same frames while its band (``gap``, the longest gap it scored) is wide enough."""

    gap: int


AnalysisT = TypeVar("AnalysisT", bound=Analysis)


@dataclass(frozen=True)
class Plan:
    """An offline strategy's keyframes for a whole log, and what its programme found."""

    keyframes: tuple[int, ...]  # positions in the stream
    frames: int
    indices: tuple[int, ...]  # the keyframes' frame indices
    price: float  # the penalty the plan was found at
    cost: float  # total cost of the dropped frames
    gap: int
    # per keyframe, the programme's cost of the frames between its neighbours with it and without
    # it (inf: it cannot go), see KeyframeSaving
    savings: tuple[tuple[float, float], ...] = ()
    worst: float = math.nan  # the costliest dropped frame's cost (0 if none is dropped)
    mean: float = math.nan  # the mean cost of a dropped frame (0 if none is dropped)
    bound: float | None = None  # the most a dropped frame may cost, if the plan was asked one

    def describe(self) -> str:
        """The plan in a few words (a planned keyframe's detail): its count, what it was found
        at, and what its dropped frames cost."""
        found = f"price {self.price:.3g}" if self.bound is None else f"bound {self.bound:.3g}"
        return (
            f"{len(self.keyframes)} of {self.frames}, {found}, frame cost worst "
            f"{self.worst:.3g} mean {self.mean:.3g}"
        )


class OfflineSelector(Selector, Generic[AnalysisT]):
    """A strategy that sees the whole log first: :meth:`analyse` (its pass over the frames and
    its plan), then the usual ``update`` per frame replays the plan (``Strategy.offline``)."""

    table: AnalysisT | None  # the last analysis, reusable for another budget
    plan: Plan | None

    def serves(self, table: AnalysisT | None, frames: int | None, target: int | None) -> bool:
        """Whether ``table`` (an earlier analysis of the same frames) can plan ``target``
        keyframes over ``frames`` without a new pass."""
        raise NotImplementedError

    def analyse(
        self,
        frames: Iterable[Frame],
        target: int | None = None,
        length: int | None = None,
        table: AnalysisT | None = None,
        on_frame: Callable[[], None] | None = None,
    ) -> Plan:
        """The pass over ``frames`` (``length`` of them, or an upper bound) and the plan for
        ``target`` keyframes; ``table`` reuses an earlier pass over the same frames."""
        raise NotImplementedError
