"""akfs-log: compress and explain RGB-D robot logs by adaptive keyframe selection."""

import os

# numba's OpenMP workers busy-wait after each parallel loop by default, which starves the thread
# that runs the SSIM blurs next to them. Passive waiting is faster here (see docs/PERFORMANCE.md);
# a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path as _Path

# Imported from a source checkout rather than an installed copy (e.g. by a Ray worker whose
# working directory is the repository): the subpackages that setuptools maps from the top
# level (converters/, samples/; see [tool.setuptools.package-dir]) are found there too.
_root = _Path(__file__).resolve().parent.parent
if (_root / "converters" / "__init__.py").is_file() and not (_Path(__file__).parent / "converters").exists():
    __path__.append(str(_root))  # noqa: F821 - the package's own search path

from .errors import AkfsError, ConfigError, InputError, ProcessingError
from .frames import CameraModel, Frame, SourceRef
from .selection.selector import (
    AdaptiveSelector,
    Decision,
    DebugImages,
    SelectionResult,
    Selector,
    SelectorConfig,
)

try:
    __version__ = version("akfs-log")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = [
    "AdaptiveSelector",
    "AkfsError",
    "CameraModel",
    "ConfigError",
    "DebugImages",
    "Decision",
    "Frame",
    "InputError",
    "ProcessingError",
    "SelectionResult",
    "Selector",
    "SelectorConfig",
    "SourceRef",
    "__version__",
]
