"""numba, with the threading settings akfs-log runs best with: every module imports it from here.

numba's OpenMP workers busy-wait after each parallel loop by default, which starves the threads
that run serial kernels next to them (the pair kernel's, the decoders'). Passive waiting was
faster here (docs/PERFORMANCE.md); a
value the user set is kept, here and for the threading layer's priority. Both must be set
before numba's threading layer starts.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# OpenMP first (numba tries TBB first): the kernels are measured with it, and a TBB that another
# package loads (Open3D's, for eval) is older than numba accepts: it only printed a NumbaWarning
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")

import numba
import numba.core.event


def _arraymath_without_scipy_linalg() -> None:
    """Imports ``numba.np.arraymath`` (which numba imports at its first dispatch) while
    ``scipy.linalg`` cannot be imported: at its import it imports ``scipy.linalg`` only to note
    whether ``np.correlate`` and ``np.convolve`` may call BLAS, which no akfs-log kernel does, and
    that import is 0.15-0.2 s of every run's start-up (docs/PERFORMANCE.md). A kernel that uses
    ``np.dot`` or ``np.linalg`` still gets BLAS: numba imports ``scipy.linalg`` when it compiles
    one. For the moment of that import a thread that imported ``scipy.linalg`` would fail; the
    only thread akfs-log may run by then is the CLI's stderr filter, which imports nothing."""
    if "scipy.linalg" in sys.modules or "numba.np.arraymath" in sys.modules:
        return
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # import raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    except ImportError:  # a numba that needs scipy.linalg there: imported at first dispatch
        pass
    finally:
        del sys.modules["scipy.linalg"]


_arraymath_without_scipy_linalg()

F = TypeVar("F", bound=Callable[..., Any])
prange: type[range] = numba.prange  # range in Python, a parallel loop in a kernel


def njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(**options)``, typed: the kernel keeps its Python signature for mypy."""
    decorate: Callable[[F], F] = numba.njit(**options)
    return decorate


class _CompileClock(numba.core.event.Listener):
    """The spans of time numba spent compiling (outermost compilations only: one kernel's
    compilation compiles those it calls inside it); a kernel loaded from the cache is none."""

    def __init__(self) -> None:
        self.spans: list[tuple[float, float]] = []
        self._depth = threading.local()

    def on_start(self, event: Any) -> None:
        depth = getattr(self._depth, "n", 0)
        if depth == 0:
            self._depth.started = time.perf_counter()
        self._depth.n = depth + 1

    def on_end(self, event: Any) -> None:
        self._depth.n -= 1
        if self._depth.n == 0:
            self.spans.append((self._depth.started, time.perf_counter()))


_CLOCK = _CompileClock()
numba.core.event.register("numba:compile", _CLOCK)  # type: ignore[no-untyped-call]


def compile_seconds(since: float) -> float:
    """Seconds spent compiling kernels from ``since`` (a ``time.perf_counter()``) to now: the
    first run's cost, which a run's frames per second should not count."""
    return sum(max(0.0, end - max(start, since)) for start, end in list(_CLOCK.spans))


def note_first_compile(*module_files: str) -> None:
    """Says on the ``akfs_log`` logger (INFO: the CLI's ``note:`` line) that the kernels of
    these modules are about to be compiled, when numba's cache (``cache=True``: ``*.nbi`` files
    in ``__pycache__`` beside them) has none of them yet: the first run after an install takes
    seconds longer, and should say why. Silent with ``NUMBA_CACHE_DIR`` (cache elsewhere)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    for name in module_files:
        path = Path(name)
        if not any((path.parent / "__pycache__").glob(f"{path.stem}.*.nbi")):
            logging.getLogger("akfs_log").info(
                "compiling kernels, first run only (numba caches them for the next runs)"
            )
            return


__all__ = ["compile_seconds", "njit", "note_first_compile", "numba", "prange"]
