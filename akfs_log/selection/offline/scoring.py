"""Pair scoring: the cost map of explaining one analysis frame from another (the paper's warp,
then ``alpha L1 + beta (1 - SSIM) / 2`` per pixel, :data:`UNSEEN` where the warp does not
reach), pair by pair (:class:`PairScorer`, pass 2) or many pairs in one parallel call
(:class:`BatchScorer`, pass 1).

The numba kernels of the offline strategy live here; they reuse the warp's scatter and the
metrics' SSIM (:mod:`..warp`, :mod:`..metrics`) so that both strategies share one definition.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ...frames import CameraModel
from ...jit import njit, prange
from ..metrics import SSIM_C1, SSIM_C2, SSIM_RADIUS, ssim_blur, ssim_of
from ..warp import MAX_DEPTH, MIN_DEPTH, _scatter, relative_transform, relative_transforms
from .analysis import Small

Array = np.ndarray
UNSEEN = -1.0  # the cost maps' mark of a pixel the keyframe does not explain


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


class FrameWindow:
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

    def maps(self, window: FrameWindow, pairs: list[tuple[int, int]]) -> Array | list[Array]:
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
