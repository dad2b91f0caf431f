"""Numbers as the command line shows them: sizes in binary units, durations, ISO stamps, lists.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any


def path_size(path: Path) -> int:
    """Bytes of a file, or of every file in a folder (a TUM folder, a rosbag2)."""
    path = Path(path)
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def size_text(n: float) -> str:
    """``1.5 MiB``: binary units, as ``ls -h`` and most file managers count."""
    for unit in ("B", "KiB", "MiB"):
        if n < 1024:
            return f"{n:.0f} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def duration_text(seconds: float) -> str:
    """``42.3 s``, ``12 min 5 s``, ``2 h 3 min``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, s = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {s} s"
    return f"{minutes // 60} h {minutes % 60} min"


def stamp_text(ns: int) -> str:
    """An epoch stamp in ns as ISO 8601 UTC with milliseconds."""
    try:
        when = datetime.fromtimestamp(ns / 1e9, tz=UTC)
    except (ValueError, OverflowError, OSError):  # beyond the years a datetime holds
        return f"{ns} ns (no date)"
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def value_text(value: Any) -> str:
    """A JSON-like value in words: lists joined by commas, mappings as ``key: value``, floats
    to 4 significant digits, booleans as yes/no, nothing as ``none``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return ", ".join(value_text(v) for v in value) or "none"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {value_text(v)}" for k, v in value.items()) or "none"
    return str(value)


_CONTROLS = {c: f"\\x{c:02x}" for c in (*range(0x20), *range(0x7F, 0xA0))}
_CONTROLS.update({ord("\n"): "\\n", ord("\r"): "\\r", ord("\t"): "\\t"})


def printable(text: str) -> str:
    """``text`` with its control characters escaped (``\\x1b``, ``\\n``): a topic name from a
    file can neither colour the terminal nor fake a line of its own."""
    return text.translate(_CONTROLS)
