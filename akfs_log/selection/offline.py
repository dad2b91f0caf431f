"""The budgeted offline selector, ``optimal``: the keyframes that explain the whole log best.

akfs-log runs on recorded logs, so it can see every frame before choosing. The cost of explaining
frame ``i`` from keyframe ``j`` is the paper's own measure, per pixel at an analysis scale:
``alpha |I_i - I^_j| + beta (1 - SSIM) / 2`` where the warp of ``j`` covers the pixel, and
``uncovered`` where it does not. A dropped frame between keyframes ``a`` and ``b`` is explained,
pixel by pixel, by the nearer of the two in time where both see the pixel and by the one that does
elsewhere (so the *union* of their coverage counts, not each one alone); its cost is the mean over
the image. ``eval`` predicts dropped frames by the same rule (docs/EVALUATION.md). The plan
minimises the total cost of every dropped frame plus ``price`` per keyframe, with no gap longer
than ``max_gap_frames``:

* Pass 1 (:class:`CostTable`) streams the frames once and keeps only the band costs: for every
  pair ``a < b`` at most ``L = max_gap_frames`` apart, the summed cost of the frames between
  them, plus the one-sided costs at the two ends of the log. Memory: ``O(N L)`` numbers and
  ``O(L^2)`` cost maps in flight, never an ``N x K`` table.
* The programme (:func:`plan`) is a dynamic programme over the sequence with the penalty
  ``price`` (a Lagrangian relaxation of the count). For a budget of exactly ``K`` keyframes the
  penalty is searched by bisection; when no penalty gives ``K`` exactly (the count jumps), the
  nearest plan is completed by the cheapest insertions or removals, so the count is always ``K``.
* Pass 2 (:class:`OptimalSelector.update`) replays the plan frame by frame: each frame is compared
  with the last keyframe (error, mask) so the outputs carry the same channels as the paper's rule.

docs/EVALUATION.md has the figures that chose the defaults.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError, ProcessingError
from ..frames import CameraModel, Frame
from ..jit import njit, prange
from .base import DebugImages, Decision, OfflineSelector, Reason, SelectorConfig, dissimilarity
from .metrics import SSIM_C1, SSIM_C2, SSIM_RADIUS, ssim_blur, ssim_of
from .selector import prepare, resized
from .warp import MAX_DEPTH, MIN_DEPTH, _scatter, relative_transform, relative_transforms

Array = np.ndarray
SPREAD = 1.25  # with a budget, the longest gap over the mean gap (EVALUATION.md: 2 and 1.5)
INF = math.inf
OnFrame = Callable[[], None] | None  # called once per analysed frame (progress)
_Pending = tuple[int, "Array", int, "Array", list[int]]  # frame, before maps, count, after, count
UNSEEN = -1.0  # the cost maps' mark of a pixel the keyframe does not explain


# --- frames at the analysis scale ---------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Small:
    """A frame at the analysis scale, with the blurs of its own SSIM statistics."""

    gray: Array
    depth: Array
    pose: Array
    camera: CameraModel
    mu: Array  # blurred (gray - 0.5)
    sq: Array  # blurred (gray - 0.5)^2


def laplacian_variance(frame: Frame, width: int = 320) -> float:
    """Sharpness: the variance of the Laplacian of the gray image at most ``width`` wide (motion
    blur lowers it)."""
    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    if gray.shape[1] > width:
        size = (width, round(gray.shape[0] * width / gray.shape[1]))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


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


def analysis_scale(camera: CameraModel, width: int) -> float:
    return min(1.0, width / camera.width)


def analysis_frame(frame: Frame, width: int) -> Frame:
    """``frame`` reduced to the analysis scale as :func:`small` reduces it (same resizes), without
    the source's encoded images: what pass 2 needs of it, a few KB instead of a few MB.
    ``small(analysis_frame(f, w), w)`` equals ``small(f, w)``: the reduced camera is ``w`` wide,
    so the analysis scale of the reduced frame is 1 and nothing is resized twice."""
    scale = analysis_scale(frame.camera, width)
    rgb, depth, camera = frame.rgb, frame.depth, frame.camera
    if scale != 1.0:
        camera = camera.scaled(scale)
        rgb, depth = resized(rgb, depth, camera)
    source = frame.source
    if source is not None:
        source = dataclasses.replace(source, rgb_encoded=None, depth_units=None)
    return dataclasses.replace(frame, rgb=rgb, depth=depth, camera=camera, source=source)


def small(frame: Frame, width: int) -> Small:
    p = prepare(frame, analysis_scale(frame.camera, width))
    centred = p.gray - np.float32(0.5)
    return Small(
        p.gray, p.depth, p.pose, p.camera, ssim_blur(centred), ssim_blur(centred * centred)
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _project_all(
    depth: Array,
    xr: Array,
    yr: Array,
    T: Array,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    ho: int,
    wo: int,
    target: Array,
    ztarget: Array,
) -> None:
    """The target pixel (linear index, -1 = none) and transformed depth of every source pixel.
    Without branches, so that it runs on SIMD lanes: every pixel is projected and the tests
    only choose the index (IEEE division: a pixel that fails them may divide by 0)."""
    h, w = depth.shape
    for v in range(h):
        for u in range(w):
            z = np.float64(depth[v, u])
            x = xr[u] * z
            y = yr[v] * z
            zt = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
            uf = np.rint(fx * (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]) / zt + cx)
            vf = np.rint(fy * (T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]) / zt + cy)
            inside = (
                (z > MIN_DEPTH)  # also rejects NaN
                & (z < MAX_DEPTH)
                & (zt > MIN_DEPTH)
                & (uf >= 0.0)
                & (uf < wo)
                & (vf >= 0.0)
                & (vf < ho)
            )
            i = v * w + u
            target[i] = np.int64(vf) * wo + np.int64(uf) if inside else -1
            ztarget[i] = zt


@njit(cache=True, nogil=True)
def _warp_fill(
    src: Array,
    depth: Array,
    xr: Array,
    yr: Array,
    T: Array,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    cur: Array,
    warped: Array,
    zbuf: Array,
    mask: Array,
    stats: Array,
) -> int:
    """The forward warp of :mod:`.warp` serially, which at the analysis scale beats the parallel
    kernels' start-up: its rounding to the nearest pixel, z-buffer and tie rule (its
    :func:`~.warp._scatter`; the projection divides by the depth where :mod:`.warp` multiplies by
    its inverse); then the SSIM inputs of the filled warp (``stats[..., 0:3]`` = y, y^2, x y,
    centred on 0.5). Returns ``|M|``."""
    ho, wo = cur.shape
    target = np.empty(depth.size, np.int64)
    ztarget = np.empty(depth.size, np.float64)
    _project_all(depth, xr, yr, T, fx, fy, cx, cy, ho, wo, target, ztarget)
    _scatter(src, target, ztarget, warped, zbuf)
    # flat views (every array here is C-contiguous), so that the loop runs on SIMD lanes
    x, y, z, m, st = cur.ravel(), warped.ravel(), zbuf.ravel(), mask.ravel(), stats.ravel()
    count = 0
    half = np.float32(0.5)
    for i in range(x.size):
        seen = z[i] < np.inf
        m[i] = seen
        count += seen
        a = x[i] - half
        b = (y[i] if seen else x[i]) - half
        st[3 * i] = b
        st[3 * i + 1] = b * b
        st[3 * i + 2] = a * b
    return count


@njit(cache=True, nogil=True, inline="always")
def _pixel_cost(x: float, y: float, ssim: float, alpha: float, beta: float) -> float:
    """The paper's error at one pixel: ``alpha |x - y| + beta (1 - SSIM) / 2``, the SSIM term
    clipped to [0, 1]."""
    d = abs(np.float64(x) - np.float64(y))
    return alpha * d + beta * min(max((1.0 - ssim) / 2.0, 0.0), 1.0)


@njit(cache=True, nogil=True)
def _cost_map(
    cur: Array,
    warped: Array,
    mask: Array,
    mu_x: Array,
    e_xx: Array,
    blurred: Array,
    alpha: float,
    beta: float,
    uncovered: float,
    out: Array,
    ssim_out: Array,
) -> tuple[float, float, int]:
    """The per-pixel cost map into ``out`` (``UNSEEN`` off the mask); returns (sum L1 over M,
    sum SSIM over M, |M|)."""
    h, w = cur.shape
    l1 = 0.0
    s_sum = 0.0
    n = 0
    for v in range(h):
        for u in range(w):
            y = blurred[v, u]
            s = ssim_of(mu_x[v, u], y[0], e_xx[v, u], y[1], y[2], SSIM_C1, SSIM_C2)
            ssim_out[v, u] = s
            if mask[v, u]:
                out[v, u] = _pixel_cost(cur[v, u], warped[v, u], s, alpha, beta)
                l1 += abs(np.float64(cur[v, u]) - np.float64(warped[v, u]))
                s_sum += s
                n += 1
            else:
                out[v, u] = UNSEEN
    return l1, s_sum, n


@dataclass(frozen=True)
class PairResult:
    cost: float  # mean of the cost map
    photo: float  # mean L1 over the mask (NaN if empty)
    ssim: float  # 1 - mean SSIM over the mask (NaN if empty)
    mask_ratio: float


class PairScorer:
    """Cost maps of explaining one analysis frame from another (owns its buffers)."""

    def __init__(self, alpha: float, beta: float, uncovered: float) -> None:
        self.alpha, self.beta, self.uncovered = alpha, beta, uncovered
        self._shape: tuple[int, ...] = ()
        self._rays: dict[tuple[float, ...], tuple[Array, Array]] = {}

    def _buffers(self, shape: tuple[int, ...]) -> None:
        if shape != self._shape:
            self.warped = np.zeros(shape, np.float32)
            self.ssim_map = np.empty(shape, np.float32)
            self.mask = np.zeros(shape, np.bool_)
            self._zbuf = np.empty(shape, np.float64)
            self._stats = np.empty((*shape, 3), np.float32)
            self._shape = shape

    def _ray_tables(self, c: CameraModel) -> tuple[Array, Array]:
        key = (c.width, c.height, c.fx, c.fy, c.cx, c.cy)
        if key not in self._rays:
            self._rays = {
                key: ((np.arange(c.width) - c.cx) / c.fx, (np.arange(c.height) - c.cy) / c.fy)
            }
        return self._rays[key]

    def score(self, key: Small, cur: Small, out: Array) -> PairResult:
        """Writes the cost map of explaining ``cur`` from ``key`` into ``out``."""
        self._buffers(cur.gray.shape)
        xr, yr = self._ray_tables(key.camera)
        c = cur.camera
        count = _warp_fill(
            key.gray,
            key.depth,
            xr,
            yr,
            relative_transform(key.pose, cur.pose),
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            cur.gray,
            self.warped,
            self._zbuf,
            self.mask,
            self._stats,
        )
        l1, s_sum, n = _cost_map(
            cur.gray,
            self.warped,
            self.mask,
            cur.mu,
            cur.sq,
            ssim_blur(self._stats),
            self.alpha,
            self.beta,
            self.uncovered,
            out,
            self.ssim_map,
        )
        nan = math.nan
        covered_cost = float(out.sum(dtype=np.float64)) - UNSEEN * (out.size - n)
        return PairResult(
            (covered_cost + self.uncovered * (out.size - n)) / out.size,
            l1 / n if n else nan,
            1.0 - s_sum / n if n else nan,
            count / cur.gray.size,
        )


@njit(cache=True, nogil=True, parallel=True)
def _warp_fill_many(
    src_gray: Array,
    src_depth: Array,
    si: Array,
    xr: Array,
    yr: Array,
    Ts: Array,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    dst_gray: Array,
    di: Array,
    warped: Array,
    zbuf: Array,
    mask: Array,
    padded: Array,
) -> None:
    """:func:`_warp_fill` for pairs ``p`` (source ``si[p]``, target ``di[p]``) in parallel; the
    SSIM inputs go into ``padded[p]`` between ``SSIM_RADIUS`` rows of reflected padding above and
    below (BORDER_REFLECT), so that one blur over the stacked pairs equals a blur of each."""
    r = padded.shape[1] - warped.shape[1]
    r //= 2
    h = warped.shape[1]
    for p in prange(si.shape[0]):
        stats = padded[p, r : r + h]
        _warp_fill(
            src_gray[si[p]],
            src_depth[si[p]],
            xr,
            yr,
            Ts[p],
            fx,
            fy,
            cx,
            cy,
            dst_gray[di[p]],
            warped[p],
            zbuf[p],
            mask[p],
            stats,
        )
        for i in range(r):
            padded[p, r - 1 - i] = padded[p, r + i]
            padded[p, r + h + i] = padded[p, r + h - 1 - i]


@njit(cache=True, nogil=True, error_model="numpy")
def _costs(
    cur: Array,
    warped: Array,
    mask: Array,
    mu_x: Array,
    e_xx: Array,
    blurred: Array,
    alpha: float,
    beta: float,
    out: Array,
) -> None:
    """:func:`_cost_map`'s ``out`` alone, of flattened maps (``blurred``: 3 values a pixel),
    without branches: so it runs on SIMD lanes."""
    for i in range(cur.size):
        s = ssim_of(
            mu_x[i],
            blurred[3 * i],
            e_xx[i],
            blurred[3 * i + 1],
            blurred[3 * i + 2],
            SSIM_C1,
            SSIM_C2,
        )
        cost = _pixel_cost(cur[i], warped[i], s, alpha, beta)
        out[i] = cost if mask[i] else UNSEEN


@njit(cache=True, nogil=True, parallel=True)
def _cost_maps(
    dst_gray: Array,
    dst_mu: Array,
    dst_sq: Array,
    di: Array,
    warped: Array,
    mask: Array,
    blurred: Array,
    alpha: float,
    beta: float,
    out: Array,
) -> None:
    """The cost map of every pair into ``out[p]`` (``blurred`` padded as ``_warp_fill_many``
    pads)."""
    h = warped.shape[1]
    r = (blurred.shape[1] - h) // 2
    for p in prange(di.shape[0]):
        d = di[p]
        _costs(
            dst_gray[d].ravel(),
            warped[p].ravel(),
            mask[p].ravel(),
            dst_mu[d].ravel(),
            dst_sq[d].ravel(),
            blurred[p, r : r + h].ravel(),
            alpha,
            beta,
            out[p].ravel(),  # a view: ``out`` is C-contiguous
        )


def _blur_rows(padded: Array, out: Array) -> None:
    """:func:`ssim_blur` of stacked padded pairs ``(n, rows, w, 3)`` into ``out``."""
    n, rows, w, _ = padded.shape
    ssim_blur(padded.reshape(n * rows, w, 3), out.reshape(n * rows, w, 3))


class _Window:
    """The last ``size`` analysis frames, stacked: frame ``n`` in slot ``n % size``. A frame's
    batch indexes the slots instead of stacking copies of its ~60 frames every frame."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.frames: list[Small | None] = [None] * size
        self.camera: CameraModel | None = None
        self.mixed = False  # frames of more than one camera model: scored pair by pair

    def put(self, n: int, f: Small) -> int:
        """Keeps ``f`` as frame ``n``; returns its slot."""
        k = n % self.size
        if self.camera is None:
            self.camera = f.camera
            stack = (self.size, *f.gray.shape)
            self.gray, self.depth = np.zeros(stack, np.float32), np.zeros(stack, np.float32)
            self.mu, self.sq = np.zeros(stack, np.float32), np.zeros(stack, np.float32)
            self.pose = np.tile(np.eye(4), (self.size, 1, 1))
        self.mixed = self.mixed or f.camera != self.camera
        self.frames[k] = f
        if not self.mixed:
            self.gray[k], self.depth[k], self.mu[k], self.sq[k] = f.gray, f.depth, f.mu, f.sq
            self.pose[k] = f.pose
        return k


