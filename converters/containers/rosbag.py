"""ROS 1 ``.bag`` files and rosbag2 folders (sqlite3 or mcap storage), read with rosbags.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import shutil
import sqlite3
import struct
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

import zstandard
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from akfs_log.errors import InputError

from ..interface.options import SourceOptions
from ..interface.source import LogReader, TopicInfo, open_regular
from ..roslike.messages import (
    IMAGE_BEARING,
    check_image_message,
    check_transform_count,
    normalize_schema,
)
from ..roslike.ros1 import Trailing, deserialize_ros1
from . import bag_files, bag_records
from .mcap_index import topic_spans

log = logging.getLogger(__name__)

T = TypeVar("T")


class RosbagLog(LogReader):
    """A ROS 1 bag, a rosbag2 folder, or a rosbag2 storage file on its own (``.db3``, as
    librealsense 2.58+ records: no metadata.yaml beside it)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.format_name = "rosbag1" if self.path.suffix == ".bag" else "rosbag2"
        self.trailing = Trailing()
        if not self.path.is_dir() and self.path.suffix not in (".bag", ".db3"):
            raise InputError(
                f"{self.path}: an sqlite3 file; a rosbag2 storage file is read by its name: "
                "give it the .db3 suffix (or open its folder, with metadata.yaml)"
            )
        self._typestore = get_typestore(Stores.ROS2_HUMBLE)
        self._check_inflation()
        try:
            with self._open() as reader:
                self._topics = []
                by_topic: dict[str, list] = {}
                for c in reader.connections:
                    by_topic.setdefault(c.topic, []).append(c)
                spans = self._spans(reader)
                whole = (reader.start_time, reader.end_time)
                for topic, conns in by_topic.items():
                    count = sum(c.msgcount for c in conns)
                    self._topics.append(
                        TopicInfo(
                            topic,
                            normalize_schema(conns[0].msgtype),
                            count,
                            *spans.get(topic, whole),
                        )
                    )
        except _DAMAGE as exc:
            said = _said(exc).replace(str(self._readable), str(self.path))  # not a temporary
            raise InputError(f"{self.path}: not a readable ROS bag ({said})") from None

    def _spans(self, reader: AnyReader) -> dict[str, tuple[int, int]]:
        """Each topic's first and last log time, from what indexes the bag has: a ROS 1 bag's
        index records (rosbags reads them on opening), the ``messages`` table of a rosbag2
        folder's sqlite3 files, the message indexes of its MCAP files. A topic missing here (no
        index to tell) gets the whole bag's span."""
        spans: dict[str, tuple[int, int]] = {}

        def add(topic: str, first: int, last: int) -> None:
            lo, hi = spans.get(topic, (first, last))
            spans[topic] = (min(lo, first), max(hi, last))

        if self.path.suffix == ".db3":
            for topic, first, last in _sqlite_spans(self.path):
                add(topic, first, last)
            return spans
        if not self.path.is_dir():
            for bag in reader.readers:
                for c in bag.connections:
                    times = bag.indexes.get(c.id)  # type: ignore[union-attr]
                    if times:
                        add(c.topic, times[0].time, times[-1].time)
            return spans
        for part in sorted(self.path.glob("*.db3")):
            for topic, first, last in _sqlite_spans(part):
                add(topic, first, last)
        for part in sorted(self.path.glob("*.mcap")):
            for topic, (first, last) in (topic_spans(part) or {}).items():
                add(topic, first, last)
        return spans

    def _check_inflation(self) -> None:
        """Refuses a chunk that inflates beyond the limit before rosbags decompresses it whole:
        a ROS 1 bag's chunks, or those of a rosbag2 folder's storage files whatever their names
        (a file-compressed one is inflated by :mod:`.bag_files`, with limits, for rosbags)."""
        self._readable, self._message_compressed = self.path, False
        if self.path.is_dir():
            self._readable, self._message_compressed = bag_files.check_folder(self.path)
            if self._readable != self.path:  # an inflated copy: gone with this reader
                weakref.finalize(self, shutil.rmtree, self._readable, True)
        elif self.path.suffix == ".db3":  # sqlite3 stores messages uncompressed
            open_regular(self.path).close()
        else:
            with open_regular(self.path) as f:
                bag_records.check_inflation(f, self.path)

    def _open(self) -> AnyReader:
        return AnyReader([self._readable], default_typestore=self._typestore)

    def topics(self) -> list[TopicInfo]:
        return list(self._topics)

    def messages(
        self, topics: list[str], sparse: bool = False
    ) -> Iterator[tuple[str, str, int, object]]:
        if not topics:
            return
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic in set(topics)]
            ros1 = self.format_name == "rosbag1"
            for conn, log_time, raw in _guarded(reader.messages(connections=conns), self.path):
                schema = normalize_schema(conn.msgtype)
                tf, image = schema == "tf2_msgs/msg/TFMessage", schema in IMAGE_BEARING
                if self._message_compressed or tf or image:  # (the place: built when needed)
                    where = f"{self.path} {conn.topic} at log time {log_time}"
                    if self._message_compressed:
                        raw = bag_files.inflate_message(bytes(raw), where)
                    if tf:
                        check_transform_count(bytes(raw[:8]), "ros1" if ros1 else "cdr", where)
                    if image:
                        check_image_message(len(raw), where)
                try:
                    if ros1:
                        msg, extra = deserialize_ros1(reader.typestore, raw, conn.msgtype)
                        self._trailing(conn.topic, extra)
                    else:
                        msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:  # rosbags raises several types for bad payloads
                    raise InputError(
                        f"{self.path} {conn.topic} at log time {log_time}: cannot "
                        f"decode {conn.msgtype} ({exc})"
                    ) from None
                yield conn.topic, schema, log_time, msg

    def _trailing(self, topic: str, extra: int) -> None:
        if extra and topic not in self.trailing.by_topic:
            log.info(
                "%s: %s messages carry %d bytes after their last field (librealsense's recorder "
                "writes the depth units there): ignored, as ROS's own readers ignore them",
                self.path.name,
                topic,
                extra,
            )
        self.trailing.add(topic, extra)


