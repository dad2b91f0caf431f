"""Photometric (L1) and SSIM errors over the valid mask (the paper's Eq. 1-3).

* Grayscale ``0.299 R + 0.587 G + 0.114 B`` scaled to [0, 1].
* ``e_photo``: mean ``|I_t - I^_k|`` over ``M`` (over the whole image when ``M`` is empty).
* ``e_ssim``: pixels outside ``M`` of the warped image take the current image's values; SSIM map
  with a Gaussian window (sigma 1.5, truncated at 3.5 sigma: 11 taps), reflect borders
  (``d c b a | a b c d``), ``C1 = 0.01**2``, ``C2 = 0.03**2``; ``e_ssim = 1 - mean(map over M)``.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..jit import njit, note_first_compile, prange

note_first_compile(__file__)  # every strategy that warps runs these kernels first

SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5
SSIM_RADIUS = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)  # 5 -> 11 taps, as scipy.ndimage
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
Array = np.ndarray


PARALLEL_PIXELS = 1 << 16  # below this, starting a parallel loop costs more than it saves


@njit(cache=True, nogil=True, inline="always")
def _gray_row(rgb: np.ndarray, out: np.ndarray, v: int) -> None:
    for u in range(rgb.shape[1]):
        out[v, u] = (
            np.float32(0.299) * rgb[v, u, 0]
            + np.float32(0.587) * rgb[v, u, 1]
            + np.float32(0.114) * rgb[v, u, 2]
        ) * np.float32(1.0 / 255.0)


@njit(cache=True, nogil=True, parallel=True)
def _gray_into(rgb: np.ndarray, out: np.ndarray) -> None:
    for v in prange(rgb.shape[0]):
        _gray_row(rgb, out, v)


@njit(cache=True, nogil=True)
def _gray_small(rgb: np.ndarray, out: np.ndarray) -> None:
    for v in range(rgb.shape[0]):
        _gray_row(rgb, out, v)


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """Grayscale intensity in [0, 1] (float32) of an HxWx3 uint8 RGB image (the same values
    whether the rows run in parallel or not: a small image, such as the default strategy's
    64-px analysis frames, runs serially; while other threads keep both cores busy, a parallel
    loop there waited for a descheduled worker)."""
    out = np.empty(rgb.shape[:2], np.float32)
    kernel = _gray_into if out.size >= PARALLEL_PIXELS else _gray_small
    kernel(np.ascontiguousarray(rgb), out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _fill_and_products(
    cur: Array,
    warped: Array,
    mask: Array,
    filled: Array,
    xc: Array,
    yc: Array,
    xx: Array,
    yy: Array,
    xy: Array,
) -> None:
    """``filled`` = warped on M, current elsewhere; the blur inputs are centred on 0.5
    (``xc = x - 0.5``): the SSIM statistics are shift-invariant, and float32 second moments of
    values in [-0.5, 0.5] lose less to cancellation (``E[x^2] - mu^2``) than of values in [0, 1]."""
    h, w = cur.shape
    half = np.float32(0.5)
    for v in prange(h):
        for u in range(w):
            x = cur[v, u]
            y = warped[v, u] if mask[v, u] else x
            filled[v, u] = y
            a = x - half
            b = y - half
            xc[v, u] = a
            yc[v, u] = b
            xx[v, u] = a * a
            yy[v, u] = b * b
            xy[v, u] = a * b


@njit(cache=True, nogil=True, inline="always")
def ssim_of(
    mu_x: float, mu_y: float, e_xx: float, e_yy: float, e_xy: float, c1: float, c2: float
) -> float:
    """One pixel's SSIM from the blurred statistics of two images centred on 0.5 (means
    ``mu_*``, second moments ``e_*``), in float64."""
    cx = np.float64(mu_x)
    cy = np.float64(mu_y)
    vx = e_xx - cx * cx
    vy = e_yy - cy * cy
    cxy = e_xy - cx * cy
    mx = cx + 0.5
    my = cy + 0.5
    s: float = ((2.0 * mx * my + c1) * (2.0 * cxy + c2)) / (
        (mx * mx + my * my + c1) * (vx + vy + c2)
    )
    return s


@njit(cache=True, nogil=True, parallel=True)
def _masked_errors(
    cur: Array,
    filled: Array,
    mask: Array,
    mu_x: Array,
    mu_y: Array,
    e_xx: Array,
    e_yy: Array,
    e_xy: Array,
    c1: float,
    c2: float,
    ssim_map: Array,
) -> tuple[float, float, int]:
    """Returns (sum |x - y| over M, sum SSIM over M, |M|); fills ``ssim_map`` when it is the
    image's size (pass an empty one for none).

    Each row is summed by one thread and the rows are added in order afterwards, so the result
    does not depend on the number of threads (a batch worker gets fewer than ``process``)."""
    h, w = cur.shape
    want_map = ssim_map.shape[0] == h and ssim_map.shape[1] == w  # never written past its end
    l1_rows = np.zeros(h)
    s_rows = np.zeros(h)
    n_rows = np.zeros(h, np.int64)
    for v in prange(h):
        l1 = 0.0
        s_sum = 0.0
        n = 0
        for u in range(w):
            s = ssim_of(mu_x[v, u], mu_y[v, u], e_xx[v, u], e_yy[v, u], e_xy[v, u], c1, c2)
            if want_map:
                ssim_map[v, u] = s
            if mask[v, u]:
                l1 += abs(np.float64(cur[v, u]) - np.float64(filled[v, u]))
                s_sum += s
                n += 1
        l1_rows[v] = l1
        s_rows[v] = s_sum
        n_rows[v] = n
    l1 = 0.0
    s_sum = 0.0
    n = 0
    for v in range(h):
        l1 += l1_rows[v]
        s_sum += s_rows[v]
        n += n_rows[v]
    return l1, s_sum, n


@njit(cache=True, nogil=True)
def _sum_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    h, w = a.shape
    total = 0.0
    for v in range(h):
        for u in range(w):
            total += abs(np.float64(a[v, u]) - np.float64(b[v, u]))
    return total


def ssim_blur(src: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
    """The SSIM window (Gaussian, sigma 1.5, 11 taps, reflect borders) over ``src``, into ``dst``
    (a new array if None)."""
    ksize = 2 * SSIM_RADIUS + 1
    out: np.ndarray = cv2.GaussianBlur(
        src, (ksize, ksize), SSIM_SIGMA, dst=dst, sigmaY=SSIM_SIGMA, borderType=cv2.BORDER_REFLECT
    )
    return out


def _blur_all(pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """The five SSIM blurs; OpenCV does not parallelise a small separable filter, so a helper
    thread takes half of them (cv2 releases the GIL)."""
    if _pool is None:
        for src, dst in pairs:
            ssim_blur(src, dst)
        return
    half = len(pairs) // 2
    job = _pool.submit(lambda: [ssim_blur(src, dst) for src, dst in pairs[:half]])
    for src, dst in pairs[half:]:
        ssim_blur(src, dst)
    job.result()


def _make_pool() -> ThreadPoolExecutor | None:
    if (os.cpu_count() or 1) < 2:
        return None
    return ThreadPoolExecutor(1, thread_name_prefix="akfs-blur")


_pool = _make_pool()


class _Scratch:
    """One image size's buffers: the filled image, the blur inputs and their blurs."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.shape = shape
        self.filled, self.xc, self.yc, self.xx, self.yy, self.xy = _empty(shape, 6)
        self.mu_x, self.mu_y, self.e_xx, self.e_yy, self.e_xy = _empty(shape, 5)