class BatchScorer:
    """The cost maps of many pairs at once: :class:`PairScorer`'s arithmetic, one parallel call
    per step for all of them instead of five calls per pair (at the analysis scale the calls,
    not the pixels, were the cost)."""

    def __init__(self, alpha: float, beta: float, uncovered: float) -> None:
        self.alpha, self.beta, self.uncovered = alpha, beta, uncovered
        self._single = PairScorer(alpha, beta, uncovered)  # for its ray tables
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="akfs-blur")

    def close(self) -> None:
        self._pool.shutdown()

    def maps(self, window: _Window, pairs: list[tuple[int, int]]) -> Array | list[Array]:
        """Cost maps (flat, one per pair) of explaining the frame in slot ``j`` of ``window`` from
        the one in slot ``i``, for each ``(i, j)`` in ``pairs``."""
        c = window.camera
        assert c is not None, "an empty window"
        if window.mixed:  # more than one camera model: pair by pair, each the size of its target
            rows = []
            for i, j in pairs:
                key, cur = window.frames[i], window.frames[j]
                assert key is not None and cur is not None
                row = np.empty(cur.gray.shape, np.float32)
                self._single.score(key, cur, row)
                rows.append(row.reshape(-1))
            return rows
        h, w = window.gray.shape[1:]
        n = len(pairs)
        si = np.array([i for i, _ in pairs], np.int64)
        di = np.array([j for _, j in pairs], np.int64)
        Ts = relative_transforms(window.pose[si], window.pose[di])
        g, d = window.gray, window.depth
        xr, yr = self._single._ray_tables(c)
        warped = np.empty((n, h, w), np.float32)
        zbuf = np.empty((n, h, w), np.float64)
        mask = np.empty((n, h, w), np.bool_)
        padded = np.empty((n, h + 2 * SSIM_RADIUS, w, 3), np.float32)
        _warp_fill_many(
            g, d, si, xr, yr, Ts, c.fx, c.fy, c.cx, c.cy, g, di, warped, zbuf, mask, padded
        )
        blurred = np.empty_like(padded)
        half = n // 2  # two blurs on two threads (OpenCV does not split a small one itself)
        halves = [(padded[:half], blurred[:half]), (padded[half:], blurred[half:])]
        job = self._pool.submit(_blur_rows, *halves[0]) if half else None
        _blur_rows(*halves[1])
        if job is not None:
            job.result()
        out = np.empty((n, h, w), np.float32)
        _cost_maps(
            g,
            window.mu,
            window.sq,
            di,
            warped,
            mask,
            blurred,
            self.alpha,
            self.beta,
            out,
        )
        return out.reshape(n, h * w)


