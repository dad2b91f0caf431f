"""Every selection strategy by name, with its parameters, their defaults and its help: the one
place the command line, batch jobs, budget matching and ``eval`` read them from.

The registry imports no kernels: a strategy's class is imported when it is built.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ..errors import ConfigError
from .base import Selector, SelectorConfig

DEFAULT_STRATEGY = "optimal"  # the best at equal budgets on the suite (EVALUATION.md)

Params = Mapping[str, float | int | None]


@dataclass(frozen=True)
class Strategy:
    """One entry of the registry."""

    name: str
    help: str
    factory: str  # "module:Class" under akfs_log.selection
    main: str  # the parameter budget matching sets
    increasing: bool  # whether the keyframe count grows with the main parameter
    search: tuple[float, float]  # the range budget matching searches
    params: Params = field(default_factory=dict)  # its own parameters and their defaults
    config: Params = field(default_factory=dict)  # SelectorConfig values it fixes (ablations)
    compared: bool = True  # in eval's default list (the ablations are not)
    offline: bool = False  # sees the whole log first (analyse, then update); meets budgets itself

    @property
    def adaptive(self) -> bool:
        """Whether it takes the paper's parameters (SelectorConfig)."""
        return self.main == "theta0"


def _paper(name: str, help: str, factory: str = "selector:AdaptiveSelector", **kw: Any) -> Strategy:
    return Strategy(name, help, factory, "theta0", False, (0.0, 1.0), **kw)


STRATEGIES: Mapping[str, Strategy] = MappingProxyType(
    {
        s.name: s
        for s in (
            _paper("adaptive", "the paper's rule exactly"),
            _paper(
                "adaptive+",
                "the paper's rule plus guards: a keyframe when the co-visible fraction "
                "of the keyframe's pixels with depth drops below min_overlap, or after max_gap_s "
                "seconds / max_gap_frames frames",
                "strategies:AdaptivePlusSelector",
                params={"min_overlap": 0.5, "max_gap_s": 3.0, "max_gap_frames": None},
            ),
            Strategy(
                "optimal",
                "offline: the keyframes that explain every dropped frame best (the paper's "
                "error, union coverage of the neighbouring keyframes), exactly the budget's "
                "count; without a budget, a keyframe where it saves more than price",
                "offline.selector:OptimalSelector",
                "price",
                False,
                (1e-9, 1e9),
                # price: the summed per-frame cost one keyframe must save (EVALUATION.md);
                # max_gap_frames: 1 s at 30 Hz (with a budget: 5 x the mean gap); width: the
                # analysis width (px); uncovered: the cost of a pixel no keyframe explains;
                # blur: the most a keyframe blurrier than its neighbours costs; max_frame_error:
                # instead of a budget, the most a dropped frame may cost (0: no such bound);
                # change: a pixel whose two keyframes' costs differ by more is in the changed
                # region, explained by one keyframe as a whole, and hold what each of its pixels
                # costs per frame to the nearer keyframe (EVALUATION.md, "What moves");
                # max_gap_s: the longest gap in seconds, budget or not (for fusing depth)
                {
                    "price": 0.15,
                    "max_gap_frames": 30,
                    "width": 64,
                    "uncovered": 0.25,
                    "blur": 0.0,
                    "max_frame_error": 0.0,
                    "change": 0.1,
                    "hold": 0.01,
                    "max_gap_s": math.inf,
                },
                offline=True,
            ),
            Strategy(
                "uniform",
                "every n-th frame",
                "strategies:UniformSelector",
                "n",
                False,
                (1, 100000),
                {"n": 10},
            ),
            Strategy(
                "interval",
                "every dt seconds of log time",
                "strategies:IntervalSelector",
                "dt",
                False,
                (1e-3, 3600.0),
                {"dt": 1.0},
            ),
            Strategy(
                "pose",
                "translation > tau_t m or rotation > tau_r deg (both times scale) since the "
                "last keyframe",
                "strategies:PoseSelector",
                "scale",
                False,
                (1e-3, 100.0),
                {"tau_t": 0.3, "tau_r": 15.0, "scale": 1.0},
            ),
            Strategy(
                "overlap",
                "co-visible fraction of the last keyframe in the view < tau (the same warp)",
                "strategies:OverlapSelector",
                "tau",
                True,
                (1e-3, 1.0),
                {"tau": 0.6},
            ),
            _paper(
                "photo-only",
                "the paper with alpha=1, beta=0",
                config={"alpha": 1.0, "beta": 0.0},
                compared=False,
            ),
            _paper(
                "ssim-only",
                "the paper with alpha=0, beta=1",
                config={"alpha": 0.0, "beta": 1.0},
                compared=False,
            ),
            _paper(
                "no-warp",
                "the paper comparing with the unwarped keyframe (frame differencing)",
                "strategies:NoWarpSelector",
                compared=False,
            ),
            _paper(
                "fixed-threshold",
                "the paper with theta = theta0: no momentum, no decay",
                "strategies:FixedThresholdSelector",
                compared=False,
            ),
        )
    }
)


