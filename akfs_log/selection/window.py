"""The SSIM window of the pair kernel (:mod:`.fused`): a pair's statistics of the filled warp
(or one frame's own), the Gaussian along the rows and down the columns (sigma 1.5, its 11 taps
written out, float32, reflected borders as OpenCV's BORDER_REFLECT), one pass down the image a
band of rows at a time in rings that stay in the caches; and :func:`frame_blurs`, a frame's own
blurred mean and second moment, by the same code.

May import the metrics' definitions only (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import threading

import numpy as np

from ..jit import njit
from .metrics import SSIM_RADIUS, SSIM_SIGMA

Array = np.ndarray


def gaussian_taps() -> Array:
    """The SSIM window's 11 taps (sigma 1.5), normalised in float64, as float32."""
    x = np.arange(-SSIM_RADIUS, SSIM_RADIUS + 1, dtype=np.float64)
    g = np.exp(-(x * x) / (2.0 * SSIM_SIGMA * SSIM_SIGMA))
    taps: Array = (g / g.sum()).astype(np.float32)
    return taps


RADIUS = 5  # the kernels below are written out for SSIM_RADIUS's 11 taps
assert SSIM_RADIUS == RADIUS, "window.py is written for 11 taps"
TAPS = gaussian_taps()
HALF_TAPS = np.ascontiguousarray(TAPS[RADIUS:])  # the centre tap, then each pair's


def reflected(n: int) -> Array:
    """Index ``i`` of ``-RADIUS .. n + RADIUS - 1`` (at ``i + RADIUS``) folded into ``0 .. n -
    1`` as BORDER_REFLECT folds it (``cba|abc|cba``, again and again where ``n`` is narrower
    than the window): the window's borders, made here once for a size."""
    i = np.arange(-RADIUS, n + RADIUS)
    period = 2 * n
    folded = np.mod(i, period)
    return np.where(folded < n, folded, period - 1 - folded).astype(np.int64)


SLOTS = 32  # rows in the rings of a pass down the image: a band and the window's reach
BAND = SLOTS - 2 * RADIUS  # rows a band's costs come out at once


class Rings:
    """The rings of one pass down an ``h x w`` image (one thread's): the padded SSIM inputs,
    their window along, a band of rows down, and the borders' reflections."""

    def __init__(self, h: int, w: int) -> None:
        self.shape = (h, w)
        self.pad = np.empty((3, SLOTS, w + 2 * RADIUS), np.float32)
        self.ring = np.empty((3, SLOTS, w), np.float32)
        self.band = np.empty((3, BAND, w), np.float32)
        self.cols, self.lines = reflected(w), reflected(h)


class _FrameRings(Rings):
    """:func:`frame_blurs`' buffers: the rings, a z-buffer written everywhere (every pixel
    "seen": the frame explained by itself) and the mask the pass writes."""

    def __init__(self, h: int, w: int) -> None:
        super().__init__(h, w)
        self.seen = np.zeros((h, w), np.float64)
        self.mask = np.empty((h, w), np.bool_)


@njit(cache=True, nogil=True)
def _fill_along(
    cur: Array,
    warped: Array,
    zbuf: Array,
    mask: Array,
    j0: int,
    j1: int,
    r0: int,
    r1: int,
    g: Array,
    cols: Array,
    pad: Array,
    ring: Array,
) -> None:
    """Rows ``j0 .. j1 - 1`` of the mask (where the z-buffer was written) and of the SSIM inputs
    of the filled warp, centred on 0.5 (``b``, ``b^2`` and ``a b``: ``a`` the current frame,
    ``b`` the warp where it reaches, the current frame elsewhere), padded by reflection
    (``cols``: :func:`reflected` of ``w``) in ``pad`` (``(3, SLOTS, w + 2 RADIUS)``, row ``j``
    in slot ``j % SLOTS``), then blurred along into the same slots of ``ring`` (``(3, SLOTS,
    w)``; ``g``: the window's centre tap, then each symmetric pair's). Straight-line, every
    index provably not negative: one of unknown sign costs each access a test, and the loop
    its SIMD lanes. The mask is written for the rows of ``r0 .. r1 - 1`` only (those of a part
    of the image another thread does not write). (A frame's own statistics: ``warped`` the
    frame, ``zbuf`` all 0.)"""
    w = cur.shape[1]
    half = np.float32(0.5)
    g0, g1, g2, g3, g4, g5 = g[0], g[1], g[2], g[3], g[4], g[5]
    for j in range(j0, j1):
        slot = j % SLOTS
        if r0 <= j < r1:
            for u in range(w):
                mask[j, u] = zbuf[j, u] < np.inf
        for u in range(w):  # (seen tested again, not read back: a row outside r0 .. r1 is
            seen = zbuf[j, u] < np.inf  # another thread's to mark)
            a = cur[j, u] - half
            b = (warped[j, u] if seen else cur[j, u]) - half
            pad[0, slot, u + RADIUS] = b
            pad[1, slot, u + RADIUS] = b * b
            pad[2, slot, u + RADIUS] = a * b
        for k in range(3):
            r = pad[k, slot]
            for i in range(RADIUS):
                r[i] = r[RADIUS + cols[i]]
                r[w + RADIUS + i] = r[RADIUS + cols[w + RADIUS + i]]
            dst = ring[k, slot]
            for u in range(w):
                dst[u] = (
                    g0 * r[u + 5]
                    + g1 * (r[u + 4] + r[u + 6])
                    + g2 * (r[u + 3] + r[u + 7])
                    + g3 * (r[u + 2] + r[u + 8])
                    + g4 * (r[u + 1] + r[u + 9])
                    + g5 * (r[u] + r[u + 10])
                )