# --- pass 1: the band costs ---------------------------------------------------------------------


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
        window = _Window(gap + 1)  # frames n - gap .. n: the keys and every pending frame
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


# --- the programme -------------------------------------------------------------------------------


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


@njit(cache=True, nogil=True)
def _programme(seg: Array, head: Array, tail: Array, gap: int, price: float) -> Array:
    """The keyframe flags minimising total cost + price per keyframe (gaps <= ``gap``)."""
    n = seg.shape[0]
    best = np.full(n, np.inf)
    back = np.full(n, -1, np.int64)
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
    flags = np.zeros(n, np.bool_)
    k = _cheapest_end(best, tail)
    while k >= 0:
        flags[k] = True
        k = back[k]
    return flags


@njit(cache=True, nogil=True)
def _exact(seg: Array, head: Array, tail: Array, gap: int, count: int) -> Array:
    """The keyframe flags of least cost with exactly ``count`` keyframes (gaps <= ``gap``): the
    programme over (frame, count), with a ``count x N`` table of back pointers."""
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


@dataclass(frozen=True)
class Plan:
    keyframes: tuple[int, ...]  # positions in the stream
    frames: int
    indices: tuple[int, ...]  # the keyframes' frame indices
    price: float  # the penalty the plan was found at
    cost: float  # total cost of the dropped frames
    gap: int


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
        return Plan((), 0, (), price, 0.0, gap or table.gap)
    gap = min(gap or table.gap, table.gap)
    seg, tail = np.array(table.seg[:, : gap + 1]), table.tail(gap)
    if blur > 0:  # a keyframe ends one segment: its blur cost joins that segment's
        if table.sharpness is None:
            raise ProcessingError("a blur cost needs a cost table that measured sharpness")
        extra = blur_costs(table.sharpness, gap, blur)
        for s in range(1, gap + 1):
            seg[: n - s, s] += extra[s:]
    head = np.full(gap + 1, INF)
    head[0] = 0.0  # the first frame is a keyframe, as with every strategy: all others have one

    def solve(p: float) -> Array:
        flags: Array = _programme(seg, head, tail, gap, p)
        return flags

    flags = solve(price)
    if target is not None:
        target = min(target, n)
        fewer, more, price = _search(solve, target, n, price)
        flags = fewer
        if int(fewer.sum()) != target and n * target <= exact_limit:
            exact = _exact(seg, head, tail, gap, target)
            if int(exact.sum()) == target:
                flags = exact
        if int(flags.sum()) != target:
            options = [_complete(f, target, seg, head, tail, gap) for f in (fewer, more)]
            met = [f for f in options if int(f.sum()) == target] or options
            flags = min(met, key=lambda f: _objective(f, seg, head, tail, gap))
    keyframes = tuple(int(k) for k in np.flatnonzero(flags))
    indices = tuple(table.indices[k] for k in keyframes)
    cost = float(_objective(flags, seg, head, tail, gap))
    return Plan(keyframes, n, indices, price, cost, gap)


