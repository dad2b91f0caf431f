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


class Ros1DecoderFactory(DecoderFactory):
    """An mcap decoder factory for ``ros1`` channels: one rosbags typestore per schema."""

    def __init__(self, where: object = "") -> None:
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self.where = where

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "ros1" or schema is None or schema.encoding != "ros1msg":
            return None
        decoder = self._decoders.get(schema.id)
        if decoder is None:
            decoder = self._decoders[schema.id] = _decoder(schema, self.where)
        return decoder


def _decoder(schema: Schema, where: object) -> Callable[[bytes], Any]:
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
        return store.deserialize_ros1(data, name)

    return decode
