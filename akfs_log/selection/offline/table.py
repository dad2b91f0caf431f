"""Pass 1's banded cost table (:class:`CostTable`): for every pair of frames at most ``gap``
apart, the summed cost of explaining the frames between them from the two (the nearer where both
see a pixel), kept as ``O(N gap)`` numbers while the frames stream past.

Imports the pair scorers (:mod:`.scoring`) and the analysis frames; nothing of the programme.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable

import numpy as np

from ...frames import Frame
from ...jit import njit, prange
from .analysis import laplacian_variance, small
from .scoring import BatchScorer, FrameWindow

Array = np.ndarray
INF = math.inf
OnFrame = Callable[[], None] | None  # called once per analysed frame (progress)
# a frame whose band is still open: (position, its cost maps from the keys before it, how many,
# its cost maps as key of the frames after it, how many so far)
_Pending = tuple[int, "Array", int, "Array", list[int]]


@njit(cache=True, nogil=True, inline="always")
def _seen(x: float, uncovered: float) -> float:
    """A cost map's value: ``x`` where the keyframe explains the pixel, else ``uncovered``."""
    return x if x >= 0.0 else uncovered


@njit(cache=True, nogil=True)
def _split(cost_map: Array, unseen: Array) -> tuple[float, int]:
    """The sum of ``cost_map`` where its keyframe explains a pixel, and how many it does not;
    those pixels' indices go to ``unseen[:count]``, in order."""
    total = 0.0
    count = 0
    for k in range(cost_map.size):
        x = cost_map[k]
        if x >= 0.0:
            total += x
        else:
            unseen[count] = k
            count += 1
    return total, count


@njit(cache=True, nogil=True, inline="always")
def _fill(seen: float, unseen: Array, count: int, other: Array, uncovered: float) -> float:
    """``seen`` plus, at each pixel in ``unseen[:count]``, the other keyframe's cost."""
    total = seen
    for j in range(count):
        total += _seen(other[unseen[j]], uncovered)
    return total


@njit(cache=True, nogil=True, parallel=True)
def _accumulate(
    i: int,
    before: Array,
    nb: int,
    after: Array,
    na: int,
    gap: int,
    uncovered: float,
    seg: Array,
    tail: Array,
    head: Array,
) -> None:
    """Frame ``i``'s share of the band costs. ``before[g-1]`` is its cost map from frame
    ``i - g``, ``after[h-1]`` from ``i + h`` (``UNSEEN`` where that frame does not explain it):
    ``seg[a, s]`` gains, for ``a = i - g`` and ``s = g + h <= gap``, the mean over the pixels of
    the nearer frame's cost where both see a pixel (the earlier on a tie), of the one that sees it
    elsewhere, and ``uncovered`` where neither does; ``tail[a, g]`` and ``head[b]`` the one-sided
    means (the ends of the log).

    The nearer frame's share is summed once per map (:func:`_split`), so a pair costs only the
    pixels that frame does not see. Each ``g`` writes its own row ``a``: the loop over it is
    parallel, and every sum is taken in one order whatever the threads (the cost maps are
    float32, their sums float64)."""
    p = before.shape[1]
    seen_after = np.empty(na + 1)
    unseen_after = np.empty((na + 1, p), np.int32)
    count_after = np.empty(na + 1, np.int64)
    for h in range(1, na + 1):
        seen_after[h], count_after[h] = _split(after[h - 1], unseen_after[h])
    for t in prange(nb):  # g = 1, nb, 2, nb - 1, ...: both halves of the range get as much work
        g = t // 2 + 1 if t % 2 == 0 else nb - t // 2
        a = i - g
        b_map = before[g - 1]
        unseen = np.empty(p, np.int32)
        seen, count = _split(b_map, unseen)
        tail[a, g] = (seen + count * uncovered) / p
        for h in range(1, min(na, gap - g) + 1):
            if g <= h:  # the earlier keyframe is nearer: it explains what it sees
                total = _fill(seen, unseen, count, after[h - 1], uncovered)
            else:
                total = _fill(seen_after[h], unseen_after[h], count_after[h], b_map, uncovered)
            seg[a, g + h] += total / p
    for h in range(1, na + 1):
        if i + h <= gap:
            head[i + h] += (seen_after[h] + count_after[h] * uncovered) / p