@njit(cache=True, nogil=True)
def _blur_down(ring: Array, g: Array, lines: Array, v0: int, v1: int, band: Array) -> None:
    """Rows ``v0 .. v1 - 1`` of the window down the columns, from the ring of rows blurred
    along (rows ``v0 - 5 .. v1 + 4`` there; ``lines``: :func:`reflected` of the height), into
    ``band[k, v - v0]``. One array read by slot and column: eleven row views would be twelve
    pointers that might alias, more than LLVM tests before it runs a loop on SIMD lanes."""
    g0, g1, g2, g3, g4, g5 = g[0], g[1], g[2], g[3], g[4], g[5]
    for v in range(v0, v1):
        i = v + RADIUS
        a1, b1 = lines[i - 1] % SLOTS, lines[i + 1] % SLOTS
        a2, b2 = lines[i - 2] % SLOTS, lines[i + 2] % SLOTS
        a3, b3 = lines[i - 3] % SLOTS, lines[i + 3] % SLOTS
        a4, b4 = lines[i - 4] % SLOTS, lines[i + 4] % SLOTS
        a5, b5 = lines[i - 5] % SLOTS, lines[i + 5] % SLOTS
        c = v % SLOTS
        for k in range(ring.shape[0]):
            p = ring[k]
            dst = band[k, v - v0]
            for u in range(ring.shape[2]):
                dst[u] = (
                    g0 * p[c, u]
                    + g1 * (p[a1, u] + p[b1, u])
                    + g2 * (p[a2, u] + p[b2, u])
                    + g3 * (p[a3, u] + p[b3, u])
                    + g4 * (p[a4, u] + p[b4, u])
                    + g5 * (p[a5, u] + p[b5, u])
                )


@njit(cache=True, nogil=True)
def _frame_blurs(
    gray: Array,
    g: Array,
    cols: Array,
    lines: Array,
    seen: Array,
    mask: Array,
    pad: Array,
    ring: Array,
    band: Array,
    mu: Array,
    sq: Array,
) -> None:
    """:func:`frame_blurs` of ``gray`` into ``mu`` and ``sq``: the pair kernel's pass down the
    image for the frame explained by itself (``seen``: a z-buffer written everywhere), its
    ``b`` and ``b^2`` the frame's own ``a`` and ``a^2``."""
    h = gray.shape[0]
    top = 0  # the rows blurred along so far
    for v0 in range(0, h, BAND):
        v1 = v0 + BAND if v0 + BAND < h else h
        need = v1 + RADIUS if v1 + RADIUS < h else h
        _fill_along(gray, gray, seen, mask, top, need, 0, h, g, cols, pad, ring)
        top = need
        _blur_down(ring, g, lines, v0, v1, band)
        for v in range(v0, v1):
            for u in range(gray.shape[1]):
                mu[v, u] = band[0, v - v0, u]
                sq[v, u] = band[1, v - v0, u]


def frame_blurs(gray: Array) -> tuple[Array, Array]:
    """The blurred mean and second moment of ``gray - 0.5`` (the current frame's half of every
    pair's SSIM), with the window the pair kernel uses."""
    h, w = gray.shape
    r = getattr(_FRAME_RINGS, "rings", None)
    if r is None or r.shape != (h, w):
        r = _FRAME_RINGS.rings = _FrameRings(h, w)
    mu, sq = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    frame = np.ascontiguousarray(gray, np.float32)
    _frame_blurs(frame, HALF_TAPS, r.cols, r.lines, r.seen, r.mask, r.pad, r.ring, r.band, mu,
                 sq)  # fmt: skip
    return mu, sq


_FRAME_RINGS = threading.local()  # frame_blurs' buffers, one set a thread, for one size
