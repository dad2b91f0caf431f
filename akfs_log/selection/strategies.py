"""Selection strategies, all behind the one :class:`~.base.Selector` interface.

Their names, parameters, defaults and help live in :mod:`.registry`; build them with
:func:`~.registry.make_selector`.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..frames import Frame, rotation_angle
from .base import Decision, Reason, Selector, SelectorConfig
from .selector import AdaptiveSelector, Forced
from .threshold import ThresholdRule, ThresholdState
from .warp import MAX_DEPTH, MIN_DEPTH, Warper

NAN = math.nan
Rule = tuple[bool, Reason, str, float, float]  # selected, reason, detail, mask ratio, value


def _plain(
    frame: Frame,
    selected: bool,
    reference: int | None,
    reason: Reason,
    detail: str = "",
    mask_ratio: float = NAN,
    error: float = NAN,
) -> Decision:
    return Decision(
        frame.index,
        frame.timestamp_ns,
        selected,
        reference,
        error,
        NAN,
        NAN,
        NAN,
        NAN,
        NAN,
        NAN,
        0.0,
        mask_ratio,
        reason,
        detail,
    )


class _Simple(Selector):
    """Shared bookkeeping of the rule-based strategies: the first frame, the last keyframe."""

    def reset(self) -> None:
        self._key: Frame | None = None
        self._t = 0

    def update(self, frame: Frame) -> Decision:
        self._t += 1
        if self._key is None:
            self._key = frame
            return _plain(frame, True, None, Reason.FIRST, "", 1.0, 0.0)
        selected, reason, detail, ratio, value = self._rule(frame, self._key)
        reference = self._key.index
        if selected:
            self._key = frame
            return _plain(frame, True, reference, reason, detail, ratio, value)
        return _plain(frame, False, reference, Reason.BELOW, "", ratio, value)

    def _rule(self, frame: Frame, key: Frame) -> Rule:
        raise NotImplementedError


class UniformSelector(_Simple):
    name = "uniform"

    def __init__(self, n: float) -> None:
        if not n >= 1:
            raise ConfigError(f"uniform: `n` must be >= 1, got {n}")
        self.n = int(n) if float(n).is_integer() else float(n)  # a fraction meets any budget
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._multiple = 1  # frame m * n is the next keyframe (frame 0 is the first)

    def _rule(self, frame: Frame, key: Frame) -> Rule:
        position = self._t - 1
        selected = position >= self._multiple * self.n - 1e-9
        if selected:
            self._multiple += 1
        return selected, Reason.EVERY_N, f"{self.n:g} frames", NAN, NAN


class IntervalSelector(_Simple):
    name = "interval"

    def __init__(self, dt: float) -> None:
        if not dt > 0:
            raise ConfigError(f"interval: `dt` must be > 0 s, got {dt}")
        self.dt = float(dt)
        self.reset()

    def _rule(self, frame: Frame, key: Frame) -> Rule:
        elapsed = (frame.timestamp_ns - key.timestamp_ns) / 1e9
        return elapsed >= self.dt - 1e-9, Reason.INTERVAL, f"{elapsed:.2f} s", NAN, elapsed


class PoseSelector(_Simple):
    """SLAM-style: a new keyframe when the camera moved or turned enough since the last one."""

    name = "pose"

    def __init__(self, tau_t: float, tau_r: float, scale: float) -> None:
        if not (tau_t > 0 and tau_r > 0 and scale > 0):
            raise ConfigError("pose: `tau_t` (m), `tau_r` (deg) and `scale` must be > 0")
        self.tau_t, self.tau_r, self.scale = float(tau_t), float(tau_r), float(scale)
        self.reset()

    def _rule(self, frame: Frame, key: Frame) -> Rule:
        rel = np.linalg.inv(key.pose) @ frame.pose
        moved = float(np.linalg.norm(rel[:3, 3]))
        angle = math.degrees(rotation_angle(rel[:3, :3]))
        selected = moved > self.tau_t * self.scale or angle > self.tau_r * self.scale
        return selected, Reason.MOTION, f"{moved:.2f} m, {angle:.1f} deg", NAN, moved


class OverlapSelector(_Simple):
    """Covisibility (SplaTAM/MonoGS-style): a new keyframe when less than ``tau`` of the view is
    covered by the last keyframe warped into it (the same warp as the paper's)."""

    name = "overlap"

    def __init__(self, tau: float) -> None:
        if not 0 < tau <= 1:
            raise ConfigError(f"overlap: `tau` must be in (0, 1], got {tau}")
        self.tau = float(tau)
        self._warper = Warper()
        self._dummy: np.ndarray | None = None
        self.reset()

    @property
    def mask(self) -> np.ndarray | None:
        return None if self._t <= 1 else self._warper.mask

    def _rule(self, frame: Frame, key: Frame) -> Rule:
        if self._dummy is None or self._dummy.shape != key.depth.shape:
            self._dummy = np.zeros(key.depth.shape, np.float32)  # only the mask is needed
        count = self._warper.warp(
            self._dummy,
            np.ascontiguousarray(key.depth),
            key.camera,
            key.pose,
            frame.camera,
            frame.pose,
        )
        # co-visible fraction of the keyframe's measured pixels
        ratio = count / (frame.camera.width * frame.camera.height) / covisible_base(key.depth)
        if count == 0:
            return True, Reason.NO_OVERLAP, "", ratio, ratio
        return ratio < self.tau, Reason.OVERLAP, f"{ratio:.2f} < {self.tau}", ratio, ratio


def covisible_base(depth: np.ndarray) -> float:
    """The fraction of pixels with a usable depth (the warp's valid range), at least one pixel."""
    valid = int(np.count_nonzero((depth > MIN_DEPTH) & (depth < MAX_DEPTH)))  # NaN: neither
    return max(valid, 1) / depth.size


class NoWarpSelector(AdaptiveSelector):
    use_poses = False


class _FixedThreshold:
    """theta = theta0 for every frame: no window, no warm-up, no decay."""

    def __init__(self, theta0: float) -> None:
        self.theta0 = theta0

    def reset(self) -> None:
        pass

    def step(self, error: float, force: bool = False) -> tuple[bool, ThresholdState]:
        return force or error > self.theta0, ThresholdState(self.theta0, self.theta0, NAN, NAN, 0.0)


class FixedThresholdSelector(AdaptiveSelector):
    def _make_threshold(self) -> ThresholdRule:
        return _FixedThreshold(self.config.theta0)


class AdaptivePlusSelector(AdaptiveSelector):
    """The paper's rule plus the guards a user expects (see docs/EVALUATION.md)."""

    def __init__(
        self,
        config: SelectorConfig | None,
        keep_debug: bool,
        min_overlap: float,
        max_gap_s: float | None = None,
        max_gap_frames: int | None = None,
    ) -> None:
        if not 0 <= min_overlap < 1:
            raise ConfigError(f"`min_overlap` must be in [0, 1), got {min_overlap}")
        self.min_overlap = min_overlap
        self.max_gap_frames = max_gap_frames
        self.max_gap_s = max_gap_s
        super().__init__(config, keep_debug)

    def reset(self) -> None:
        super().reset()
        self._since = 0
        self._measured: tuple[int, float] | None = None

    def _measured_fraction(self, key_index: int, key_depth: np.ndarray) -> float:
        """Fraction of the keyframe's pixels with depth: the most of it any view can cover."""
        if self._measured is None or self._measured[0] != key_index:
            self._measured = (key_index, covisible_base(key_depth))
        return self._measured[1]

    def update(self, frame: Frame) -> Decision:
        decision = super().update(frame)
        self._since = 0 if decision.is_keyframe else self._since + 1
        return decision

    def _forced(self, frame: Frame, mask_ratio: float) -> Forced:
        key = self._keyframe
        assert key is not None  # _forced is only asked once a keyframe exists
        overlap = mask_ratio / self._measured_fraction(key.index, key.depth)
        if overlap < self.min_overlap:
            return Reason.LOW_OVERLAP, f"{overlap:.2f} < {self.min_overlap}"
        if self.max_gap_frames is not None and self._since + 1 >= self.max_gap_frames:
            return Reason.MAX_GAP, f"{self.max_gap_frames} frames"
        if self.max_gap_s is not None:
            gap = (frame.timestamp_ns - self._keyframe_time) / 1e9
            if gap >= self.max_gap_s:
                return Reason.MAX_GAP, f"{gap:.1f} s"
        return None
