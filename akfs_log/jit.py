"""numba, with the threading settings akfs-log runs best with: every module imports it from here.

numba's OpenMP workers busy-wait after each parallel loop by default, which starves the thread
that runs the SSIM blurs next to them. Passive waiting is faster here (docs/PERFORMANCE.md); a
value the user set is kept. It must be set before numba's threading layer starts.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba
from numba import njit, prange

__all__ = ["njit", "numba", "prange"]
