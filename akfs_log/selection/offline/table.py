"""Pass 1's banded cost table (:class:`CostTable`): for every pair of frames at most ``gap``
apart, the summed cost of explaining the frames between them from the two (each pixel from the
better of the two) and the costliest of those frames, kept as ``O(N gap)`` numbers while the
frames stream past; segments longer than ``free`` only between frames of a grid.

Imports the pair scorers (:mod:`.scoring`) and the analysis frames; nothing of the programme.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from ...errors import ProcessingError
from ...frames import Frame
from ...jit import njit
from ..fused import split
from .analysis import Small, laplacian_variance, small
from .scoring import BatchScorer, FrameWindow

Array = np.ndarray
INF = math.inf
OnFrame = Callable[[], None] | None  # called once per analysed frame (progress)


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
    m = x if x < y else y  # (not min(): each builtin's overload is compiled anew on an install)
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
@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _changed_mean(
    before: Array, after: Array, uncovered: float, change: float, hold: float, distance: float
) -> float:
    """The mean cost of a frame explained by two keyframes' maps: each pixel by :func:`_better`,
    except the changed region (both keyframes see the pixel and their costs differ by more than
    ``change``: the scene changed between them there), which one keyframe explains as a whole,
    the cheaper over it; plus ``hold`` times the frame's ``distance`` (in frames) to its nearer
    keyframe times the fraction of its pixels held: in the changed region, or seen by a keyframe
    and still explained at a cost above ``change`` (:func:`explained`, without branches). With
    ``change`` inf no pixel is changed or held: the mosaic rule."""
    total = 0.0
    first = 0.0
    second = 0.0
    moved = 0.0
    for k in range(before.size):
        x, y = before[k], after[k]
        changed = (x >= 0.0) & (y >= 0.0) & (abs(x - y) > change)
        cost = _better(x, y, uncovered)
        total += 0.0 if changed else cost
        first += x if changed else 0.0
        second += y if changed else 0.0
        missed = ((x >= 0.0) | (y >= 0.0)) & (cost > change)  # covered, still badly explained
        moved += 1.0 if changed | missed else 0.0
    whole = first if first < second else second
    return (total + whole + hold * distance * moved) / before.size


def changed_region(before: Array, after: Array, change: float) -> Array:
    """Where two keyframes' cost maps of one frame (``UNSEEN`` < 0 where a keyframe does not
    reach) disagree: both see the pixel and their costs differ by more than ``change``. A view
    change leaves the two agreeing on what both see; a change of the scene between them (a door
    that opened, a person who walked on) does not."""
    region: Array = (before >= 0) & (after >= 0) & (np.abs(before - after) > change)
    return region


def explained(
    before: Array,
    after: Array,
    uncovered: float,
    change: float,
    hold: float = 0.0,
    distance: float = 0.0,
) -> tuple[float, Array]:
    """The mean cost of a frame between two keyframes, as pass 1 counts it (:func:`_changed_mean`):
    each pixel from the better of the two where both see it, from the one that sees it where only
    one does, ``uncovered`` where neither does; but the changed region (:func:`changed_region`)
    from one keyframe as a whole, whichever explains it at the lower summed cost: two keyframes
    either side of a half-open door do not make a half-open door. Plus what holding a state the
    keyframes do not keep costs: ``hold`` per frame of ``distance`` to the nearer keyframe for
    each pixel of the changed region, and each one a keyframe sees but that is still explained
    at a cost above ``change`` (a person where neither keyframe shows one). Zero on static
    content; without it, since the photometric error of a moving thing stops growing once it
    has moved by its own size, a crossing would keep no more keyframes however long it lasts.
    Returns the mean and the changed region."""
    region = changed_region(before, after, change)
    inf = np.float32(np.inf)
    best = np.minimum(np.where(before >= 0, before, inf), np.where(after >= 0, after, inf))
    per_pixel = np.where(np.isfinite(best), best, np.float32(uncovered)).astype(np.float64)
    whole = min(
        float(before[region].sum(dtype=np.float64)), float(after[region].sum(dtype=np.float64))
    )
    covered = (before >= 0) | (after >= 0)
    held = region | (covered & (per_pixel > change))  # changed, or covered but still missed
    total = float(per_pixel[~region].sum()) + whole + hold * distance * np.count_nonzero(held)
    return total / before.size, region


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _segments(
    n: int,
    ring: Array,
    rows: Array,
    sizes: Array,
    after: Array,
    after_rows: Array,
    gap: int,
    free: int,
    grid: int,
    uncovered: float,
    change: float,
    hold: float,
    seg: Array,
    worst: Array,
    first: int,
    last: int,
) -> None:
    """Steps ``first .. last - 1`` of the ``min(n, gap) - 1`` segments that end at frame ``n``,
    now that its maps are in: ``seg[a, s]`` (``s = n - a``, 2 to ``gap``) the sum over the
    frames ``j`` between of the mean better cost of ``a -> j`` (frame ``j``'s maps from its keys:
    ``ring[j % slots, rows[j % slots, j - a]]``, ``sizes[j % slots]`` pixels) and ``n -> j``
    (``after[after_rows[n - j]]``), ``worst[a, s]``
    the largest of those means.
    A segment longer than ``free`` whose ends are not both on the ``grid`` is ``inf`` (its far
    maps were never scored: :meth:`_Band.scored`). Every ``s`` writes its own entry, each sum
    taken in frame order: the steps may run on several threads at once, with the same result.
    (Serial here: a ``prange`` kernel cost over a second of compiling on a fresh install.)"""
    slots = ring.shape[0]
    longest = n if n < gap else gap
    for t in range(first, last):  # s = 2, longest, 3, longest - 1, ...: balanced halves
        s = t // 2 + 2 if t % 2 == 0 else longest - t // 2
        a = n - s
        if s > free and not (a % grid == 0 and n % grid == 0):
            seg[a, s] = np.inf
            worst[a, s] = np.inf
            continue
        total = 0.0
        most = 0.0
        for j in range(a + 1, n):
            slot = j % slots
            p = sizes[slot]  # frame j's pixels (a log's camera model can change)
            key_map = ring[slot, rows[slot, j - a], :p]
            other = after[after_rows[n - j], :p]
            # (the mosaic rule too: with change = inf no pixel is changed or held; one kernel
            # fewer to compile, at some speed of the rule off)
            distance = float(j - a if j - a < n - j else n - j)
            cost = _changed_mean(key_map, other, uncovered, change, hold, distance)
            total += cost
            most = most if most > cost else cost
        seg[a, s] = total
        worst[a, s] = most


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _alone_means(
    maps: Array,
    sizes: Array,
    uncovered: float,
    change: float,
    hold: float,
    distances: Array,
    out: Array,
) -> None:
    """Each map's mean cost (its first ``sizes[r]`` pixels) with its keyframe alone
    (:func:`_alone`), into ``out``; with a ``change`` bound, plus ``hold`` times its frame's
    distance to the keyframe (``distances[r]``) for each pixel the keyframe sees but misses by
    more than ``change`` (:func:`alone_cost`)."""
    for r in range(maps.shape[0]):
        p = sizes[r]
        total = _alone(maps[r, :p], uncovered)
        if change < np.inf:
            moved = 0.0
            for k in range(p):
                moved += 1.0 if maps[r, k] > change else 0.0
            total += hold * distances[r] * moved
        out[r] = total / p


def alone_cost(
    cost_map: Array, uncovered: float, change: float, hold: float = 0.0, distance: float = 0.0
) -> tuple[float, Array]:
    """The mean cost of a frame explained by one keyframe alone (before the first keyframe or
    after the last: :func:`_alone_means`), and its changed region: with no second keyframe to
    tell a change of the scene from one of the view, every pixel the keyframe sees but misses by
    more than ``change``, held at ``hold`` per frame of ``distance`` (so that what moves after
    the last keyframe is not free to leave unkept)."""
    region: Array = cost_map > change  # UNSEEN (< 0) is never in it
    total = float(np.where(cost_map >= 0, cost_map, np.float32(uncovered)).sum(dtype=np.float64))
    return (total + hold * distance * np.count_nonzero(region)) / cost_map.size, region


class _Band:
    """The band costs as the frames arrive (:meth:`push`): the pairs of frames at most ``gap``
    apart that a segment may need (:meth:`scored`), and each segment's sum and costliest frame,
    complete when its last frame arrives.

    It keeps each of the last ``gap`` frames' maps from its keys (only those scored: a ring of
    ``gap + 1`` slots of at most ``free + (gap - free) // grid + 1`` maps): memory flat in the
    log's length."""

    def __init__(
        self,
        gap: int,
        free: int,
        grid: int,
        scorer: BatchScorer,
        uncovered: float,
        change: float,
        hold: float,
    ) -> None:
        self.gap, self.free, self.grid, self.uncovered = gap, free, grid, uncovered
        self.change, self.hold = change, hold
        self.scorer = scorer
        self.window = FrameWindow(gap + 1)  # frames n - gap .. n: the keys of the new frame
        self.slots = gap + 1
        self.most = free + (gap - free) // grid + 1  # the most keys one frame is scored from
        self.ring = np.empty((self.slots, self.most, 0), np.float32)  # widened by push
        self.rows = np.full((self.slots, gap + 1), -1, np.int64)  # slot, distance -> its row
        self.sizes = np.zeros(self.slots, np.int64)  # each slot's frame's pixels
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
        n, gap = self.n, self.gap
        if n == self.seg.shape[0]:  # grow by doubling: O(N gap) numbers in all
            self.seg = np.concatenate([self.seg, np.zeros_like(self.seg)])
            self.worst = np.concatenate([self.worst, np.zeros_like(self.worst)])
            self.tail = np.concatenate([self.tail, np.zeros_like(self.tail)])
        pixels = cur.gray.size
        if self.ring.shape[2] < pixels:  # the first frame, or a camera of more pixels
            wider = np.empty((self.slots, self.most, pixels), np.float32)
            wider[:, :, : self.ring.shape[2]] = self.ring
            self.ring = wider
        # one batch: the keys n - g explaining cur, and cur explaining each earlier frame
        # n - h, each pair where it is scored
        keys = min(n, gap)
        at, size = self.window.put(n, cur), self.window.size
        wanted = [g for g in range(1, keys + 1) if self.scored(g, n - g)]
        later = [h for h in range(1, keys + 1) if self.scored(h, n)]
        pairs = [((n - g) % size, at) for g in wanted] + [(at, (n - h) % size) for h in later]
        slot = n % self.slots
        self.rows[slot] = -1
        self.sizes[slot] = pixels
        # frame n after a last keyframe n - g: inf unless that map is scored (in _keep)
        distances = np.arange(1, keys + 1)
        self.tail[n - distances, distances] = np.inf
        if pairs:
            maps = self.scorer.maps(self.window, pairs)
            self._keep(n, slot, wanted, np.asarray(maps[: len(wanted)]))
            if later:
                after, after_sizes = self._stack(maps[len(wanted) :])
                after_rows = np.full(gap + 1, -1, np.int64)
                after_rows[later] = np.arange(len(later))
                ring, rows, sizes = self.ring, self.rows, self.sizes
                seg, worst = self.seg, self.worst

                def part(k: int, first: int, last: int) -> None:
                    _segments(n, ring, rows, sizes, after, after_rows, gap, self.free,
                              self.grid, self.uncovered, self.change, self.hold, seg, worst,
                              first, last)  # fmt: skip

                split(min(n, gap) - 1, part)
                if n <= gap:  # the frames before n, were it the first keyframe
                    self._head(n, after, after_sizes, after_rows)
        self.n += 1

    def _keep(self, n: int, slot: int, wanted: list[int], before: Array) -> None:
        """Frame ``n``'s maps from its keys ``n - g`` into its slot, and its tails."""
        if not wanted:
            return
        self.ring[slot, : len(wanted), : before.shape[1]] = before
        self.rows[slot, wanted] = np.arange(len(wanted))
        means = np.empty(len(wanted))
        sizes = np.full(len(wanted), before.shape[1], np.int64)
        distances = np.array(wanted, np.float64)  # frame n is g frames after its key n - g
        _alone_means(before, sizes, self.uncovered, self.change, self.hold, distances, means)
        self.tail[n - np.array(wanted), wanted] = means

    def _stack(self, maps: Array | list[Array]) -> tuple[Array, Array]:
        """The maps of one frame explaining earlier ones as one array (rows as wide as the
        widest, each with its own size where a camera changed)."""
        if isinstance(maps, np.ndarray):
            return maps, np.full(len(maps), maps.shape[1], np.int64)
        sizes = np.array([m.size for m in maps], np.int64)
        stacked = np.zeros((len(maps), int(sizes.max())), np.float32)
        for r, m in enumerate(maps):
            stacked[r, : m.size] = m
        return stacked, sizes

    def _head(self, b: int, after: Array, sizes: Array, after_rows: Array) -> None:
        """``head[b]``: frames ``0 .. b - 1`` (``after[after_rows[b - i]]``, ``sizes`` pixels)
        from ``b`` alone, were it the first keyframe (inf where those maps are not all
        scored)."""
        if not self.scored(b, b):
            self.head[b] = self.head_worst[b] = np.inf
            return
        order = after_rows[b - np.arange(b)]  # frame 0 first, as the sums run
        means = np.empty(b)
        distances = (b - np.arange(b)).astype(np.float64)
        _alone_means(
            after[order], sizes[order], self.uncovered, self.change, self.hold, distances, means
        )
        total = 0.0
        for mean in means:  # in frame order, as every band sum is taken
            total += float(mean)
        self.head[b], self.head_worst[b] = total, float(means.max())

    def close(self) -> None:
        self.seg, self.worst = self.seg[: self.n], self.worst[: self.n]
        self.tail = self.tail[: self.n]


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
        change: float = INF,
        hold: float = 0.0,
    ) -> None:
        if not (isinstance(grid, int) and grid >= 1):
            raise ProcessingError(f"a cost table's grid must be an integer >= 1, got {grid!r}")
        free = gap if free is None else max(1, min(free, gap))
        self.gap, self.free, self.grid, self.uncovered = gap, free, grid, uncovered
        self.change = change  # the changed region's bound (:func:`explained`; inf: none)
        self.hold = hold  # what a changed pixel costs per frame to its nearer keyframe
        scorer = BatchScorer(alpha, beta, uncovered)
        band = _Band(gap, free, grid, scorer, uncovered, change, hold)
        self.indices: list[int] = []  # the frames' own indices, in stream order
        self.stamps: list[int] = []  # and their stamps (ns)
        sharp: list[float] = []  # variance of the Laplacian at <= 320 px wide, if asked for
        for frame in frames:
            self.indices.append(frame.index)
            self.stamps.append(frame.timestamp_ns)
            if sharpness:
                sharp.append(laplacian_variance(frame))
            band.push(small(frame, width))
            if on_frame is not None:
                on_frame()
        band.close()
        self.frames = band.n
        self.sharpness: Array | None = np.array(sharp) if sharpness else None  # for `blur`
        self.seg, self.worst, self._tail = band.seg, band.worst, band.tail
        self.head, self.head_worst = band.head, band.head_worst

    def frames_within(self, seconds: float) -> int:
        """How many frames of this sequence's mean frame interval fit in ``seconds`` (at least
        1; the whole table without stamps that advance)."""
        span = (self.stamps[-1] - self.stamps[0]) / 1e9 if len(self.stamps) > 1 else 0.0
        if not (span > 0 and math.isfinite(seconds)):
            return max(self.frames, 1)
        # a thousandth of a frame: stamps are whole microseconds, 0.5 s at 30 Hz is 15 frames
        return max(1, math.floor(seconds * (self.frames - 1) / span + 1e-3))

    def tail(self, gap: int | None = None, worst: bool = False) -> Array:
        """The cost of the frames after each possible last keyframe (inf beyond ``gap``, by
        default the table's); with ``worst``, of the costliest of them (0 for the last frame)."""
        n = self.frames
        out = np.full(n, INF)
        for a in range(max(0, n - 1 - min(gap or self.gap, self.gap)), n):
            after = self._tail[a, 1 : n - a]
            out[a] = float(after.max(initial=0.0) if worst else after.sum())
        return out
