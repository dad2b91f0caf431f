"""The dynamic programme over a :class:`~.table.CostTable`: the keyframes that minimise the cost
of every dropped frame plus a price per keyframe (:func:`plan`), with the penalty searched and
the plan completed so that a budget's count is met exactly.

Imports the cost table's type and the plan (:mod:`..base`); nothing scores pixels here.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from itertools import pairwise

import numpy as np

from ...errors import ProcessingError
from ...jit import njit
from ..base import Plan
from .table import INF, CostTable

Array = np.ndarray


def blur_costs(sharpness: Array, gap: int, weight: float) -> Array:
    """Per frame, what choosing it as a keyframe costs for its blur: ``weight`` times how far its
    sharpness falls below the median of the frames within ``gap`` of it (0 if sharper)."""
    n = sharpness.size
    cost = np.zeros(n)
    if weight <= 0 or n == 0:
        return cost
    for b in range(n):
        local = float(np.median(sharpness[max(0, b - gap) : b + gap + 1]))
        if local > 0:
            cost[b] = weight * max(0.0, 1.0 - sharpness[b] / local)
    return cost


@njit(cache=True, nogil=True)
def _cheapest_end(cost: Array, tail: Array) -> int:
    """The last keyframe: the position whose cost so far plus ``tail`` after it is least."""
    end = -1
    value = np.inf
    for a in range(cost.size):
        v = cost[a] + tail[a]
        if v < value:
            value = v
            end = a
    return end


def _programme(seg: Array, head: Array, tail: Array, gap: int, price: float) -> Array:
    """:func:`_programme_into`, its arrays made here (``np.full`` in a kernel costs a fresh
    install a second of compiling)."""
    n = seg.shape[0]
    flags = np.zeros(n, np.bool_)
    _programme_into(
        seg, head, tail, gap, price, np.full(n, np.inf), np.full(n, -1, np.int64), flags
    )
    return flags


@njit(cache=True, nogil=True)
def _programme_into(
    seg: Array, head: Array, tail: Array, gap: int, price: float, best: Array, back: Array,
    flags: Array,
) -> None:  # fmt: skip
    """The keyframe flags minimising total cost + price per keyframe (gaps <= ``gap``).

    Ties (plans of exactly equal cost, as a parked stretch of zero-cost frames gives): the last
    keyframe is the earliest of equal totals (:func:`_cheapest_end`); going back from it, a
    keyframe that can open the plan (``head``) does so rather than follow an equal-cost
    predecessor, and among equal-cost predecessors the latest (nearest) is kept. In other
    words, of the optimal plans the least by (last keyframe, then each earlier keyframe from
    the end, the later first, none before all): tests/oracle.py's ``programme_order``."""
    n = seg.shape[0]
    for b in range(n):
        value = head[b] if b <= gap else np.inf
        arg = -1
        for s in range(1, min(gap, b) + 1):
            v = best[b - s] + seg[b - s, s]
            if v < value:
                value = v
                arg = b - s
        best[b] = value + price
        back[b] = arg
    k = _cheapest_end(best, tail)
    while k >= 0:
        flags[k] = True
        k = back[k]


@njit(cache=True, nogil=True)
def _exact(seg: Array, head: Array, tail: Array, gap: int, count: int) -> Array:
    """The keyframe flags of least cost with exactly ``count`` keyframes (gaps <= ``gap``): the
    programme over (frame, count), with a ``count x N`` table of back pointers. Ties as in
    :func:`_programme`: the earliest last keyframe, then the latest equal-cost predecessor."""
    n = seg.shape[0]
    prev = np.full(n, np.inf)
    for b in range(min(n, gap + 1)):
        prev[b] = head[b]
    back = np.full((count, n), -1, np.int32)
    for k in range(1, count):
        cur = np.full(n, np.inf)
        for b in range(n):
            for s in range(1, min(gap, b) + 1):
                v = prev[b - s] + seg[b - s, s]
                if v < cur[b]:
                    cur[b] = v
                    back[k, b] = b - s
        prev = cur
    end = _cheapest_end(prev, tail)
    flags = np.zeros(n, np.bool_)
    k = count - 1
    while end >= 0 and k >= 0:
        flags[end] = True
        end = back[k, end]
        k -= 1
    return flags


