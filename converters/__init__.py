"""Format converters: each module turns one input format into the common Frame stream.

:data:`FORMATS` is the registry of input formats (how each is recognised, which options it
takes, how it is opened); :func:`open_source` picks the format from what the path is.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from akfs_log.errors import InputError

from .base import FrameSource, not_there
from .options import SourceOptions

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format"  # (of "SQLite format 3\0": the 13 bytes _head reads)


def _head(path: Path) -> bytes:
    from .base import open_regular

    with open_regular(path) as f:
        return f.read(13)


def _open_tum(path: Path, options: SourceOptions) -> FrameSource:
    from .tum import TumSource

    return TumSource(path, options)


def _open_mcap(path: Path, options: SourceOptions) -> FrameSource:
    from .mcap import McapSource

    return McapSource(path, options)


def _open_rosbag(path: Path, options: SourceOptions) -> FrameSource:
    from .rosbag import RosbagSource

    return RosbagSource(path, options)


_WINDOW = frozenset({"start", "end"})  # every format takes a time range
_ROS = _WINDOW | frozenset(
    {
        "camera",
        "registration",
        "rgb_topic",
        "depth_topic",
        "camera_info_topic",
        "pose_topic",
        "world_frame",
        "camera_frame",
        "max_time_diff",
        "depth_scale",
        "intrinsics",
        "poses",
    }
)


@dataclass(frozen=True)
class InputFormat:
    """One entry of the registry."""

    name: str
    description: str  # as messages name it
    folder: bool  # a folder (True) or a file
    markers: tuple[str, ...]  # folder: files that mark it; file: name suffixes
    magic: bytes  # file: the first bytes ("" for a folder)
    options: frozenset[str]  # the SourceOptions fields it takes
    open: Callable[[Path, SourceOptions], FrameSource]

    def detect(self, path: Path, by_content: bool = True) -> bool:
        """Whether ``path`` is of this format (a file: by suffix, or by its first bytes)."""
        if self.folder:
            return path.is_dir() and any((path / m).is_file() for m in self.markers)
        if not path.is_file():
            return False
        return path.suffix in self.markers or (by_content and _head(path).startswith(self.magic))


FORMATS: Mapping[str, InputFormat] = MappingProxyType(
    {
        f.name: f
        for f in (
            InputFormat(
                "tum",
                "TUM folder",
                True,
                ("rgb.txt", "associations.txt"),
                b"",
                _WINDOW
                | {"intrinsics", "depth_scale", "max_time_diff", "undistort", "bonn_correction"}
                | {"poses"},
                _open_tum,
            ),
            InputFormat("rosbag2", "rosbag2", True, ("metadata.yaml",), b"", _ROS, _open_rosbag),
            InputFormat(
                "mcap",
                "mcap",
                False,
                (".mcap",),
                MCAP_MAGIC,
                _ROS | {"allow_truncated"},
                _open_mcap,
            ),
            InputFormat("rosbag1", "rosbag1", False, (".bag",), ROSBAG1_MAGIC, _ROS, _open_rosbag),
            # a rosbag2 sqlite3 storage file without its folder: what librealsense 2.58+ records
            InputFormat(
                "rosbag2-db3", "rosbag2 .db3", False, (".db3",), SQLITE_MAGIC, _ROS, _open_rosbag
            ),
        )
    }
)
LOG_SUFFIXES = tuple(s for f in FORMATS.values() if not f.folder for s in f.markers)


def is_log_folder(path: Path) -> bool:
    return any(f.detect(path) for f in FORMATS.values() if f.folder)


def detect_format(path: Path) -> str:
    """The registry name of the format of ``path``; an InputError says why none fits."""
    path = Path(path)
    if path.is_dir():
        found = next((f.name for f in FORMATS.values() if f.folder and f.detect(path)), None)
        if found is None:
            raise InputError(
                f"{path}: a folder, but neither a TUM dataset (rgb.txt) nor a rosbag2 "
                "bag (metadata.yaml)"
            )
        return found
    if not path.exists():
        raise not_there(path)
    files = [f for f in FORMATS.values() if not f.folder]
    head = _head(path)  # (a FIFO or a device is refused here, whatever its name)
    by_suffix = next((f.name for f in files if path.suffix in f.markers), None)
    if by_suffix is not None:
        return by_suffix
    by_magic = next((f.name for f in files if head.startswith(f.magic)), None)
    if by_magic is None:
        raise InputError(
            f"{path}: unknown input format (expected a TUM folder, .mcap, .bag, a rosbag2 "
            "folder or its .db3)"
        )
    return by_magic


def open_source(
    path: str | Path, options: SourceOptions | None = None, **fields: Any
) -> FrameSource:
    """The :class:`FrameSource` for ``path`` (TUM/Bonn folder, MCAP, ROS 1 bag, rosbag2 folder).

    ``options`` (or its fields as keywords) are the converter options; one that does not apply to
    the detected format is a :class:`~akfs_log.errors.ConfigError`.
    """
    options = dataclasses.replace(options or SourceOptions(), **fields)
    path = Path(path)
    fmt = FORMATS[detect_format(path)]
    options.check(fmt.options, fmt.description)
    return fmt.open(path, options)


def log_topics(path: str | Path, options: SourceOptions | None = None) -> list | None:
    """Every topic of a ROS or MCAP log (:class:`~akfs_log.converters.roslike.TopicInfo`), read
    without choosing roles, so that it works on a log ``open_source`` refuses (no images, say);
    None for a folder of images. A damaged file is an InputError as for ``open_source``."""
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "mcap":
        from .mcap import McapLog

        return McapLog(path, (options or SourceOptions()).allow_truncated).topics()
    if fmt in ("rosbag1", "rosbag2"):
        from .rosbag import RosbagLog

        return RosbagLog(path).topics()
    return None


__all__ = [
    "FORMATS",
    "LOG_SUFFIXES",
    "FrameSource",
    "InputFormat",
    "SourceOptions",
    "detect_format",
    "is_log_folder",
    "log_topics",
    "open_source",
]
