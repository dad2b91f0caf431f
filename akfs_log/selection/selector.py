"""Keyframe selectors. Every strategy shares the :class:`Selector` interface.

``update(frame) -> Decision`` decides online, one frame at a time; ``run(frames)`` resets and
decides a whole sequence. :class:`AdaptiveSelector` is the paper's method (Algorithms 1 and 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields

import cv2
import numpy as np

from ..errors import ConfigError
from ..frames import CameraModel, Frame
from .metrics import ErrorComputer, to_gray
from .threshold import DECAY_MODES, MomentumThreshold, ThresholdState
from .warp import Warper

REASON_FIRST = "first"
REASON_ERROR = "error>threshold"
REASON_NO_OVERLAP = "no-overlap"
REASON_BELOW = "below-threshold"


@dataclass(frozen=True)
class SelectorConfig:
    """Parameters of the adaptive selector (defaults: the paper's / the authors' code)."""

    alpha: float = 0.7  # weight of the photometric (L1) error
    beta: float = 0.3  # weight of the SSIM error
    window: int = 5  # W: errors in the sliding window
    k: float = 1.5  # sensitivity: theta = max(theta0, mu + k * sigma)
    decay: float = 0.95  # gamma: post-selection decay factor
    decay_mode: str = "refractory"  # "refractory" (authors' code) or "paper" (Eq. 7 literally)
    theta0: float = 0.05  # base threshold
    theta_init: float = 0.15  # threshold at the start of the warm-up
    scale: float = 1.0  # processing scale; 1.0 = exact, < 1 runs the math on downscaled frames

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "k", "theta0", "theta_init"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"--{name.replace('_', '-')} must be a finite number >= 0, got {value!r}")
        if self.alpha == 0 and self.beta == 0:
            raise ConfigError("--alpha and --beta cannot both be 0: the error would always be 0")
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ConfigError(f"--window must be an integer >= 1, got {self.window!r}")
        if not 0 < self.decay <= 1:
            raise ConfigError(f"--decay must be in (0, 1], got {self.decay!r}")
        if self.decay_mode not in DECAY_MODES:
            raise ConfigError(
                f"--decay-mode must be one of {', '.join(DECAY_MODES)}, got {self.decay_mode!r}"
            )
        if not 0 < self.scale <= 1:
            raise ConfigError(f"--scale must be in (0, 1], got {self.scale!r}")

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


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
    return np.clip((1.0 - ssim_map) / 2.0, 0.0, 1.0).astype(np.float32)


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
    reason: str  # "first", "error>threshold", "no-overlap", "below-threshold"
    debug: DebugImages | None = field(default=None, compare=False, repr=False)

    def as_dict(self) -> dict:
        out = asdict(self)
        out.pop("debug")
        return out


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

    def run(
        self, frames: Iterable[Frame], progress: Callable[[Decision], None] | None = None
    ) -> SelectionResult:
        """Reset, then decide every frame of ``frames`` in order."""
        self.reset()
        decisions = []
        for frame in frames:
            decision = self.update(frame)
            decisions.append(decision)
            if progress is not None:
                progress(decision)
        return SelectionResult(decisions)


@dataclass(frozen=True, eq=False)
class _Prepared:
    index: int
    gray: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    camera: CameraModel


def _prepare(frame: Frame, scale: float) -> _Prepared:
    rgb, depth, camera = frame.rgb, frame.depth, frame.camera
    if scale != 1.0:
        camera = camera.scaled(scale)
        size = (camera.width, camera.height)
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT)
    return _Prepared(frame.index, to_gray(rgb), np.ascontiguousarray(depth, np.float32),
                     frame.pose, camera)


class AdaptiveSelector(Selector):
    """The paper's momentum-aware adaptive keyframe selector.

    ``keep_debug=True`` attaches :class:`DebugImages` to every decision (costs time and memory;
    meant for the Rerun recorder).
    """

    name = "adaptive"
    use_poses = True  # False: compare with the keyframe as it is (plain frame differencing)

    def __init__(self, config: SelectorConfig | None = None, keep_debug: bool = False) -> None:
        self.config = config or SelectorConfig()
        self.keep_debug = keep_debug
        self._warper = Warper()
        self._errors = ErrorComputer()
        self._threshold = self._make_threshold()
        self.reset()

    def _make_threshold(self):
        c = self.config
        return MomentumThreshold(c.theta0, c.theta_init, c.window, c.k, c.decay, c.decay_mode)

    def reset(self) -> None:
        self._keyframe: _Prepared | None = None
        self._first_mask: np.ndarray | None = None
        self._threshold.reset()

    @property
    def mask(self) -> np.ndarray:
        """The valid mask M of the last update (all valid for the first frame); a view that the
        next update overwrites."""
        if self._first_mask is not None:
            return self._first_mask
        return self._warper.mask

    def update(self, frame: Frame) -> Decision:
        cur = _prepare(frame, self.config.scale)
        key = self._keyframe
        self._first_mask = None
        if key is None:
            self._keyframe = cur
            self._keyframe_time = frame.timestamp_ns
            self._first_mask = np.ones(cur.gray.shape, np.bool_)
            debug = None
            if self.keep_debug:
                full = np.ones(cur.gray.shape, np.bool_)
                debug = DebugImages(cur.gray, cur.gray, np.ones_like(cur.gray), full)
            nan = math.nan
            return Decision(frame.index, frame.timestamp_ns, True, None, 0.0, 0.0, 0.0,
                            nan, nan, nan, nan, 0.0, 1.0, REASON_FIRST, debug)

        view_pose = cur.pose if self.use_poses else key.pose  # no-warp ablation: identity
        count = self._warper.warp(key.gray, key.depth, key.camera, key.pose, cur.camera, view_pose)
        ssim_map = np.empty(cur.gray.shape, np.float32) if self.keep_debug else None
        photo, ssim = self._errors.errors(cur.gray, self._warper.warped, self._warper.mask, ssim_map)
        error = self.config.alpha * photo + self.config.beta * ssim
        mask_ratio = count / cur.gray.size
        forced = REASON_NO_OVERLAP if count == 0 else self._forced(frame, mask_ratio)
        selected, state = self._threshold.step(error, force=forced is not None)
        reason = forced or (REASON_ERROR if selected else REASON_BELOW)
        debug = self._debug(cur, ssim_map) if self.keep_debug else None
        if selected:
            self._keyframe = cur
            self._keyframe_time = frame.timestamp_ns
        return _decision(frame, selected, key.index, error, photo, ssim, state, mask_ratio,
                         reason, debug)

    def _forced(self, frame: Frame, mask_ratio: float) -> str | None:
        """A reason to select the frame whatever its error (subclasses add guards)."""
        return None

    def _debug(self, cur: _Prepared, ssim_map: np.ndarray) -> DebugImages:
        return DebugImages(cur.gray, self._warper.warped.copy(), ssim_map,
                           self._warper.mask.copy())


def _decision(frame: Frame, selected: bool, reference: int, error: float, photo: float,
              ssim: float, state: ThresholdState, mask_ratio: float, reason: str,
              debug: DebugImages | None) -> Decision:
    return Decision(
        frame.index, frame.timestamp_ns, bool(selected), reference, float(error), float(photo),
        float(ssim), state.threshold, state.adaptive_threshold, state.window_mean,
        state.window_std, state.refractory, float(mask_ratio), reason, debug,
    )
