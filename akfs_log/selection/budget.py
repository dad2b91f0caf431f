"""Budget matching: a strategy's main parameter set so that it keeps a given number of keyframes.

One implementation for ``process --target-kfcr``, ``batch`` and ``eval``.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from ..frames import Frame
from .base import Analysis, OfflineSelector, SelectionResult, SelectorConfig
from .registry import Params, make_selector, strategy

Tables = dict[tuple[object, ...], Analysis | None]  # offline analyses kept for the next budget


@dataclass
class Calibrated:
    strategy: str
    params: dict[str, float | int]  # the main parameter as matched ({} without a target)
    result: SelectionResult
    seconds: float
    runs: int

    @property
    def keyframes(self) -> int:
        return self.result.keyframes


def tolerance(frames: int) -> int:
    """How far from the target a matched count may be: 1 % of the frames, at least 1."""
    return max(1, int(0.01 * frames))


def _run(
    name: str, frames: Sequence[Frame], config: SelectorConfig, params: Params
) -> tuple[SelectionResult, float]:
    selector = make_selector(name, config, False, **dict(params))
    start = time.perf_counter()
    result = selector.run(frames)
    return result, time.perf_counter() - start


def calibrate(
    name: str,
    frames: Sequence[Frame],
    target: int | None,
    config: SelectorConfig | None = None,
    max_runs: int = 16,
    params: Params | None = None,
    tables: Tables | None = None,
) -> Calibrated:
    """The strategy's main parameter set by bisection so that it keeps ``target`` keyframes
    (within :func:`tolerance`, or the closest reached); ``target=None`` runs the defaults.
    ``params`` are the strategy's other parameters, held fixed. An offline strategy meets the
    target exactly by itself; ``tables`` keeps its analysis of ``frames`` for the next call."""
    config = config or SelectorConfig()
    fixed = dict(params or {})
    info = strategy(name)
    if info.offline:
        return _offline(name, frames, target, config, fixed, tables)
    if target is None:
        result, seconds = _run(name, frames, config, fixed)
        return Calibrated(name, {}, result, seconds, 1)
    param, increasing, (lo, hi) = info.main, info.increasing, info.search
    n = len(frames)
    if name == "uniform":  # every (n / target)-th frame, a fraction if need be: exactly target
        ratio = max(1.0, n / max(target, 1))
        step: float | int = int(ratio) if ratio.is_integer() else ratio
        result, seconds = _run(name, frames, config, {**fixed, "n": step})
        return Calibrated(name, {"n": step}, result, seconds, 1)
    best: tuple[int, float, SelectionResult, float] | None = None
    runs = 0
    log_scale = lo > 0
    a, b = (math.log(lo), math.log(hi)) if log_scale else (lo, hi)
    while runs < max_runs:
        mid = (a + b) / 2
        value = math.exp(mid) if log_scale else mid
        result, seconds = _run(name, frames, config, {**fixed, param: value})
        runs += 1
        gap = result.keyframes - target
        if best is None or abs(gap) < abs(best[0]):
            best = (gap, value, result, seconds)
        if abs(gap) <= tolerance(n):
            break
        too_many = gap > 0
        # more keyframes than wanted: move the parameter the way that gives fewer
        if too_many != increasing:
            a = mid
        else:
            b = mid
    assert best is not None  # max_runs >= 1
    _, value, result, seconds = best
    return Calibrated(name, {param: value}, result, seconds, runs)


def _offline(
    name: str,
    frames: Sequence[Frame],
    target: int | None,
    config: SelectorConfig,
    params: dict[str, float | int | None],
    tables: Tables | None,
) -> Calibrated:
    selector = make_selector(name, config, False, **params)
    assert isinstance(selector, OfflineSelector)
    key = (name, id(frames), tuple(sorted((k, v) for k, v in params.items() if k != "price")))
    cached = tables.get(key) if tables is not None else None
    start = time.perf_counter()
    plan = selector.analyse(frames, target, len(frames), cached)
    result = selector.run(frames)
    seconds = time.perf_counter() - start
    if tables is not None:
        tables[key] = selector.table
    return Calibrated(name, {"price": plan.price} if target is not None else {}, result, seconds, 1)
