"""Pass 1's banded cost table (:class:`CostTable`): for every pair of frames at most ``gap``
apart, the summed cost of explaining the frames between them from the two (each pixel from the
better of the two), kept as ``O(N gap)`` numbers while the frames stream past; long segments
scored at a coarser scale.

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
from .analysis import Small, coarser, laplacian_variance, small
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


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _between(before: Array, after: Array, uncovered: float) -> float:
    """The mean cost of a frame explained by two keyframes (:func:`_better` at each pixel)."""
    total = 0.0
    for k in range(before.size):
        total += _better(before[k], after[k], uncovered)
    return total / before.size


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
    shortest: int,
    uncovered: float,
    weight: float,
    seg: Array,
    worst: Array,
    tail: Array,
    head: Array,
    head_worst: Array,
) -> None:
    """Frame ``i``'s share of the band costs. ``before[g-1]`` is its cost map from frame
    ``i - g``, ``after[h-1]`` from ``i + h`` (``UNSEEN`` where that frame does not explain it):
    ``seg[a, s]`` gains, for ``a = i - g`` and ``shortest <= s = g + h <= gap``, the mean over
    the pixels of the better of the two frames' costs (:func:`_better`); ``tail[a, g]`` and
    ``head[b]`` the one-sided means (the ends of the log); each times ``weight``. ``worst[a, s]``
    keeps the largest of the means ``seg[a, s]`` gained (the segment's worst frame), and
    ``head_worst[b]`` of those ``head[b]`` gained.

    Each ``g`` writes its own row ``a``: the loop over it is parallel, and every sum is taken in
    one order whatever the threads (the cost maps are float32, their sums float64)."""
    p = before.shape[1]
    for t in prange(nb):  # g = 1, nb, 2, nb - 1, ...: both halves of the range get as much work
        g = t // 2 + 1 if t % 2 == 0 else nb - t // 2
        a = i - g
        b_map = before[g - 1]
        tail[a, g] = weight * _alone(b_map, uncovered) / p
        for h in range(max(1, shortest - g), min(na, gap - g) + 1):
            a_map = after[h - 1]
            total = 0.0
            for k in range(p):
                total += _better(b_map[k], a_map[k], uncovered)
            cost = weight * total / p
            seg[a, g + h] += cost
            worst[a, g + h] = max(worst[a, g + h], cost)
    for h in range(1, na + 1):
        if i + h <= gap:
            cost = weight * _alone(after[h - 1], uncovered) / p
            head[i + h] += cost
            head_worst[i + h] = max(head_worst[i + h], cost)


class _Band:
    """The band costs at one scale, as the frames arrive (:meth:`push`): every pair of frames at
    most ``gap`` apart scored, and the segments of ``shortest`` to ``gap`` frames summed.

    Each frame's cost explained by the keyframes ``probe`` frames before and after it is kept
    (``probes``); a band given a ``reference`` (the finer band's) weights each frame's share by
    the reference's probe over its own (:meth:`weight`)."""

    def __init__(
        self,
        gap: int,
        shortest: int,
        scorer: BatchScorer,
        uncovered: float,
        probe: int,
        reference: _Band | None = None,
    ) -> None:
        self.gap, self.shortest, self.uncovered = gap, shortest, uncovered
        self.scorer = scorer
        self.window = FrameWindow(gap + 1)  # frames n - gap .. n: the keys and every pending one
        self.pending: deque[_Pending] = deque()
        self.seg = np.zeros((64, gap + 1))
        self.worst = np.zeros((64, gap + 1))
        self.tail = np.zeros((64, gap + 1))
        self.head = np.zeros(gap + 1)
        self.head_worst = np.zeros(gap + 1)
        self.n = 0
        self.probe, self.reference = probe, reference
        self.probes: dict[int, float] = {}
        self.weights: list[float] = []  # per frame, in stream order
        self._last = 1.0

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
        # frame j still pending (all in the window: n - j <= gap)
        keys = min(n, gap)
        at = self.window.put(n, cur)
        pairs = [((n - g) % self.window.size, at) for g in range(1, keys + 1)]
        pairs += [(at, j % self.window.size) for j, *_ in pending]
        if pairs:
            maps = self.scorer.maps(self.window, pairs)
            before[:keys] = maps[:keys]
            for (_, _, _, a_maps, na), row in zip(pending, maps[keys:], strict=True):
                a_maps[na[0]] = row
                na[0] += 1
        pending.append((n, before, keys, after, [0]))
        while pending and pending[0][4][0] == gap:
            self._finish(pending.popleft())
        self.n += 1

    def close(self) -> None:
        while self.pending:
            self._finish(self.pending.popleft())
        self.seg, self.worst = self.seg[: self.n], self.worst[: self.n]
        self.tail = self.tail[: self.n]

    def weight(self, i: int, own: float | None) -> float:
        """Frame ``i``'s weight: the reference band's probe over this band's (``own``), where
        both measured one above 0; else the last frame's (1 before any)."""
        if self.reference is None:
            return 1.0
        theirs = self.reference.probes.pop(i, None)  # read once: the dict stays small
        if own is not None and theirs is not None and own > 0 and theirs > 0:
            self._last = theirs / own
        return self._last

    def _finish(self, item: _Pending) -> None:
        i, before, nb, after, na = item
        m = self.probe
        own = None
        if nb >= m and na[0] >= m:
            own = _between(before[m - 1], after[m - 1], self.uncovered)
            self.probes[i] = own
        weight = self.weight(i, own)
        self.weights.append(weight)
        _accumulate(
            i,
            before,
            nb,
            after,
            na[0],
            self.gap,
            self.shortest,
            self.uncovered,
            weight,
            self.seg,
            self.worst,
            self.tail,
            self.head,
            self.head_worst,
        )


COARSE = 4  # the far band's frames are this many times narrower than the analysis frames


class CostTable:
    """Pass 1: the band costs of a sequence, computed as the frames arrive.

    ``seg[a, s]``: summed cost of the frames strictly between keyframes ``a`` and ``a + s``
    (``1 <= s <= gap``), each pixel explained by the better of the two (:func:`_better`), and
    ``worst[a, s]`` the cost of the costliest of them (0 where there are none);
    ``head[b]``: of the frames before a first keyframe ``b`` (``b <= near``; ``head_worst[b]``
    the costliest of them); ``tail(a)``: of
    the frames after a last keyframe ``a``. Positions count frames of the stream from 0.

    Segments up to ``near`` frames are scored exactly at the analysis ``width``; longer ones
    (the far band, up to ``gap``) on frames ``COARSE`` times narrower, each frame's share times
    its ``scale``: the ratio of its cost at the two scales, explained by the keyframes
    ``near // 2`` frames either side of it (both bands score that pair), or the last frame's
    where that pair is not in the log or either cost is 0."""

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
        near: int | None = None,
    ) -> None:
        near = gap if near is None else max(1, min(near, gap))
        self.gap, self.near, self.uncovered = gap, near, uncovered
        scorer = BatchScorer(alpha, beta, uncovered)
        probe = max(1, near // 2)
        bands = [_Band(near, 1, scorer, uncovered, probe)]
        if gap > near:
            bands.append(_Band(gap, near, scorer, uncovered, probe, bands[0]))
        self.indices: list[int] = []  # the frames' own indices, in stream order
        sharp: list[float] = []  # variance of the Laplacian at <= 320 px wide, if asked for
        try:
            for frame in frames:
                self.indices.append(frame.index)
                if sharpness:
                    sharp.append(laplacian_variance(frame))
                cur = small(frame, width)
                bands[0].push(cur)
                if len(bands) > 1:
                    bands[1].push(coarser(cur, COARSE))
                if on_frame is not None:
                    on_frame()
        finally:
            scorer.close()
        for band in bands:
            band.close()
        n = self.frames = bands[0].n
        self.sharpness: Array | None = np.array(sharp) if sharpness else None  # for `blur`
        self.head, self.head_worst = bands[0].head, bands[0].head_worst
        self.seg = np.zeros((n, gap + 1))
        self.worst = np.zeros((n, gap + 1))  # the costliest frame of each segment
        self._tail = np.zeros((n, gap + 1))
        self.seg[:, : near + 1] = bands[0].seg
        self.worst[:, : near + 1] = bands[0].worst
        self._tail[:, : near + 1] = bands[0].tail
        self.scale = np.array(bands[-1].weights)  # per frame, its far band's weight
        if len(bands) > 1:
            self.seg[:, near + 1 :] = bands[1].seg[:, near + 1 :]
            self.worst[:, near + 1 :] = bands[1].worst[:, near + 1 :]
            self._tail[:, near + 1 :] = bands[1].tail[:, near + 1 :]

    def tail(self, gap: int | None = None, worst: bool = False) -> Array:
        """The cost of the frames after each possible last keyframe (inf beyond ``gap``, by
        default the table's); with ``worst``, of the costliest of them (0 for the last frame)."""
        n = self.frames
        out = np.full(n, INF)
        for a in range(max(0, n - 1 - min(gap or self.gap, self.gap)), n):
            after = self._tail[a, 1 : n - a]
            out[a] = float(after.max(initial=0.0) if worst else after.sum())
        return out