@njit(cache=True, nogil=True)
def _objective(flags: Array, seg: Array, head: Array, tail: Array, gap: int) -> float:
    n = flags.size
    last = -1
    total = 0.0
    for k in range(n):
        if flags[k]:
            if last < 0:
                if k > gap:
                    return np.inf
                total += head[k]
            else:
                if k - last > gap:
                    return np.inf
                total += seg[last, k - last]
            last = k
    if last < 0:
        return np.inf
    result: float = total + tail[last]
    return result


@njit(cache=True, nogil=True)
def _best_change(flags: Array, seg: Array, head: Array, tail: Array, gap: int, add: bool) -> int:
    """The frame whose insertion (``add``) or removal raises the objective least (-1: none
    possible), from the costs of the one or two segments it changes."""
    n = flags.size
    following = np.full(n, -1, np.int64)  # the next keyframe after each position
    nxt = -1
    for k in range(n - 1, -1, -1):
        following[k] = nxt
        if flags[k]:
            nxt = k
    best = -1
    value = np.inf
    a = -1  # the last keyframe before c
    for c in range(n):
        b = following[c]
        delta = np.inf
        if add and not flags[c]:
            left = (head[c] if c <= gap else np.inf) if a < 0 else seg[a, c - a]
            if b < 0:
                delta = left + tail[c] - (tail[a] if a >= 0 else 0.0)
            else:
                delta = left + seg[c, b - c] - (head[b] if a < 0 else seg[a, b - a])
        elif not add and flags[c] and (a >= 0 or b >= 0):
            if b < 0:
                delta = tail[a] - seg[a, c - a] - tail[c]
            elif a < 0:
                delta = (head[b] if b <= gap else np.inf) - head[min(c, gap)] - seg[c, b - c]
            elif b - a <= gap:
                delta = seg[a, b - a] - seg[a, c - a] - seg[c, b - c]
        if delta < value:
            value = delta
            best = c
        if flags[c]:
            a = c
    return best


@njit(cache=True, nogil=True)
def _fewest(
    seg: Array, worst: Array, tail: Array, tail_worst: Array, gap: int, bound: float
) -> Array:
    """The keyframe flags of the fewest keyframes (the first frame one of them) with which no
    dropped frame costs more than ``bound`` (gaps <= ``gap``): a shortest path over the band,
    ordered by (count, total cost); on a tie the earliest predecessor, and the earliest last
    keyframe. Two neighbouring keyframes leave no frame between them, so a path always
    exists."""
    n = seg.shape[0]
    none = n + 1
    count = np.full(n, none, np.int64)
    cost = np.full(n, np.inf)
    back = np.full(n, -1, np.int64)
    if n == 0:
        return np.zeros(0, np.bool_)
    count[0], cost[0] = 1, 0.0
    for b in range(1, n):
        for s in range(min(gap, b), 0, -1):  # the earliest predecessor first: it wins ties
            a = b - s
            if count[a] == none or not worst[a, s] <= bound:
                continue
            c, v = count[a] + 1, cost[a] + seg[a, s]
            if c < count[b] or (c == count[b] and v < cost[b]):
                count[b], cost[b], back[b] = c, v, a
    end = -1
    for a in range(n):
        if count[a] == none or not tail_worst[a] <= bound:
            continue
        v = cost[a] + tail[a]
        if (
            end < 0
            or count[a] < count[end]
            or (count[a] == count[end] and v < cost[end] + tail[end])
        ):
            end = a
    flags = np.zeros(n, np.bool_)
    while end >= 0:
        flags[end] = True
        end = back[end]
    return flags