def _sqlite_spans(path: Path) -> list[tuple[str, int, int]]:
    """(topic, first, last log time) of a rosbag2 sqlite3 file, opened read-only and immutable
    (nothing is written beside it); none where it cannot tell."""
    query = (
        "SELECT topics.name, MIN(messages.timestamp), MAX(messages.timestamp) FROM messages "
        "JOIN topics ON messages.topic_id = topics.id GROUP BY topics.name"
    )
    try:
        with contextlib.closing(
            sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        ) as db:
            rows = db.execute(query).fetchall()
    except sqlite3.Error:
        return []
    return [(str(t), int(a), int(b)) for t, a, b in rows if a is not None and b is not None]


# What rosbags raises for a damaged bag: its own errors, and (for lengths that disagree with
# what follows them) AssertionError, struct.error, KeyError or IndexError from its parsers.
def _zstd_errors() -> tuple[type[BaseException], ...]:
    """The zstd errors rosbags may raise (a file-compressed storage file that is not zstd):
    zstandard's, and the standard library's zstd (backports.zstd before Python 3.14)."""
    found: list[type[BaseException]] = [zstandard.ZstdError]
    for module in ("compression.zstd", "backports.zstd"):
        try:
            found.append(importlib.import_module(module).ZstdError)
        except (ImportError, AttributeError):
            continue
    return tuple(found)


_ZSTD = _zstd_errors()
_DAMAGE: tuple[type[BaseException], ...] = (
    AnyReaderError, AssertionError, struct.error, KeyError, IndexError, EOFError, ValueError, *_ZSTD
)  # fmt: skip


def _said(exc: BaseException) -> str:
    if isinstance(exc, _ZSTD):
        return f"a storage file does not decompress as the zstd its metadata says ({exc})"
    if isinstance(exc, AnyReaderError | ValueError) and str(exc):
        return str(exc)
    return f"a record's lengths disagree with its contents: {type(exc).__name__}"


def _guarded(items: Iterator[T], path: Path) -> Iterator[T]:
    """``items``, with rosbags' errors for damage met while reading turned into InputError."""
    try:
        yield from items
    except _DAMAGE as exc:
        raise InputError(f"{path}: the bag is damaged ({_said(exc)})") from None


def open_log(path: Path, options: SourceOptions) -> RosbagLog:
    """The registry's reader of a ROS 1 bag, a rosbag2 folder or its .db3 (``options``: none
    of the log's own)."""
    return RosbagLog(Path(path))
