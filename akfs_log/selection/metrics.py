"""Photometric (L1) and SSIM errors over the valid mask (the paper's Eq. 1-3).

* Grayscale ``0.299 R + 0.587 G + 0.114 B`` scaled to [0, 1].
* ``e_photo``: mean ``|I_t - I^_k|`` over ``M`` (over the whole image when ``M`` is empty).
* ``e_ssim``: pixels outside ``M`` of the warped image take the current image's values; SSIM map
  with a Gaussian window (sigma 1.5, truncated at 3.5 sigma: 11 taps), reflect borders
  (``d c b a | a b c d``), ``C1 = 0.01**2``, ``C2 = 0.03**2``; ``e_ssim = 1 - mean(map over M)``.

The definitions and the grayscale kernels are here; the warp, the window and the errors of a
pair are computed together by :mod:`.fused`.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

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
