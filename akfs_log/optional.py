"""Optional heavy dependencies (extras), imported when a feature needs them, and what a user must
do when one cannot be imported, in one line.

Imports nothing of akfs_log: every layer may import it.
"""

from __future__ import annotations

import re
from typing import Any

# the system packages (Debian, Ubuntu) of the shared libraries Open3D's wheel loads at import
SYSTEM_PACKAGES = {
    "libusb-1.0.so.0": "libusb-1.0-0",
    "libGL.so.1": "libgl1",
    "libgomp.so.1": "libgomp1",
}


def missing(exc: ImportError, extra: str) -> str:
    """Why ``import open3d`` failed, and what to do, in words: the package (``pip install
    'akfs-log[extra]'``), or a shared library its wheel needs (then the system package that
    brings it: installing the extra again would not help)."""
    said = str(exc)
    if isinstance(exc, ModuleNotFoundError) and exc.name == "open3d":
        return f"open3d is not installed; pip install 'akfs-log[{extra}]'"
    found = re.search(r"([\w.+-]+\.so[\w.]*): cannot open shared object file", said)
    if found:
        library = found.group(1)
        package = SYSTEM_PACKAGES.get(library)
        how = (
            f"install the system package {package} (apt-get install {package})"
            if package
            else "install the system package that provides it"
        )
        return f"open3d is installed but the system library {library} is missing: {how}"
    return f"open3d cannot be imported ({said})"


def open3d(extra: str) -> tuple[Any | None, str]:
    """``(the open3d module, "")``, or ``(None, what is missing)`` when it cannot be imported."""
    try:
        import open3d as o3d
    except ImportError as exc:  # absent, or its native libraries are (libusb, libGL ...)
        # a Ctrl-C or SIGTERM during its (seconds long) initialisation comes out as its cause,
        # "initialization failed": that is the signal, not a missing extra
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, BaseException) and not isinstance(cause, Exception):
            raise cause from None
        return None, missing(exc, extra)
    return o3d, ""
