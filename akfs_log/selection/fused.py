"""The one pair-scoring kernel of the default strategy (pass 1 and 2, eval's judge) and of the
paper's adaptive one: for each pair of frames, the warp of the key into the current view
(:mod:`.warp`'s projection rule, z-buffer and tie rule), the SSIM statistics of the filled warp,
their Gaussian window done here (separable, float32, reflected borders) and the cost map
``alpha L1 + beta (1 - SSIM) / 2`` (:data:`UNSEEN` off the mask), with no intermediate image
leaving the kernel but the ones a caller shows.

The window is :mod:`.window`'s. What depends on one frame alone (its centred gray's blurred mean
and second moment) is blurred once per frame by :func:`~.window.frame_blurs`, with the same
code, so that a frame explained by itself has an SSIM of exactly 1.

Serial and free of the GIL: a caller splits a batch of pairs over its threads (a ``prange``
kernel cost seconds of compiling on every fresh install for what two threads do as well).
Images are ``(h, w)`` and stacks ``(frames, h, w)``; the key's gray and depth are flat (``(frames,
h * w)``) for the projection and the scatter, which index pixels by one number. Views, ``ravel``
and ``reshape`` are made outside the kernels: inside, their overloads cost a fresh install more
compiling than the kernels' own arithmetic.

May import the frame model, the warp's, the window's and the metrics' definitions only
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from ..frames import CameraModel
from ..jit import njit
from .metrics import SSIM_C1, SSIM_C2, ssim_of
from .warp import MAX_DEPTH, MIN_DEPTH, _scatter, relative_transform
from .window import BAND, HALF_TAPS, RADIUS, Rings, _blur_down, _fill_along

Array = np.ndarray
UNSEEN = -1.0  # the cost maps' mark of a pixel the keyframe does not explain


class Scratch:
    """What :func:`_score_pairs` works in, for one thread: made once for a frame size (the
    scatter gets flat views of the warp and the z-buffer; the window its :class:`Rings`)."""

    def __init__(self, h: int, w: int) -> None:
        self.warped = np.zeros((h, w), np.float32)
        self.mask = np.zeros((h, w), np.bool_)
        self.ssim_map = np.empty((h, w), np.float32)
        self.zbuf = np.empty((h, w), np.float64)
        self.target = np.empty(h * w, np.int64)  # a key of the same size, by default
        self.ztarget = np.empty(h * w, np.float64)
        self.rings = Rings(h, w)

    def sources(self, pixels: int) -> None:
        """Room for a key of ``pixels`` pixels (a pair scorer's key may be of another size)."""
        if self.target.size != pixels:
            self.target = np.empty(pixels, np.int64)
            self.ztarget = np.empty(pixels, np.float64)

    def arrays(self) -> tuple[Array, ...]:
        """In :func:`_score_pairs`'s order."""
        r = self.rings
        return (self.warped, self.warped.reshape(-1), self.mask, self.ssim_map, self.zbuf,
                self.zbuf.reshape(-1), self.target, self.ztarget, r.pad, r.ring, r.band, r.cols,
                r.lines)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _project_all(
    depth: Array,
    hs: int,
    ws: int,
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
    """The target pixel (flat index into an ``ho x wo`` image, -1 = none) and transformed depth
    of every pixel of the flat ``hs x ws`` source ``depth``. Without branches, so that it runs
    on SIMD lanes: every pixel is projected and the tests only choose the index (IEEE division:
    a pixel that fails them may divide by 0). (Flat: indexed by row and column, the loop ran
    at a fifth of the speed.)"""
    # the transform in locals: loaded once, not after every store (which might alias it)
    t00, t01, t02, t03 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    t10, t11, t12, t13 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    t20, t21, t22, t23 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    for v in range(hs):
        yv = yr[v]
        for u in range(ws):
            i = v * ws + u
            z = np.float64(depth[i])
            x = xr[u] * z
            y = yv * z
            zt = t20 * x + t21 * y + t22 * z + t23
            uf = np.rint(fx * (t00 * x + t01 * y + t02 * z + t03) / zt + cx)
            vf = np.rint(fy * (t10 * x + t11 * y + t12 * z + t13) / zt + cy)
            inside = (
                (z > MIN_DEPTH)  # also rejects NaN
                & (z < MAX_DEPTH)
                & (zt > MIN_DEPTH)
                & (uf >= 0.0)
                & (uf < wo)
                & (vf >= 0.0)
                & (vf < ho)
            )
            target[i] = np.int64(vf) * wo + np.int64(uf) if inside else -1
            ztarget[i] = zt


@njit(cache=True, nogil=True, error_model="numpy")
def _score_pairs(
    src_flat: Array,
    src_depth: Array,
    hs: int,
    ws: int,
    gray: Array,
    mu: Array,
    sq: Array,
    si: Array,
    di: Array,
    Ts: Array,
    xr: Array,
    yr: Array,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    g: Array,
    alpha: float,
    beta: float,
    first: int,
    last: int,
    out: Array,
    sums: Array,
    warped: Array,
    warped_flat: Array,
    mask: Array,
    ssim_map: Array,
    zbuf: Array,
    zbuf_flat: Array,
    target: Array,
    ztarget: Array,
    pad: Array,
    ring: Array,
    band: Array,
    cols: Array,
    lines: Array,
) -> None:
    """Pairs ``p`` in ``first .. last - 1``: the cost map of explaining frame ``di[p]`` of the
    current frames' stacks (``gray``, ``mu``, ``sq``: ``(frames, h, w)``) from frame ``si[p]``
    of the keys' (``src_flat`` and ``src_depth``: gray and depth, ``(frames, hs * ws)``; they
    may be the current frames' own), ``Ts[p]`` the key's camera into the current
    one, ``xr``/``yr`` the key's rays and ``fx .. cy`` the current intrinsics, into ``out[p]``;
    and ``sums[p]`` = (sum L1 over M, sum SSIM over M, |M|; ``sums`` of no rows: none).
    ``warped`` .. ``lines``: a :class:`Scratch`'s arrays; ``warped``, ``mask`` and
    ``ssim_map`` hold the last pair's images after."""
    h, w = gray.shape[1:]
    for p in range(first, last):
        s, d = si[p], di[p]
        cur = gray[d]
        _project_all(src_depth[s], hs, ws, xr, yr, Ts[p], fx, fy, cx, cy, h, w, target, ztarget)
        _scatter(src_flat[s], target, ztarget, warped_flat, zbuf_flat)
        _bands(cur, warped, zbuf, mask, mu[d], sq[d], 0, h, g, cols, lines, pad, ring, band,
               alpha, beta, out[p], ssim_map)  # fmt: skip
        if sums.shape[0]:
            _sums(cur, warped, mask, ssim_map, 0, h, sums[p])


@njit(cache=True, nogil=True)
def _bands(
    cur: Array,
    warped: Array,
    zbuf: Array,
    mask: Array,
    mu: Array,
    sq: Array,
    r0: int,
    r1: int,
    g: Array,
    cols: Array,
    lines: Array,
    pad: Array,
    ring: Array,
    band: Array,
    alpha: float,
    beta: float,
    out: Array,
    ssim_map: Array,
) -> None:
    """Rows ``r0 .. r1 - 1`` of the mask, the SSIM map and the cost map of a warped pair: one
    pass down them, a band of rows at a time (the rows a band needs, from ``RADIUS`` above it
    to ``RADIUS`` below, filled and blurred along as they come; then the band's rows down the
    columns and their costs)."""
    h = cur.shape[0]
    top = r0 - RADIUS if r0 > RADIUS else 0  # the rows blurred along so far
    for v0 in range(r0, r1, BAND):
        v1 = v0 + BAND if v0 + BAND < r1 else r1  # (not min(): an overload compiled anew)
        need = v1 + RADIUS if v1 + RADIUS < h else h
        _fill_along(cur, warped, zbuf, mask, top, need, r0, r1, g, cols, pad, ring)
        top = need
        _blur_down(ring, g, lines, v0, v1, band)
        _cost_rows(cur, warped, mask, mu, sq, band, v0, v1, alpha, beta, out, ssim_map)


@njit(cache=True, nogil=True, error_model="numpy")
def _cost_rows(
    x: Array,
    y: Array,
    m: Array,
    mu_x: Array,
    e_xx: Array,
    band: Array,
    v0: int,
    v1: int,
    alpha: float,
    beta: float,
    out: Array,
    ssim_out: Array,
) -> None:
    """Rows ``v0 .. v1 - 1`` of the SSIM map, then of the cost map (``band[:, v - v0]``: the
    window of the pair's three statistics): each loop without branches and with one output,
    so that it runs on SIMD lanes."""
    for v in range(v0, v1):
        b = v - v0
        for u in range(x.shape[1]):
            ssim_out[v, u] = ssim_of(mu_x[v, u], band[0, b, u], e_xx[v, u], band[1, b, u],
                                     band[2, b, u], SSIM_C1, SSIM_C2)  # fmt: skip
        for u in range(x.shape[1]):
            d = abs(np.float64(x[v, u]) - np.float64(y[v, u]))
            dissimilarity = (1.0 - float(ssim_out[v, u])) / 2.0
            dissimilarity = 0.0 if dissimilarity < 0.0 else dissimilarity
            dissimilarity = 1.0 if dissimilarity > 1.0 else dissimilarity
            cost = alpha * d + beta * dissimilarity
            out[v, u] = cost if m[v, u] else UNSEEN


@njit(cache=True, nogil=True)
def _sums(
    cur: Array, warped: Array, mask: Array, ssim_map: Array, r0: int, r1: int, out: Array
) -> None:
    """(sum |x - y| over M, sum SSIM over M, |M|) of rows ``r0 .. r1 - 1``, in pixel order."""
    l1 = 0.0
    s_sum = 0.0
    n = 0
    for v in range(r0, r1):
        for u in range(cur.shape[1]):
            if mask[v, u]:
                l1 += abs(np.float64(cur[v, u]) - np.float64(warped[v, u]))
                s_sum += ssim_map[v, u]
                n += 1
    out[0], out[1], out[2] = l1, s_sum, n


class PairKernel:
    """One pair at a time (pass 2, eval's judge, the adaptive strategy): :func:`_score_pairs`
    with its buffers kept for a size; ``warped``, ``mask`` and ``ssim_map`` are the last pair's
    images (overwritten by the next call)."""

    def __init__(self, alpha: float, beta: float) -> None:
        self.alpha, self.beta = alpha, beta
        self._shape: tuple[int, ...] = ()
        self._rays: dict[tuple[float, ...], tuple[Array, Array]] = {}
        self._lower: Rings | None = None

    def rays(self, c: CameraModel) -> tuple[Array, Array]:
        """The ray tables of camera ``c`` (x / z of each column, y / z of each row)."""
        key = (c.width, c.height, c.fx, c.fy, c.cx, c.cy)
        if key not in self._rays:
            self._rays = {
                key: ((np.arange(c.width) - c.cx) / c.fx, (np.arange(c.height) - c.cy) / c.fy)
            }
        return self._rays[key]

    def _buffers(self, shape: tuple[int, ...], source_pixels: int) -> None:
        if shape != self._shape:
            self._scratch = Scratch(*shape)
            self.warped, self.mask = self._scratch.warped, self._scratch.mask
            self.ssim_map = self._scratch.ssim_map
            self._shape = shape
        self._scratch.sources(source_pixels)

    def score(
        self,
        key_gray: Array,
        key_depth: Array,
        key_camera: CameraModel,
        key_pose: Array,
        cur_gray: Array,
        cur_mu: Array,
        cur_sq: Array,
        cur_camera: CameraModel,
        cur_pose: Array,
        out: Array,
    ) -> tuple[float, float, int]:
        """The cost map of explaining the current frame (its gray image and :func:`frame_blurs`)
        from the key into ``out`` (C-contiguous, the current frame's size); returns (sum L1
        over M, sum SSIM over M, |M|)."""
        if not out.flags.c_contiguous or out.shape != cur_gray.shape:  # the kernel writes it
            raise ValueError("the cost map must be a C-contiguous array of the frame's size")
        self._buffers(cur_gray.shape, key_gray.size)
        xr, yr = self.rays(key_camera)
        c = cur_camera
        hs, ws = key_gray.shape
        T = relative_transform(key_pose, cur_pose)
        key, depth = _one(key_gray, flat=True), _one(key_depth, flat=True)
        cur, mu, sq = _one(cur_gray), _one(cur_mu), _one(cur_sq)
        if cur_gray.size < SPLIT_PIXELS:
            sums = np.empty((1, 3))
            _score_pairs(key, depth, hs, ws, cur, mu, sq, _FIRST, _FIRST, T[None], xr, yr, c.fx,
                         c.fy, c.cx, c.cy, HALF_TAPS, self.alpha, self.beta, 0, 1, out[None],
                         sums, *self._scratch.arrays())  # fmt: skip
            return float(sums[0, 0]), float(sums[0, 1]), int(sums[0, 2])
        return self._halves(key[0], depth[0], hs, ws, cur[0], mu[0], sq[0], T, xr, yr, c, out)

    def _halves(
        self,
        key: Array,
        depth: Array,
        hs: int,
        ws: int,
        cur: Array,
        mu: Array,
        sq: Array,
        T: Array,
        xr: Array,
        yr: Array,
        c: CameraModel,
        out: Array,
    ) -> tuple[float, float, int]:
        """:func:`_score_pairs`'s arithmetic for one large pair: the warp, then the top and the
        bottom half of the image, on two threads where numba may use two here (:func:`split`).
        Always the same two halves, their sums added in the same order: the same figures on one
        thread."""
        s = self._scratch
        h, w = cur.shape
        _project_all(depth, hs, ws, xr, yr, T, c.fx, c.fy, c.cx, c.cy, h, w, s.target, s.ztarget)
        _scatter(key, s.target, s.ztarget, s.warped.reshape(-1), s.zbuf.reshape(-1))
        if self._lower is None or self._lower.shape != (h, w):
            self._lower = Rings(h, w)  # the bottom half's
        sums = np.zeros((2, 3))

        def half(k: int) -> None:
            r0, r1 = (0, h // 2) if k == 0 else (h // 2, h)
            t = s.rings if k == 0 else self._lower
            assert t is not None
            _bands(cur, s.warped, s.zbuf, s.mask, mu, sq, r0, r1, HALF_TAPS, t.cols, t.lines,
                   t.pad, t.ring, t.band, self.alpha, self.beta, out, s.ssim_map)  # fmt: skip
            _sums(cur, s.warped, s.mask, s.ssim_map, r0, r1, sums[k])

        def halves(_: int, first: int, last: int) -> None:
            for k in range(first, last):
                half(k)

        split(2, halves)
        total = sums[0] + sums[1]
        return float(total[0]), float(total[1]), int(total[2])


SPLIT_PIXELS = 1 << 16  # a pair this large is scored in two halves (the adaptive strategy's)


def split(n: int, part: Callable[[int, int, int], None], threads: int = 0) -> None:
    """``part(k, first, last)`` for ``threads`` contiguous parts ``k`` of ``range(n)`` (by
    default as many as numba may use in this thread: ``process`` leaves a core to its
    decoders), part 0 on this thread and the others at once on helper threads; returns when all
    are done. (A batch's pairs, a large pair's halves, the band's segment sums.)"""
    threads = threads or max(1, min(numba.get_num_threads(), n))
    bounds = [n * k // threads for k in range(threads + 1)]
    jobs = [_helpers().submit(part, k, bounds[k], bounds[k + 1]) for k in range(1, threads)]
    part(0, bounds[0], bounds[1])
    for job in jobs:
        job.result()


_HELPERS: list[ThreadPoolExecutor] = []


def _helpers() -> ThreadPoolExecutor:
    """The helper threads of :func:`split` (made as parts come: at most one a core)."""
    if not _HELPERS:
        _HELPERS.append(ThreadPoolExecutor(os.cpu_count() or 1, thread_name_prefix="akfs-score"))
    return _HELPERS[0]


_FIRST = np.zeros(1, np.int64)  # the one pair of a pair kernel: frame 0 of each stack


def _one(image: Array, flat: bool = False) -> Array:
    """``image`` as a stack of one float32 frame, ``(1, h, w)`` or ``flat``: ``(1, h * w)`` (a
    view where it is one already)."""
    one: Array = np.ascontiguousarray(image, np.float32)[None]
    return one.reshape(1, -1) if flat else one
