"""Selection strategies, all behind the one :class:`~akfs_log.selector.Selector` interface.

| name | rule | main parameter (budget matching) |
| --- | --- | --- |
| ``adaptive`` | the paper (the core, exactly) | ``theta0`` |
| ``adaptive+`` | the paper plus guards: a keyframe when the co-visible fraction (of the keyframe's pixels with depth) drops below ``min_overlap``, or ``max_gap_frames`` / ``max_gap_s`` have passed | ``theta0`` |
| ``uniform`` | every n-th frame | ``n`` |
| ``interval`` | every ``dt`` seconds of log time | ``dt`` |
| ``pose`` | translation > ``tau_t`` m or rotation > ``tau_r`` deg since the last keyframe | ``scale`` (of both) |
| ``overlap`` | co-visible fraction of the last keyframe in the view < ``tau`` (same warp) | ``tau`` |
| ``photo-only`` / ``ssim-only`` | the paper with alpha=1, beta=0 / alpha=0, beta=1 | ``theta0`` |
| ``no-warp`` | the paper comparing with the unwarped keyframe (frame differencing) | ``theta0`` |
| ``fixed-threshold`` | the paper with theta = theta0, no momentum, no decay | ``theta0`` |
"""

from __future__ import annotations

import dataclasses
import math
import numpy as np

from ..errors import ConfigError
from ..frames import Frame
from .selector import (REASON_BELOW, REASON_FIRST, REASON_NO_OVERLAP, AdaptiveSelector, Decision,
                       Selector, SelectorConfig)
from .threshold import ThresholdState
from .warp import Warper

NAN = math.nan


def _plain(frame: Frame, selected: bool, reference: int | None, reason: str,
           mask_ratio: float = NAN, error: float = NAN, threshold: float = NAN) -> Decision:
    return Decision(frame.index, frame.timestamp_ns, selected, reference, error, NAN, NAN,
                    threshold, NAN, NAN, NAN, 0.0, mask_ratio, reason)


class _Simple(Selector):
    """Shared bookkeeping of the rule-based strategies: the first frame, the last keyframe."""

    def reset(self) -> None:
        self._key: Frame | None = None
        self._t = 0

    def update(self, frame: Frame) -> Decision:
        self._t += 1
        if self._key is None:
            self._key = frame
            return _plain(frame, True, None, REASON_FIRST, 1.0, 0.0)
        selected, reason, ratio, value = self._rule(frame)
        reference = self._key.index
        if selected:
            self._key = frame
        return _plain(frame, selected, reference, reason if selected else REASON_BELOW, ratio, value)

    def _rule(self, frame: Frame) -> tuple[bool, str, float, float]:
        raise NotImplementedError


class UniformSelector(_Simple):
    name = "uniform"

    def __init__(self, n: int = 10) -> None:
        if n < 1:
            raise ConfigError(f"uniform: n must be >= 1, got {n}")
        self.n = int(n)
        self.reset()

    def _rule(self, frame):
        return (self._t - 1) % self.n == 0, f"every {self.n} frames", NAN, NAN


class IntervalSelector(_Simple):
    name = "interval"

    def __init__(self, dt: float = 1.0) -> None:
        if not dt > 0:
            raise ConfigError(f"interval: dt must be > 0 s, got {dt}")
        self.dt = float(dt)
        self.reset()

    def _rule(self, frame):
        elapsed = (frame.timestamp_ns - self._key.timestamp_ns) / 1e9
        return elapsed >= self.dt - 1e-9, f"{elapsed:.2f} s since the last keyframe", NAN, elapsed


class PoseSelector(_Simple):
    """SLAM-style: a new keyframe when the camera moved or turned enough since the last one."""

    name = "pose"

    def __init__(self, tau_t: float = 0.3, tau_r: float = 15.0, scale: float = 1.0) -> None:
        if not (tau_t > 0 and tau_r > 0 and scale > 0):
            raise ConfigError("pose: tau_t (m), tau_r (deg) and scale must be > 0")
        self.tau_t, self.tau_r, self.scale = float(tau_t), float(tau_r), float(scale)
        self.reset()

    def _rule(self, frame):
        rel = np.linalg.inv(self._key.pose) @ frame.pose
        moved = float(np.linalg.norm(rel[:3, 3]))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rel[:3, :3]) - 1) / 2))))
        selected = moved > self.tau_t * self.scale or angle > self.tau_r * self.scale
        return selected, f"moved {moved:.2f} m, turned {angle:.1f} deg", NAN, moved


class OverlapSelector(_Simple):
    """Covisibility (SplaTAM/MonoGS-style): a new keyframe when less than ``tau`` of the view is
    covered by the last keyframe warped into it (the same warp as the paper's)."""

    name = "overlap"

    def __init__(self, tau: float = 0.6) -> None:
        if not 0 < tau <= 1:
            raise ConfigError(f"overlap: tau must be in (0, 1], got {tau}")
        self.tau = float(tau)
        self._warper = Warper()
        self._dummy = None
        self.reset()

    @property
    def mask(self):
        return None if self._t <= 1 else self._warper.mask

    def _rule(self, frame):
        key = self._key
        if self._dummy is None or self._dummy.shape != key.depth.shape:
            self._dummy = np.zeros(key.depth.shape, np.float32)  # only the mask is needed
        count = self._warper.warp(self._dummy, np.ascontiguousarray(key.depth), key.camera,
                                  key.pose, frame.camera, frame.pose)
        # co-visible fraction of the keyframe's measured pixels
        ratio = count / (frame.camera.width * frame.camera.height) / covisible_base(key.depth)
        reason = REASON_NO_OVERLAP if count == 0 else f"overlap {ratio:.2f} < {self.tau}"
        return ratio < self.tau, reason, ratio, ratio