def _search(
    solve: Callable[[float], Array], target: int, n: int, price: float
) -> tuple[Array, Array, float]:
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


# --- the selector --------------------------------------------------------------------------------


class OptimalSelector(OfflineSelector):
    """The offline strategy behind the :class:`Selector` interface: :meth:`analyse` (pass 1 and
    the programme), then the usual ``update`` per frame replays the plan."""

    name = "optimal"

    def __init__(
        self,
        config: SelectorConfig | None,
        keep_debug: bool,
        price: float,
        max_gap_frames: int,
        width: int,
        uncovered: float,
        blur: float,
    ) -> None:
        """The parameters and their defaults are in the registry (``make_selector("optimal")``):
        ``price`` per keyframe without a budget, the longest gap ``max_gap_frames`` (without a
        budget), the analysis ``width`` and the cost of an ``uncovered`` pixel."""
        if not (math.isfinite(price) and price > 0):
            raise ConfigError(f"`price` must be a number > 0, got {price!r}")
        if not (isinstance(max_gap_frames, int) and max_gap_frames >= 1):
            raise ConfigError(f"`max_gap_frames` must be an integer >= 1, got {max_gap_frames!r}")
        if not (isinstance(width, int) and width >= 8):
            raise ConfigError(f"`width` must be an integer >= 8, got {width!r}")
        for name, value in (("uncovered", uncovered), ("blur", blur)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"`{name}` must be a number >= 0, got {value!r}")
        self.blur = blur
        self.config = config or SelectorConfig()
        self.keep_debug = keep_debug
        self.price, self.max_gap, self.width, self.uncovered = (
            price,
            max_gap_frames,
            width,
            uncovered,
        )
        self.table: CostTable | None = None
        self.plan: Plan | None = None
        self.reset()

    def gap_for(self, frames: int | None, target: int | None) -> int:
        """The band, the longest gap a plan may leave: ``max_gap_frames`` without a budget; with
        one, ``SPREAD`` times the mean gap of ``target`` keyframes over ``frames``."""
        if frames is None or target is None:
            return self.max_gap
        return max(2, math.ceil(SPREAD * frames / max(target, 1)))

    def costs(self, frames: Iterable[Frame], gap: int, on_frame: OnFrame = None) -> CostTable:
        c = self.config
        return CostTable(
            frames, gap, self.width, c.alpha, c.beta, self.uncovered, on_frame, self.blur > 0
        )

    def analyse(
        self,
        frames: Iterable[Frame],
        target: int | None = None,
        length: int | None = None,
        table: CostTable | None = None,
        on_frame: OnFrame = None,
    ) -> Plan:
        """Pass 1 over ``frames`` (``length``: their number, or an upper bound, if known) and the
        programme; ``table`` reuses an earlier pass 1 over the same frames."""
        gap = self.gap_for(length, target)
        if table is None or table.gap < gap or (self.blur > 0 and table.sharpness is None):
            table = self.costs(frames, gap, on_frame)
        self.table = table
        self.plan = plan(table, target, self.price, gap=gap, blur=self.blur)
        self.reset()
        return self.plan

    # pass 2 ---------------------------------------------------------------------------------

    def reset(self) -> None:
        self._position = 0
        self._key: tuple[int, Small] | None = None
        self._mask: Array | None = None
        self._chosen = set(self.plan.indices) if self.plan else set()
        self._scorer = PairScorer(self.config.alpha, self.config.beta, self.uncovered)

    @property
    def mask(self) -> Array | None:
        return self._mask

    def decisions(self, frames: Iterable[Frame]) -> Iterator[tuple[Frame, Decision]]:
        if self.plan is None:  # both passes over frames held in memory
            frames = frames if isinstance(frames, Sequence) else list(frames)
            self.analyse(frames, None, len(frames))
        return super().decisions(frames)

    def update(self, frame: Frame) -> Decision:
        if self.plan is None:
            raise ProcessingError("the optimal strategy needs its analysis pass first")
        if self._position >= self.plan.frames:
            raise ProcessingError(
                f"the input gave more frames the second time ({self._position + 1}) than in the "
                f"analysis pass ({self.plan.frames})"
            )
        selected = frame.index in self._chosen
        self._position += 1
        cur = small(frame, self.width)
        nan = math.nan
        reference = self._key[0] if self._key else None
        result = None
        debug = None
        if self._key is not None:
            cost_map = np.empty(cur.gray.shape, np.float32)
            result = self._scorer.score(self._key[1], cur, cost_map)
            self._mask = self._scorer.mask.copy()
            if self.keep_debug:
                debug = DebugImages(
                    cur.gray, self._scorer.warped.copy(), self._scorer.ssim_map.copy(), self._mask
                )
        else:  # the first frame: it explains itself
            result = PairResult(0.0, 0.0, 0.0, 1.0)
            self._mask = np.ones(cur.gray.shape, np.bool_)
            if self.keep_debug:
                debug = DebugImages(cur.gray, cur.gray, np.ones_like(cur.gray), self._mask)
        if selected:
            self._key = (frame.index, cur)
        p = self.plan
        reason = (
            (Reason.FIRST if reference is None else Reason.PLANNED) if selected else Reason.BELOW
        )
        return Decision(
            frame.index,
            frame.timestamp_ns,
            selected,
            reference,
            result.cost,
            result.photo,
            result.ssim,
            nan,
            nan,
            nan,
            nan,
            0.0,
            result.mask_ratio,
            reason,
            f"{len(p.keyframes)} of {p.frames}, price {p.price:.3g}"
            if reason is Reason.PLANNED
            else "",
            debug,
        )


__all__ = [
    "CostTable",
    "OptimalSelector",
    "Plan",
    "dissimilarity",
    "plan",
]