def figures(
    keyframes: Sequence[int], table: CostTable, gap: int | None = None
) -> tuple[float, float]:
    """The costliest and the mean dropped frame of a selection with these sorted keyframe
    positions, from the table (without blur costs): 0, 0 if it drops none; NaN, NaN where its
    first keyframe, a gap or its last frames pass what the table scored (``gap``, by default
    the table's band, and off the table's grid past its free length)."""
    n = table.frames
    gap = min(gap or table.gap, table.gap)
    dropped = n - len(keyframes)
    if not keyframes or dropped == 0:
        return (0.0, 0.0) if dropped == 0 else (math.nan, math.nan)
    first, last = keyframes[0], keyframes[-1]
    steps = [b - a for a, b in pairwise(keyframes)]
    if first >= table.head.size or n - 1 - last > gap or any(s > gap for s in steps):
        return math.nan, math.nan
    total = float(table.head[first] + table.tail(gap)[last])
    worst = max(float(table.head_worst[first]), float(table.tail(gap, worst=True)[last]))
    for a, s in zip(keyframes, steps, strict=False):
        total += float(table.seg[a, s])
        worst = max(worst, float(table.worst[a, s]))
    if not math.isfinite(total):  # a segment the table did not score (off its grid)
        return math.nan, math.nan
    return worst, total / dropped


EXACT_LIMIT = 5_000_000  # frames x keyframes up to which a budget is solved exactly (20 MB)


def plan(
    table: CostTable,
    target: int | None,
    price: float,
    exact_limit: int = EXACT_LIMIT,
    gap: int | None = None,
    blur: float = 0.0,
) -> Plan:
    """The plan for exactly ``target`` keyframes (the fewest the gap allows, if more), or the
    count ``price`` gives, with no gap over ``gap`` frames (default, and at most, the table's
    band); a keyframe blurrier than its neighbours costs up to ``blur`` more (:func:`blur_costs`).
    The first frame is always one of them. A budget is solved exactly while frames x keyframes
    <= ``exact_limit``; beyond, by the penalty search, completed by the cheapest changes where
    no penalty gives the count (memory stays O(N gap))."""
    n = table.frames
    if n == 0:
        return Plan((), 0, (), price, 0.0, gap or table.gap, (), 0.0, 0.0)
    gap = min(gap or table.gap, table.gap)
    seg, head, tail = _arrays(table, gap, blur)

    def solve(p: float) -> Array:
        flags: Array = _programme(seg, head, tail, gap, p)
        return flags

    flags = solve(price)
    if target is not None:
        target = min(target, n)
        fewer, more, price = _search(solve, target, n)
        flags = fewer
        if int(fewer.sum()) != target and n * target <= exact_limit:
            exact = _exact(seg, head, tail, gap, target)
            if int(exact.sum()) == target:
                flags = exact
        if int(flags.sum()) != target:
            options = [_complete(f, target, seg, head, tail, gap) for f in (fewer, more)]
            met = [f for f in options if int(f.sum()) == target] or options
            flags = min(met, key=lambda f: _objective(f, seg, head, tail, gap))
    return _plan_of(flags, table, seg, head, tail, gap, price)


def _plan_of(
    flags: Array,
    table: CostTable,
    seg: Array,
    head: Array,
    tail: Array,
    gap: int,
    price: float,
    bound: float | None = None,
) -> Plan:
    keyframes = tuple(int(k) for k in np.flatnonzero(flags))
    indices = tuple(table.indices[k] for k in keyframes)
    cost = float(_objective(flags, seg, head, tail, gap))
    worst, mean = figures(keyframes, table, gap)
    return Plan(
        keyframes,
        table.frames,
        indices,
        price,
        cost,
        gap,
        savings(keyframes, seg, head, tail, gap),
        worst,
        mean,
        bound,
    )


def bounded(table: CostTable, bound: float, gap: int | None = None, blur: float = 0.0) -> Plan:
    """The plan with the fewest keyframes such that no dropped frame costs more than ``bound``
    (the objective's cost of a frame: the mean over its pixels of the better of its two
    keyframes' errors), of those the least total cost (:func:`_fewest`); gaps of at most
    ``gap`` frames (default, and at most, the table's band). Its price is 0: no penalty was
    searched."""
    if not (math.isfinite(bound) and bound >= 0):
        raise ProcessingError(f"a bound on a frame's cost must be a number >= 0, got {bound!r}")
    n = table.frames
    gap = min(gap or table.gap, table.gap)
    if n == 0:
        return Plan((), 0, (), 0.0, 0.0, gap, (), 0.0, 0.0, bound)
    seg, head, tail = _arrays(table, gap, blur)
    worst = np.array(table.worst[:, : gap + 1])
    flags = _fewest(seg, worst, tail, table.tail(gap, worst=True), gap, bound)
    return _plan_of(flags, table, seg, head, tail, gap, 0.0, bound)