def _empty(shape: tuple[int, ...], n: int) -> list[np.ndarray]:
    return [np.empty(shape, np.float32) for _ in range(n)]


class ErrorComputer:
    """Computes ``(e_photo, e_ssim)`` of a current image against a warped keyframe.

    Owns its scratch buffers (one set per image size) so repeated calls allocate nothing.
    """

    def __init__(self) -> None:
        self._s: _Scratch | None = None
        self._no_map = np.zeros((0, 0), np.float32)

    def errors(
        self,
        cur: np.ndarray,
        warped: np.ndarray,
        mask: np.ndarray,
        ssim_map: np.ndarray | None = None,
    ) -> tuple[float, float]:
        """``(e_photo, e_ssim)``; writes the full SSIM map into ``ssim_map`` when given."""
        if self._s is None or self._s.shape != cur.shape:
            self._s = _Scratch(cur.shape)
        s = self._s
        _fill_and_products(cur, warped, mask, s.filled, s.xc, s.yc, s.xx, s.yy, s.xy)
        _blur_all(
            [
                (s.xc, s.mu_x),
                (s.yc, s.mu_y),
                (s.xx, s.e_xx),
                (s.yy, s.e_yy),
                (s.xy, s.e_xy),
            ]
        )
        out_map = self._no_map if ssim_map is None else ssim_map
        l1, ssim_sum, n = _masked_errors(
            cur,
            s.filled,
            mask,
            s.mu_x,
            s.mu_y,
            s.e_xx,
            s.e_yy,
            s.e_xy,
            SSIM_C1,
            SSIM_C2,
            out_map,
        )
        if n > 0:
            return l1 / n, 1.0 - ssim_sum / n
        # Empty mask: the paper's means are taken over the whole image instead. The warped image is
        # 0 everywhere and the filled image is the current one, whose SSIM with itself is 1 at
        # every pixel (the map written above says so): the SSIM error is 0.
        return _sum_abs_diff(cur, warped) / cur.size, 0.0
