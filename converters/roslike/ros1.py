"""ROS 1 messages inside an MCAP (``ros1`` encoding, ``ros1msg`` schemas: what ``process``
writes for a ROS 1 bag), decoded with rosbags from the schema's own message definition.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.records import Schema

from akfs_log.errors import InputError


def deserialize_ros1(store: Any, data: bytes | memoryview, typename: str) -> tuple[Any, int]:
    """``(message, trailing bytes)``: a ROS 1 message decoded as roscpp and rospy decode it,
    field by field, ignoring bytes after the last field (librealsense's recorder appends 4 to
    every Image, where rosbags' own check refuses them); a message shorter than its type is an
    error (struct.error, ValueError) as before."""
    msgdef = store.get_msgdef(typename)
    message, pos = msgdef.deserialize_ros1(data, 0, msgdef.cls, store)
    if pos > len(data):
        raise ValueError(f"{typename} needs {pos} bytes, the message has {len(data)}")
    return message, len(data) - pos


class Trailing:
    """How many messages of each topic carried bytes after their last field."""

    def __init__(self) -> None:
        self.by_topic: dict[str, int] = {}

    def add(self, topic: str, extra: int) -> None:
        if extra:
            self.by_topic[topic] = self.by_topic.get(topic, 0) + 1


class Ros1DecoderFactory(DecoderFactory):
    """An mcap decoder factory for ``ros1`` channels: one rosbags typestore per schema."""

    def __init__(self, where: object = "") -> None:
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self.where = where
        self.trailing = Trailing()

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "ros1" or schema is None or schema.encoding != "ros1msg":
            return None
        decoder = self._decoders.get(schema.id)
        if decoder is None:
            decoder = self._decoders[schema.id] = _decoder(schema, self.where, self.trailing)
        return decoder


def _decoder(schema: Schema, where: object, trailing: Trailing) -> Callable[[bytes], Any]:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        types = get_types_from_msg(schema.data.decode(), schema.name)
        store = get_typestore(Stores.EMPTY)
        store.register(types)
    except Exception as exc:  # rosbags' parser raises its own errors for a bad definition
        head = f"{where}: " if where else ""
        raise InputError(f"{head}ros1msg schema {schema.name!r} cannot be parsed ({exc})") from None
    name = next(iter(types))  # the schema's own type comes first

    def decode(data: bytes) -> Any:
        message, extra = deserialize_ros1(store, data, name)
        trailing.add(schema.name, extra)
        return message

    return decode
