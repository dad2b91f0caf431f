"""ROS 1 ``.bag`` files and rosbag2 folders (sqlite3 or mcap storage), read with rosbags.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from akfs_log.errors import InputError

from .base import LogReader, TopicInfo
from .messages import normalize_schema
from .options import SourceOptions
from .roslike import RosLikeSource


class RosbagLog(LogReader):
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.format_name = "rosbag1" if self.path.suffix == ".bag" else "rosbag2"
        self._typestore = get_typestore(Stores.ROS2_HUMBLE)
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
        except AnyReaderError as exc:
            raise InputError(f"{self.path}: not a readable ROS bag ({exc})") from None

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
            for conn, log_time, raw in reader.messages(connections=conns):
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