def covisible_base(depth: np.ndarray) -> float:
    """The fraction of pixels with a usable depth (the warp's valid range), at least one pixel."""
    from .warp import MAX_DEPTH, MIN_DEPTH

    with np.errstate(invalid="ignore"):
        valid = np.count_nonzero((depth > MIN_DEPTH) & (depth < MAX_DEPTH))
    return max(valid, 1) / depth.size


class NoWarpSelector(AdaptiveSelector):
    name = "no-warp"
    use_poses = False


class _FixedThreshold:
    """theta = theta0 for every frame: no window, no warm-up, no decay."""

    def __init__(self, theta0: float) -> None:
        self.theta0 = theta0

    def reset(self) -> None:
        pass

    def step(self, error: float, force: bool = False):
        return force or error > self.theta0, ThresholdState(self.theta0, self.theta0, NAN, NAN, 0.0)


class FixedThresholdSelector(AdaptiveSelector):
    name = "fixed-threshold"

    def _make_threshold(self):
        return _FixedThreshold(self.config.theta0)


class AdaptivePlusSelector(AdaptiveSelector):
    """The paper's rule plus the guards a user expects (see docs/EVALUATION.md)."""

    name = "adaptive+"

    def __init__(self, config: SelectorConfig | None = None, keep_debug: bool = False,
                 min_overlap: float = 0.5, max_gap_frames: int | None = None,
                 max_gap_s: float | None = 3.0) -> None:
        if not 0 <= min_overlap < 1:
            raise ConfigError(f"--min-overlap must be in [0, 1), got {min_overlap}")
        self.min_overlap = min_overlap
        self.max_gap_frames = max_gap_frames
        self.max_gap_s = max_gap_s
        super().__init__(config, keep_debug)

    def reset(self) -> None:
        super().reset()
        self._since = 0
        self._measured: tuple[int, float] | None = None

    def _measured_fraction(self) -> float:
        """Fraction of the keyframe's pixels with depth: the most of it any view can cover."""
        key = self._keyframe
        if self._measured is None or self._measured[0] != key.index:
            valid = covisible_base(key.depth)
            self._measured = (key.index, valid)
        return self._measured[1]

    def update(self, frame: Frame) -> Decision:
        decision = super().update(frame)
        self._since = 0 if decision.is_keyframe else self._since + 1
        return decision

    def _forced(self, frame: Frame, mask_ratio: float) -> str | None:
        overlap = mask_ratio / self._measured_fraction()
        if overlap < self.min_overlap:
            return f"low-overlap ({overlap:.2f} < {self.min_overlap})"
        if self.max_gap_frames is not None and self._since + 1 >= self.max_gap_frames:
            return f"max-gap ({self.max_gap_frames} frames)"
        if self.max_gap_s is not None:
            gap = (frame.timestamp_ns - self._keyframe_time) / 1e9
            if gap >= self.max_gap_s:
                return f"max-gap ({gap:.1f} s)"
        return None


# name -> (main parameter, is the keyframe count increasing in it?, search range)
MAIN_PARAMETER = {
    "adaptive": ("theta0", False, (0.0, 1.0)),
    "adaptive+": ("theta0", False, (0.0, 1.0)),
    "photo-only": ("theta0", False, (0.0, 1.0)),
    "ssim-only": ("theta0", False, (0.0, 1.0)),
    "no-warp": ("theta0", False, (0.0, 1.0)),
    "fixed-threshold": ("theta0", False, (0.0, 1.0)),
    "uniform": ("n", False, (1, 100000)),
    "interval": ("dt", False, (1e-3, 3600.0)),
    "pose": ("scale", False, (1e-3, 100.0)),
    "overlap": ("tau", True, (1e-3, 1.0)),
}
STRATEGIES = tuple(MAIN_PARAMETER)


def make_selector(name: str, config: SelectorConfig | None = None, keep_debug: bool = False,
                  **params) -> Selector:
    """A strategy by name. ``config`` is the paper's parameters (for the adaptive family);
    ``params`` the strategy's own (``n``, ``dt``, ``tau``, ``min_overlap``, ``theta0`` ...)."""
    config = config or SelectorConfig()
    if "theta0" in params:
        config = dataclasses.replace(config, theta0=float(params.pop("theta0")))
    if name == "adaptive":
        selector = AdaptiveSelector(config, keep_debug)
    elif name == "adaptive+":
        selector = AdaptivePlusSelector(config, keep_debug, **params)
        params = {}
    elif name == "photo-only":
        selector = AdaptiveSelector(dataclasses.replace(config, alpha=1.0, beta=0.0), keep_debug)
    elif name == "ssim-only":
        selector = AdaptiveSelector(dataclasses.replace(config, alpha=0.0, beta=1.0), keep_debug)
    elif name == "no-warp":
        selector = NoWarpSelector(config, keep_debug)
    elif name == "fixed-threshold":
        selector = FixedThresholdSelector(config, keep_debug)
    elif name == "uniform":
        selector = UniformSelector(int(params.pop("n", 10)))
    elif name == "interval":
        selector = IntervalSelector(float(params.pop("dt", 1.0)))
    elif name == "pose":
        selector = PoseSelector(**{k: float(params.pop(k)) for k in list(params)
                                   if k in ("tau_t", "tau_r", "scale")})
    elif name == "overlap":
        selector = OverlapSelector(float(params.pop("tau", 0.6)))
    else:
        raise ConfigError(f"unknown strategy {name!r}; choose one of {', '.join(STRATEGIES)}")
    if params:
        raise ConfigError(f"strategy {name} has no parameter(s) {', '.join(params)}")
    if isinstance(selector, AdaptiveSelector) and name != "adaptive":
        selector.name = name
    return selector