class CostTable:
    """Pass 1: the band costs of a sequence, computed as the frames arrive.

    ``seg[a, s]``: summed cost of the frames strictly between keyframes ``a`` and ``a + s``
    (``1 <= s <= gap``); ``head[b]``: of the frames before a first keyframe ``b``; ``tail(a)``: of
    the frames after a last keyframe ``a``. Positions count frames of the stream from 0."""

    def __init__(
        self,
        frames: Iterable[Frame],
        gap: int,
        width: int,
        alpha: float,
        beta: float,
        uncovered: float,
        on_frame: OnFrame = None,
        sharpness: bool = False,
    ) -> None:
        self.gap = gap
        self.uncovered = uncovered
        scorer = BatchScorer(alpha, beta, uncovered)
        window = FrameWindow(gap + 1)  # frames n - gap .. n: the keys and every pending frame
        pending: deque[_Pending] = deque()
        seg = np.zeros((64, gap + 1))
        tail = np.zeros((64, gap + 1))
        head = np.zeros(gap + 1)
        n = 0
        self.indices: list[int] = []  # the frames' own indices, in stream order
        sharp: list[float] = []  # variance of the Laplacian at <= 320 px wide, if asked for

        try:
            for frame in frames:
                self.indices.append(frame.index)
                if sharpness:
                    sharp.append(laplacian_variance(frame))
                cur = small(frame, width)
                if n == seg.shape[0]:  # grow by doubling: O(N gap) numbers in all
                    seg = np.concatenate([seg, np.zeros_like(seg)])
                    tail = np.concatenate([tail, np.zeros_like(tail)])
                shape = (gap, cur.gray.size)
                before = np.empty(shape, np.float32)
                after = np.empty(shape, np.float32)
                # one batch: the keys n - g (g = 1 .. K) explaining cur, and cur explaining each
                # earlier frame j still pending (all in the window: n - j <= gap)
                keys = min(n, gap)
                at = window.put(n, cur)
                pairs = [((n - g) % window.size, at) for g in range(1, keys + 1)]
                pairs += [(at, j % window.size) for j, *_ in pending]
                if pairs:
                    maps = scorer.maps(window, pairs)
                    before[:keys] = maps[:keys]
                    for (_, _, _, a_maps, na), row in zip(pending, maps[keys:], strict=True):
                        a_maps[na[0]] = row
                        na[0] += 1
                pending.append((n, before, keys, after, [0]))
                while pending and pending[0][4][0] == gap:
                    self._finish(pending.popleft(), seg, tail, head)
                n += 1
                if on_frame is not None:
                    on_frame()
        finally:
            scorer.close()
        while pending:
            self._finish(pending.popleft(), seg, tail, head)
        self.frames = n
        self.sharpness: Array | None = np.array(sharp) if sharpness else None  # for `blur`
        self.seg = seg[:n]
        self._tail = tail[:n]
        self.head = head

    def _finish(self, item: _Pending, seg: Array, tail: Array, head: Array) -> None:
        i, before, nb, after, na = item
        _accumulate(i, before, nb, after, na[0], self.gap, self.uncovered, seg, tail, head)

    def tail(self, gap: int | None = None) -> Array:
        """The cost of the frames after each possible last keyframe (inf beyond ``gap``, by
        default the table's)."""
        n = self.frames
        out = np.full(n, INF)
        for a in range(max(0, n - 1 - min(gap or self.gap, self.gap)), n):
            out[a] = float(self._tail[a, 1 : n - a].sum())
        return out
