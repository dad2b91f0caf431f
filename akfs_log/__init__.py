"""akfs-log: compress and explain RGB-D robot logs by adaptive keyframe selection."""

import os

# numba's OpenMP workers busy-wait after each parallel loop by default, which starves the thread
# that runs the SSIM blurs next to them. Passive waiting is faster here (see docs/PERFORMANCE.md);
# a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from importlib.metadata import PackageNotFoundError, version

from .errors import AkfsError, ConfigError, InputError, ProcessingError
from .frames import CameraModel, Frame, SourceRef
from .selector import (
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
