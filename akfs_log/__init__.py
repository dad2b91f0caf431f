"""akfs-log: compress and explain RGB-D robot logs by adaptive keyframe selection.

The names below are imported on first use, so ``import akfs_log`` (and ``akfs-log --help``)
loads neither numba nor OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "AkfsError": "errors",
    "ConfigError": "errors",
    "InputError": "errors",
    "ProcessingError": "errors",
    "CameraModel": "frames",
    "Frame": "frames",
    "SourceRef": "frames",
    "AdaptiveSelector": "selection.selector",
    "Decision": "selection.base",
    "DebugImages": "selection.base",
    "Reason": "selection.base",
    "SelectionResult": "selection.base",
    "Selector": "selection.base",
    "SelectorConfig": "selection.base",
    "StrategySpec": "selection.registry",
    "make_selector": "selection.registry",
    "select": "app.keyframes",
    "Selection": "app.keyframes",
}


def __getattr__(name: str) -> Any:
    if name == "__version__":  # on first use: importlib.metadata costs ~30 ms at start-up
        from importlib.metadata import PackageNotFoundError, version

        try:
            found = version("akfs-log")
        except PackageNotFoundError:  # running from a source tree that is not installed
            found = "0.0.0+unknown"
        globals()["__version__"] = found
        return found
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [*_LAZY, "__version__"]