def strategy(name: str) -> Strategy:
    try:
        return STRATEGIES[name]
    except KeyError:
        raise ConfigError(
            f"unknown strategy {name!r}; choose one of {', '.join(STRATEGIES)}"
        ) from None


def resolve_params(name: str, params: Params) -> dict[str, float | int]:
    """The strategy's parameters: its defaults overridden by ``params`` (``None`` = default);
    ``theta0`` is accepted for the paper's family (it goes into the SelectorConfig)."""
    info = strategy(name)
    allowed = set(info.params) | ({"theta0"} if info.adaptive else set())
    unknown = [k for k, v in params.items() if k not in allowed and v is not None]
    if unknown:
        owners = [s.name for s in STRATEGIES.values() if unknown[0] in s.params]
        where = f" (a parameter of {', '.join(owners)})" if owners else ""
        raise ConfigError(f"`{unknown[0]}` does not apply to strategy {name}{where}")
    merged = {**info.params, **{k: v for k, v in params.items() if v is not None}}
    return {k: v for k, v in merged.items() if v is not None}


def make_selector(
    name: str,
    config: SelectorConfig | None = None,
    keep_debug: bool = False,
    **params: float | int | None,
) -> Selector:
    """A strategy by name. ``config`` is the paper's parameters (for the adaptive family);
    ``params`` the strategy's own (``n``, ``dt``, ``tau``, ``min_overlap``, ``theta0`` ...)."""
    info = strategy(name)
    own = resolve_params(name, params)
    module, cls = info.factory.split(":")
    factory = getattr(importlib.import_module(f"{__package__}.{module}"), cls)
    if info.offline:
        offline: Selector = factory(config or SelectorConfig(), keep_debug, **own)
        return offline
    if not info.adaptive:
        plain: Selector = factory(**own)
        return plain
    fixed: dict[str, Any] = dict(info.config)
    config = dataclasses.replace(config or SelectorConfig(), **fixed)
    if "theta0" in own:
        config = dataclasses.replace(config, theta0=float(own.pop("theta0")))
    selector: Selector = factory(config, keep_debug, **own)
    selector.name = name
    return selector


@dataclass(frozen=True)
class StrategySpec:
    """Which strategy a run uses: its name, its own parameters, the paper's parameters, and an
    optional budget (``keyframes``, or ``target_kfcr`` in percent of dropped frames) that budget
    matching meets by setting the strategy's main parameter."""

    name: str = DEFAULT_STRATEGY
    params: Params = field(default_factory=dict)
    config: SelectorConfig = field(default_factory=SelectorConfig)
    keyframes: int | None = None
    target_kfcr: float | None = None

    def __post_init__(self) -> None:
        resolve_params(self.name, self.params)  # an unknown name or parameter fails here
        if self.keyframes is not None and self.target_kfcr is not None:
            raise ConfigError("`target_kfcr` and `keyframes` are alternatives; give one")
        if self.keyframes is not None and self.keyframes < 1:
            raise ConfigError(f"`keyframes` must be >= 1, got {self.keyframes}")
        if self.target_kfcr is not None and not 0 <= self.target_kfcr < 100:
            raise ConfigError(f"`target_kfcr` must be in [0, 100), got {self.target_kfcr}")
        if self.params.get("max_frame_error") and self.has_budget:
            raise ConfigError(
                "`max_frame_error` and a keyframe budget (`keyframes`, `target_kfcr`) are "
                "alternatives: the bound sets the count; give one"
            )

    @property
    def has_budget(self) -> bool:
        return self.keyframes is not None or self.target_kfcr is not None

    def target(self, frames: int) -> int | None:
        """The keyframe count the budget asks for on ``frames`` frames (None: no budget)."""
        if self.keyframes is not None:
            return self.keyframes
        if self.target_kfcr is not None:
            return max(1, round(frames * (1 - self.target_kfcr / 100)))
        return None

    def resolved(self) -> dict[str, float | int]:
        """The strategy's own parameters with their defaults (what the output records)."""
        return resolve_params(self.name, self.params)

    def build(self, keep_debug: bool = False, **calibrated: float | int) -> Selector:
        return make_selector(
            self.name, self.config, keep_debug, **{**self.resolved(), **calibrated}
        )
