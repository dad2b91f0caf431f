"""ROS 1 ``.bag`` files and rosbag2 folders (sqlite3 or mcap storage), read with rosbags.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from akfs_log.errors import InputError

from . import bag_records, mcap_records
from .base import LogReader, TopicInfo, open_regular
from .messages import normalize_schema
from .options import SourceOptions
from .roslike import RosLikeSource

T = TypeVar("T")


class RosbagLog(LogReader):
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.format_name = "rosbag1" if self.path.suffix == ".bag" else "rosbag2"
        self._typestore = get_typestore(Stores.ROS2_HUMBLE)
        self._check_inflation()
        try:
            with self._open() as reader:
                self._topics = []
                by_topic: dict[str, list] = {}
                for c in reader.connections:
                    by_topic.setdefault(c.topic, []).append(c)
                for topic, conns in by_topic.items():
                    count = sum(c.msgcount for c in conns)
                    self._topics.append(
                        TopicInfo(
                            topic,
                            normalize_schema(conns[0].msgtype),
                            count,
                            reader.start_time,
                            reader.end_time,
                        )
                    )
        except _DAMAGE as exc:
            raise InputError(f"{self.path}: not a readable ROS bag ({_said(exc)})") from None

    def _check_inflation(self) -> None:
        """Refuses a chunk that inflates beyond the limit before rosbags decompresses it whole:
        a ROS 1 bag's chunks, or those of a rosbag2 folder's MCAP files."""
        if self.path.is_dir():
            for part in sorted(self.path.glob("*.mcap")):
                with open_regular(part, self.path) as f:
                    mcap_records.check_inflation(f, part)
        else:
            with open_regular(self.path) as f:
                bag_records.check_inflation(f, self.path)

    def _open(self) -> AnyReader:
        return AnyReader([self.path], default_typestore=self._typestore)

    def topics(self) -> list[TopicInfo]:
        return list(self._topics)

    def messages(
        self, topics: list[str], sparse: bool = False
    ) -> Iterator[tuple[str, str, int, object]]:
        if not topics:
            return
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic in set(topics)]
            for conn, log_time, raw in _guarded(reader.messages(connections=conns), self.path):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:  # rosbags raises several types for bad payloads
                    raise InputError(
                        f"{self.path} {conn.topic} at log time {log_time}: cannot "
                        f"decode {conn.msgtype} ({exc})"
                    ) from None
                yield conn.topic, normalize_schema(conn.msgtype), log_time, msg


class RosbagSource(RosLikeSource):
    def __init__(self, path: str | Path, options: SourceOptions | None = None) -> None:
        super().__init__(RosbagLog(Path(path)), options or SourceOptions())


# What rosbags raises for a damaged bag: its own errors, and (for lengths that disagree with
# what follows them) AssertionError, struct.error, KeyError or IndexError from its parsers.
_DAMAGE = (AnyReaderError, AssertionError, struct.error, KeyError, IndexError, EOFError, ValueError)


def _said(exc: BaseException) -> str:
    if isinstance(exc, AnyReaderError | ValueError) and str(exc):
        return str(exc)
    return f"a record's lengths disagree with its contents: {type(exc).__name__}"


def _guarded(items: Iterator[T], path: Path) -> Iterator[T]:
    """``items``, with rosbags' errors for damage met while reading turned into InputError."""
    try:
        yield from items
    except _DAMAGE as exc:
        raise InputError(f"{path}: the bag is damaged ({_said(exc)})") from None
