"""numba, with the threading settings akfs-log runs best with: every module imports it from here.

numba's OpenMP workers busy-wait after each parallel loop by default, which starves the thread
that runs the SSIM blurs next to them. Passive waiting is faster here (docs/PERFORMANCE.md); a
value the user set is kept. It must be set before numba's threading layer starts.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba

F = TypeVar("F", bound=Callable[..., Any])
prange: type[range] = numba.prange  # range in Python, a parallel loop in a kernel


def njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(**options)``, typed: the kernel keeps its Python signature for mypy."""
    decorate: Callable[[F], F] = numba.njit(**options)
    return decorate


__all__ = ["njit", "numba", "prange"]
