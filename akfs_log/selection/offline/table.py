"""Pass 1's banded cost table (:class:`CostTable`): for every pair of frames at most ``gap``
apart, the summed cost of explaining the frames between them from the two (each pixel from the
better of the two) and the costliest of those frames, kept as ``O(N gap)`` numbers while the
frames stream past; segments longer than ``free`` only between frames of a grid.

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
from .analysis import Small, laplacian_variance, small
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


@njit(cache=True, nogil=True, inline="always")
def _better(x: float, y: float, uncovered: float) -> float:
    """Two keyframes' cost-map values at one pixel: the lower where both explain it, the one that
    does where only one does, ``uncovered`` where neither does (without branches: SIMD lanes)."""
    inf = np.float32(np.inf)  # float32, as the maps are: 1.6x faster than float64 lanes
    x = x if x >= 0.0 else inf  # type: ignore[assignment]
    y = y if y >= 0.0 else inf  # type: ignore[assignment]
    m = min(x, y)
    return m if m < inf else uncovered


@njit(cache=True, nogil=True, inline="always", fastmath={"reassoc"})
def _alone(cost_map: Array, uncovered: float) -> float:
    """The summed cost of a frame explained by one keyframe alone."""
    total = 0.0
    for k in range(cost_map.size):
        total += _seen(cost_map[k], uncovered)
    return total


# reassociation lets LLVM sum the pixels on SIMD lanes: one fixed order for a build, whatever
# the threads (the float64 sums then differ from a serial sum's by a few ulps)
@njit(cache=True, nogil=True, parallel=True, fastmath={"reassoc"})
def _accumulate(
    i: int,
    before: Array,
    nb: int,
    after: Array,
    na: int,
    gap: int,
    free: int,
    grid: int,
    uncovered: float,
    seg: Array,
    worst: Array,
    tail: Array,
    head: Array,
    head_worst: Array,
) -> None:
    """Frame ``i``'s share of the band costs. ``before[g-1]`` is its cost map from frame
    ``i - g``, ``after[h-1]`` from ``i + h`` (``UNSEEN`` where that frame does not explain it):
    ``seg[a, s]`` gains, for ``a = i - g`` and ``s = g + h <= gap``, the mean over the pixels of
    the better of the two frames' costs (:func:`_better`), and ``worst[a, s]`` keeps the
    largest of those means (the segment's costliest frame); ``tail[a, g]`` and ``head[b]`` are
    the one-sided means (the ends of the log), ``head_worst[b]`` the largest of the latter.

    A segment longer than ``free`` frames counts only between frames on the ``grid`` (positions
    a multiple of it): only their maps are scored that far (:meth:`_Band.scored`); a tail that
    cannot be reached that way is ``inf`` (the other segments are marked by :meth:`_Band.close`).

    Each ``g`` writes its own row ``a``: the loop over it is parallel, and every sum is taken in
    one order whatever the threads (the cost maps are float32, their sums float64)."""
    p = before.shape[1]
    for t in prange(nb):  # g = 1, nb, 2, nb - 1, ...: both halves of the range get as much work
        g = t // 2 + 1 if t % 2 == 0 else nb - t // 2
        a = i - g
        b_map = before[g - 1]
        on_grid = a % grid == 0
        if g <= free or on_grid:
            tail[a, g] = _alone(b_map, uncovered) / p
        else:
            tail[a, g] = np.inf  # a last keyframe off the grid reaches no further than free
        for h in range(1, min(na, gap - g) + 1):
            if g + h > free and not (on_grid and (i + h) % grid == 0):
                continue
            a_map = after[h - 1]
            total = 0.0
            for k in range(p):
                total += _better(b_map[k], a_map[k], uncovered)
            cost = total / p
            seg[a, g + h] += cost
            worst[a, g + h] = max(worst[a, g + h], cost)
    for h in range(1, na + 1):
        if i + h <= gap and (h <= free or (i + h) % grid == 0):
            cost = _alone(after[h - 1], uncovered) / p
            head[i + h] += cost
            head_worst[i + h] = max(head_worst[i + h], cost)


class _Band:
    """The band costs as the frames arrive (:meth:`push`): the pairs of frames at most ``gap``
    apart that a segment may need (:meth:`scored`), and each segment's sum and costliest
    frame."""

    def __init__(
        self, gap: int, free: int, grid: int, scorer: BatchScorer, uncovered: float
    ) -> None:
        self.gap, self.free, self.grid, self.uncovered = gap, free, grid, uncovered
        self.scorer = scorer
        self.window = FrameWindow(gap + 1)  # frames n - gap .. n: the keys and every pending one
        self.pending: deque[_Pending] = deque()
        self.seg = np.zeros((64, gap + 1))
        self.worst = np.zeros((64, gap + 1))
        self.tail = np.zeros((64, gap + 1))
        self.head = np.zeros(gap + 1)
        self.head_worst = np.zeros(gap + 1)
        self.n = 0

    def scored(self, distance: int, key: int) -> bool:
        """Whether the pair of a frame and the keyframe at position ``key``, ``distance``
        frames from it, is scored: within ``free`` frames always, further only from the grid."""
        return distance <= self.free or key % self.grid == 0

    def push(self, cur: Small) -> None:
        n, gap, pending = self.n, self.gap, self.pending
        if n == self.seg.shape[0]:  # grow by doubling: O(N gap) numbers in all
            self.seg = np.concatenate([self.seg, np.zeros_like(self.seg)])
            self.worst = np.concatenate([self.worst, np.zeros_like(self.worst)])
            self.tail = np.concatenate([self.tail, np.zeros_like(self.tail)])
        shape = (gap, cur.gray.size)
        before = np.empty(shape, np.float32)
        after = np.empty(shape, np.float32)
        # one batch: the keys n - g (g = 1 .. K) explaining cur, and cur explaining each earlier
        # frame j still pending (all in the window: n - j <= gap), each where it is scored
        keys = min(n, gap)
        at, size = self.window.put(n, cur), self.window.size
        wanted = [g for g in range(1, keys + 1) if self.scored(g, n - g)]
        later = [item for item in pending if self.scored(n - item[0], n)]
        pairs = [((n - g) % size, at) for g in wanted] + [(at, j % size) for j, *_ in later]
        if pairs:
            maps = self.scorer.maps(self.window, pairs)
            for g, row in zip(wanted, maps[: len(wanted)], strict=True):
                before[g - 1] = row
            for (j, _, _, a_maps, _), row in zip(later, maps[len(wanted) :], strict=True):
                a_maps[n - j - 1] = row
        for item in pending:
            item[4][0] += 1  # one more frame after it (scored or not)
        pending.append((n, before, keys, after, [0]))
        while pending and pending[0][4][0] == gap:
            self._finish(pending.popleft())
        self.n += 1

    def close(self) -> None:
        while self.pending:
            self._finish(self.pending.popleft())
        self.seg, self.worst = self.seg[: self.n], self.worst[: self.n]
        self.tail = self.tail[: self.n]
        if self.free < self.gap:  # segments past free that do not join two frames of the grid
            starts = np.arange(self.n)[:, None]
            lengths = np.arange(self.gap + 1)[None, :]
            ends = starts + lengths
            off = (lengths > self.free) & (ends < self.n)
            off &= (starts % self.grid != 0) | (ends % self.grid != 0)
            self.seg[off] = np.inf
            self.worst[off] = np.inf
            firsts = np.arange(self.gap + 1)
            unreached = (firsts > self.free) & (firsts % self.grid != 0)
            self.head[unreached] = self.head_worst[unreached] = np.inf

    def _finish(self, item: _Pending) -> None:
        i, before, nb, after, na = item
        _accumulate(
            i,
            before,
            nb,
            after,
            na[0],
            self.gap,
            self.free,
            self.grid,
            self.uncovered,
            self.seg,
            self.worst,
            self.tail,
            self.head,
            self.head_worst,
        )


class CostTable:
    """Pass 1: the band costs of a sequence, computed as the frames arrive.

    ``seg[a, s]``: summed cost of the frames strictly between keyframes ``a`` and ``a + s``
    (``1 <= s <= gap``), each pixel explained by the better of the two (:func:`_better`), and
    ``worst[a, s]`` the cost of the costliest of them (0 where there are none); ``head[b]``: of
    the frames before a first keyframe ``b`` (``head_worst[b]`` the costliest of them);
    ``tail(a)``: of the frames after a last keyframe ``a``. Positions count frames of the stream
    from 0.

    Segments of up to ``free`` frames (all, by default) may start and end anywhere; longer ones
    only at positions that are a multiple of ``grid`` (``inf`` elsewhere), so that the pairs
    further than ``free`` apart are scored only from those frames: a long band at a fraction of
    its cost, every score exact."""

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
        free: int | None = None,
        grid: int = 1,
    ) -> None:
        if not (isinstance(grid, int) and grid >= 1):
            raise ValueError(f"grid must be an integer >= 1, got {grid!r}")
        free = gap if free is None else max(1, min(free, gap))
        self.gap, self.free, self.grid, self.uncovered = gap, free, grid, uncovered
        scorer = BatchScorer(alpha, beta, uncovered)
        band = _Band(gap, free, grid, scorer, uncovered)
        self.indices: list[int] = []  # the frames' own indices, in stream order
        sharp: list[float] = []  # variance of the Laplacian at <= 320 px wide, if asked for
        try:
            for frame in frames:
                self.indices.append(frame.index)
                if sharpness:
                    sharp.append(laplacian_variance(frame))
                band.push(small(frame, width))
                if on_frame is not None:
                    on_frame()
        finally:
            scorer.close()
        band.close()
        self.frames = band.n
        self.sharpness: Array | None = np.array(sharp) if sharpness else None  # for `blur`
        self.seg, self.worst, self._tail = band.seg, band.worst, band.tail
        self.head, self.head_worst = band.head, band.head_worst

    def tail(self, gap: int | None = None, worst: bool = False) -> Array:
        """The cost of the frames after each possible last keyframe (inf beyond ``gap``, by
        default the table's); with ``worst``, of the costliest of them (0 for the last frame)."""
        n = self.frames
        out = np.full(n, INF)
        for a in range(max(0, n - 1 - min(gap or self.gap, self.gap)), n):
            after = self._tail[a, 1 : n - a]
            out[a] = float(after.max(initial=0.0) if worst else after.sum())
        return out
