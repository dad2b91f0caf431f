"""A ROS 1 bag or a rosbag2 (sqlite3 or mcap storage) as an MCAP that keeps every message as it
is, the way ``mcap convert`` does: what ``process`` copies for a bag input.

* ROS 1: profile ``ros1``, ``ros1msg`` schemas (the bag's full message definition, named
  ``pkg/Type``), message encoding ``ros1``, the serialised bytes unchanged; channel metadata
  ``md5sum``, ``callerid`` and ``latching`` where the bag has them.
* rosbag2: profile ``ros2``, ``ros2msg`` schemas (the bag's definition, or the one rosbags
  generates from its ROS 2 Humble types where the bag stores none), message encoding ``cdr``,
  the CDR bytes unchanged; ``offered_qos_profiles`` where the bag has it.

Each bag connection is one channel (a ROS 1 topic recorded from two nodes has two), in the bag's
log-time order; log and publish times are the bag's receive times.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any

from mcap.writer import Writer

from .. import __version__
from ..errors import InputError
from .mcap_frames import COMPRESSION


def _ros1_name(msgtype: str) -> str:
    package, _, name = msgtype.partition("/msg/")
    return f"{package}/{name}" if name else msgtype


def _definition(conn: Any, typestore: Any, ros1: bool) -> tuple[str, bool]:
    """The connection's message definition and whether it is IDL. A rosbag2 written before Iron
    (sqlite3 storage, no ``type_description_hash``) stores none: the schema then carries the one
    rosbags generates from its type store, so that every reader of the output (this tool's
    ``inspect``/``export``/``view``, Foxglove, ``ros2 bag``) can decode the messages."""
    definition = conn.msgdef
    text = definition.data if definition is not None else ""
    is_idl = definition is not None and getattr(definition.format, "name", "") == "IDL"
    if not text and not ros1:
        from rosbags.typesys import TypesysError

        try:
            text = typestore.generate_msgdef(conn.msgtype, ros_version=2)[0]
        except TypesysError:  # a type the store does not know: the bag's (empty) one stays
            return "", False
        is_idl = False
    return text, is_idl


def _channel(
    writer: Writer, schemas: dict[tuple, int], conn: Any, typestore: Any, ros1: bool
) -> int:
    text, is_idl = _definition(conn, typestore, ros1)
    if ros1:
        key = (_ros1_name(conn.msgtype), "ros1msg", text)
    else:
        key = (conn.msgtype, "ros2idl" if is_idl else "ros2msg", text)
    if key not in schemas:
        schemas[key] = writer.register_schema(key[0], key[1], key[2].encode())
    metadata: dict[str, str] = {}
    ext = conn.ext
    if ros1:
        metadata["md5sum"] = conn.digest
        if getattr(ext, "callerid", None):
            metadata["callerid"] = ext.callerid
        if getattr(ext, "latching", None) is not None:
            metadata["latching"] = str(int(ext.latching))
        encoding = "ros1"
    else:
        qos = getattr(ext, "offered_qos_profiles", None)
        if isinstance(qos, str) and qos:
            metadata["offered_qos_profiles"] = qos
        encoding = getattr(ext, "serialization_format", "cdr") or "cdr"
    return writer.register_channel(conn.topic, encoding, schemas[key], metadata)


def write_bag_mcap(path: Path, stream: IO[bytes], compression: str, chunk_size: int) -> int:
    """Writes the bag at ``path`` into ``stream``; returns the number of messages."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    ros1 = Path(path).suffix == ".bag"
    writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
    writer.start(profile="ros1" if ros1 else "ros2", library=f"akfs-log {__version__}")
    schemas: dict[tuple, int] = {}
    channels: dict[int, int] = {}
    count = 0
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as bag:
            for conn in bag.connections:
                channels[conn.id] = _channel(writer, schemas, conn, bag.typestore, ros1)
            for conn, log_time, raw in bag.messages():
                writer.add_message(channels[conn.id], log_time, bytes(raw), log_time)
                count += 1
    except AnyReaderError as exc:
        raise InputError(f"{path}: not a readable ROS bag ({exc})") from None
    origin = {"input": str(path), "format": "rosbag1" if ros1 else "rosbag2"}
    writer.add_metadata("akfs-convert", origin)
    writer.finish()
    return count
