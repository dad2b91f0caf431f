"""The readers of akfs-log's inputs: each input format into the common Frame stream.

:data:`FORMATS` is the registry of input formats (how each is recognised, which options it
takes, which module of :mod:`.containers` reads it); :func:`open_source` picks the format from
what the path is. A ROS-like log (MCAP, ROS 1 bag, rosbag2) is read by its container's
:class:`~.interface.source.LogReader` and turned into frames by the stream all of them share
(:class:`~.roslike.stream.RosLikeSource`); a folder of images (TUM) is a frame source itself.

The families below this registry, each importing only those after it (docs/ARCHITECTURE.md;
import-linter checks it): :mod:`.containers` (a module per format), :mod:`.roslike` (what
ROS-like logs share: messages, TF, cameras, pairing, the stream), :mod:`.images` and
:mod:`.geometry`, :mod:`.interface` (FrameSource, LogReader, SourceOptions).

May import the frame model only: never selection, sinks, numba or rerun.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from types import MappingProxyType, ModuleType
from typing import Any

from akfs_log.errors import InputError

from .interface.options import SourceOptions
from .interface.source import FrameSource, LogReader, not_there, open_regular

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format"  # (of "SQLite format 3\0": the 13 bytes _head reads)


def _head(path: Path) -> bytes:
    with open_regular(path) as f:
        return f.read(13)


def container(name: str) -> ModuleType:
    """The module of :mod:`.containers` named ``name``, imported when first needed (a format's
    dependencies load only when a file of it is read)."""
    return import_module(f"{__name__}.containers.{name}")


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
    """One entry of the registry: how a format is recognised, what reads it."""

    name: str
    description: str  # as messages name it
    folder: bool  # a folder (True) or a file
    markers: tuple[str, ...]  # folder: files that mark it; file: name suffixes
    magic: bytes  # file: the first bytes ("" for a folder)
    options: frozenset[str]  # the SourceOptions fields it takes
    reader: str  # its module in containers/: open_log (a ROS-like log) or open_frames
    layouts: tuple[str, ...] = ()  # modules whose device layout (LAYOUT) a log of it may be in

    def detect(self, path: Path, by_content: bool = True) -> bool:
        """Whether ``path`` is of this format (a file: by suffix, or by its first bytes)."""
        if self.folder:
            return path.is_dir() and any((path / m).is_file() for m in self.markers)
        if not path.is_file():
            return False
        return path.suffix in self.markers or (by_content and _head(path).startswith(self.magic))

    def log(self, path: Path, options: SourceOptions) -> LogReader | None:
        """The log of a ROS-like format (its topics and messages); None for a folder of
        images."""
        module = container(self.reader)
        return module.open_log(path, options) if hasattr(module, "open_log") else None

    def open(self, path: Path, options: SourceOptions) -> FrameSource:
        """The frames of ``path`` (options checked by :func:`open_source`)."""
        from .roslike.stream import RosLikeSource

        log = self.log(path, options)
        if log is None:
            return container(self.reader).open_frames(path, options)
        layouts = tuple(container(name).LAYOUT for name in self.layouts)
        return RosLikeSource(log, options, layouts)


_TUM = _WINDOW | {"intrinsics", "depth_scale", "max_time_diff", "undistort", "bonn_correction"}
FORMATS: Mapping[str, InputFormat] = MappingProxyType(
    {
        f.name: f
        for f in (  # a new format: its module in containers/, and a line here
            InputFormat("tum", "TUM folder", True, ("rgb.txt", "associations.txt"), b"",
                        _TUM | {"poses"}, "tum"),
            InputFormat("rosbag2", "rosbag2", True, ("metadata.yaml",), b"", _ROS, "rosbag",
                        ("realsense",)),
            InputFormat("mcap", "mcap", False, (".mcap",), MCAP_MAGIC, _ROS | {"allow_truncated"},
                        "mcap", ("realsense",)),
            InputFormat("rosbag1", "rosbag1", False, (".bag",), ROSBAG1_MAGIC, _ROS, "rosbag",
                        ("realsense",)),
            # a rosbag2 sqlite3 storage file without its folder: what librealsense 2.58+ records
            InputFormat("rosbag2-db3", "rosbag2 .db3", False, (".db3",), SQLITE_MAGIC, _ROS,
                        "rosbag", ("realsense",)),
        )
    }
)  # fmt: skip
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
    """Every topic of a ROS or MCAP log (:class:`~akfs_log.converters.interface.source.TopicInfo`),
    read without choosing roles, so that it works on a log ``open_source`` refuses (no images,
    say); None for a folder of images. A damaged file is an InputError as for ``open_source``."""
    path = Path(path)
    log = FORMATS[detect_format(path)].log(path, options or SourceOptions())
    return None if log is None else log.topics()


__all__ = [
    "FORMATS",
    "LOG_SUFFIXES",
    "FrameSource",
    "InputFormat",
    "LogReader",
    "SourceOptions",
    "detect_format",
    "is_log_folder",
    "log_topics",
    "open_source",
]
