"""Momentum-aware dynamic threshold with post-selection decay (the paper's Eq. 4-7, Algorithm 2).

Per frame ``t`` (1-based, frame 1 is the first keyframe and adds nothing to the window), the
error ``e_t`` is appended to the window of the last ``W`` errors *before* the threshold is
computed:

* window full (``|E| >= W``): ``theta_a = max(theta0, mu + k * sigma)`` (population std);
* warm-up: ``theta_a = theta0 * f + theta_init * (1 - f)`` with ``f = min(t / W, 1)``.

Decay modes (see docs/DECAY.md):

* ``"refractory"`` (default, the authors' implementation): a refractory level ``r`` (initially 0)
  is kept across frames. ``theta_eff = max(theta_a, r)``; the frame is selected when
  ``e_t > theta_eff``; on a selection ``r <- theta_eff / gamma``; then, every frame,
  ``r <- gamma * r``. So right after a selection the next frame faces at least the threshold that
  fired, and the floor then fades by ``gamma`` per frame.
* ``"paper"``: Eq. 7 read literally: ``theta <- gamma * theta`` right after a selection. The
  threshold is recomputed from the window on the next frame, so the decay changes nothing.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

DECAY_MODES = ("refractory", "paper")


@dataclass(frozen=True)
class ThresholdState:
    """What the threshold looked like for one frame."""

    threshold: float  # theta_eff: the value the error was compared with
    adaptive_threshold: float  # theta_a, before the refractory floor
    window_mean: float  # NaN during warm-up
    window_std: float  # NaN during warm-up
    refractory: float  # the refractory level r that applied to this frame


class ThresholdRule(Protocol):
    """What a selector asks of its threshold: one step per frame after the first."""

    def reset(self) -> None: ...

    def step(self, error: float, force: bool = False) -> tuple[bool, ThresholdState]: ...


class MomentumThreshold:
    """Online threshold of Algorithm 2. Call :meth:`step` once per frame after the first."""

    def __init__(
        self,
        theta0: float,
        theta_init: float,
        window: int,
        k: float,
        decay: float,
        decay_mode: str,
    ) -> None:
        self.theta0 = theta0
        self.theta_init = theta_init
        self.window = window
        self.k = k
        self.decay = decay
        self.decay_mode = decay_mode
        self.reset()

    def reset(self) -> None:
        self._errors: deque[float] = deque(maxlen=self.window)
        self._t = 1  # frame 1 (the first keyframe) has been seen
        self._refractory = 0.0

    def adaptive(self, error: float) -> tuple[float, float, float]:
        """Append ``error`` for the next frame and return ``(theta_a, mean, std)``."""
        self._t += 1
        self._errors.append(error)
        if len(self._errors) >= self.window:
            mean = math.fsum(self._errors) / self.window
            var = math.fsum((e - mean) ** 2 for e in self._errors) / self.window
            std = math.sqrt(var)
            return max(self.theta0, mean + self.k * std), mean, std
        f = self._t / self.window  # <= 1: fewer than W errors means t <= W
        return self.theta0 * f + self.theta_init * (1.0 - f), math.nan, math.nan

    def step(self, error: float, force: bool = False) -> tuple[bool, ThresholdState]:
        """Feed frame ``t``'s error; returns ``(selected, state)``.

        ``force`` selects the frame whatever the error (the no-overlap fail-safe); the selection
        still sets the refractory level like any other.
        """
        theta_a, mean, std = self.adaptive(error)
        r = self._refractory
        if self.decay_mode == "refractory":
            theta = max(theta_a, r)
        else:
            theta = theta_a
        selected = force or error > theta
        if self.decay_mode == "refractory":
            if selected:
                self._refractory = theta / self.decay
            self._refractory *= self.decay
        return selected, ThresholdState(theta, theta_a, mean, std, r)