def _arrays(table: CostTable, gap: int, blur: float) -> tuple[Array, Array, Array]:
    """The programme's ``seg`` (with each keyframe's blur cost), ``head`` and ``tail``."""
    n = table.frames
    seg, tail = np.array(table.seg[:, : gap + 1]), table.tail(gap)
    if blur > 0:  # a keyframe ends one segment: its blur cost joins that segment's
        if table.sharpness is None:
            raise ProcessingError("a blur cost needs a cost table that measured sharpness")
        extra = blur_costs(table.sharpness, gap, blur)
        for s in range(1, gap + 1):
            seg[: n - s, s] += extra[s:]
    head = np.full(gap + 1, INF)
    head[0] = 0.0  # the first frame is a keyframe, as with every strategy: all others have one
    return seg, head, tail


def savings(
    keyframes: tuple[int, ...], seg: Array, head: Array, tail: Array, gap: int
) -> tuple[tuple[float, float], ...]:
    """Per keyframe ``c`` (positions, sorted), the cost of the frames between its neighbours ``a``
    and ``b`` with it (``seg[a, c - a] + seg[c, b - c]``, or ``head``/``tail`` at an end) and
    without it (``seg[a, b - a]``; ``inf`` for the first frame, which every plan keeps, and where
    ``b - a`` passes ``gap``)."""
    out = []
    for i, c in enumerate(keyframes):
        a = keyframes[i - 1] if i > 0 else None
        b = keyframes[i + 1] if i + 1 < len(keyframes) else None
        left = head[c] if a is None else seg[a, c - a]
        right = tail[c] if b is None else seg[c, b - c]
        if a is None:
            without = INF
        elif b is None:
            without = tail[a]
        else:
            without = seg[a, b - a] if b - a <= gap else INF
        out.append((float(left + right), float(without)))
    return tuple(out)


def _search(solve: Callable[[float], Array], target: int, n: int) -> tuple[Array, Array, float]:
    """The plans just below and just above ``target`` keyframes (the same plan twice when a
    penalty gives it exactly), by bisection on the penalty in log space (the programme's count
    falls as the penalty rises), and the penalty of the nearest."""
    lo, hi = 1e-9, 1e3 * max(n, 1)
    more, fewer = solve(lo), solve(hi)
    if int(more.sum()) <= target:
        return more, more, lo
    if int(fewer.sum()) >= target:
        return fewer, fewer, hi
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        trial = solve(mid)
        k = int(trial.sum())
        if k == target:
            return trial, trial, mid
        if k > target:
            lo, more = mid, trial
        else:
            hi, fewer = mid, trial
    return fewer, more, hi


def _complete(flags: Array, target: int, seg: Array, head: Array, tail: Array, gap: int) -> Array:
    """``target`` keyframes from ``flags``: the cheapest insertions (or removals) one at a time,
    then exchanges (the cheapest removal with the best insertion) while they lower the cost."""
    flags = flags.copy()
    while int(flags.sum()) != target:
        c = _best_change(flags, seg, head, tail, gap, int(flags.sum()) < target)
        if c < 0:
            return flags
        flags[c] = not flags[c]
    value = _objective(flags, seg, head, tail, gap)
    for _ in range(4 * target):
        trial = flags.copy()
        out = _best_change(trial, seg, head, tail, gap, False)
        if out < 0:
            break
        trial[out] = False
        trial[_best_change(trial, seg, head, tail, gap, True)] = True
        better = _objective(trial, seg, head, tail, gap)
        if not better < value - 1e-12:
            break
        flags, value = trial, better
    return flags
