"""Semantic mutations for the fuzzer: damage that passes the checks a byte flip trips (CRCs,
magic, indexes), so that it reaches the parsers behind them.

MCAP: a message payload changed and the file written again by mcap's own writer (CRCs and
indexes true to the damage); messages out of log-time order; a record length, a chunk's
declared size or a summary field set to 0, the maximum or off by a little, with the chunk or
summary CRC computed again. ROS 1 bag: record lengths and header fields. rosbag2 sqlite3: a
message blob or row. TUM folder: valid PNGs that lie (another size, depth, channel count; an
IHDR declaring a huge image, its CRC fixed). Each function takes bytes or a path and a
``random.Random`` and returns what it did, in words.
"""

from __future__ import annotations

import io
import random
import sqlite3
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
from bombs import bag_records
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"


def nasty(rng: random.Random, value: int, bits: int) -> int:
    """A value a length or a count should never have: 0, the maximum, or off by a little."""
    top = (1 << bits) - 1
    return rng.choice([0, top, top >> 1, value + 1, value - 1, value + 8, value * 2, 1]) & top


def rewrite_mcap(data: bytes, rng: random.Random) -> tuple[str, bytes]:
    """The MCAP's messages written again by mcap's writer, one of them changed (its payload's
    bytes or a 4-byte length or size field in it) or the messages out of log-time order."""
    reader = make_reader(io.BytesIO(data))
    items = list(reader.iter_messages(log_time_order=False))
    summary = reader.get_summary()
    kind = rng.choice(["payload bytes", "payload field", "payload cut", "order"])
    k = rng.randrange(len(items))
    payloads = [bytearray(m.data) for _, _, m in items]
    times = [(m.log_time, m.publish_time) for _, _, m in items]
    if kind == "payload bytes":
        p = payloads[k]
        for i in rng.sample(range(len(p)), min(len(p), rng.randint(1, 6))):
            p[i] ^= 1 << rng.randrange(8)
    elif kind == "payload field":  # CDR and ROS 1 lengths, widths, heights, steps are 4 bytes
        p = payloads[k]
        at = rng.randrange(0, max(1, len(p) - 4), 4)
        (old,) = struct.unpack_from("<I", p, at)
        struct.pack_into("<I", p, at, nasty(rng, old, 32))
    elif kind == "payload cut":
        del payloads[k][rng.randrange(len(payloads[k]) + 1) :]
    else:
        order = list(range(len(items)))
        i, j = sorted(rng.sample(order, 2))
        times[i], times[j] = times[j], times[i]
    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=32768)
    writer.start(profile=reader.get_header().profile, library="akfs-log fuzzer")
    schema_ids, channel_ids = {}, {}
    for schema in summary.schemas.values():
        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
    for channel in summary.channels.values():
        channel_ids[channel.id] = writer.register_channel(
            channel.topic,
            channel.message_encoding,
            schema_ids.get(channel.schema_id, 0),
            dict(channel.metadata),
        )
    for (_, channel, message), payload, (log_time, publish_time) in zip(
        items, payloads, times, strict=True
    ):
        writer.add_message(
            channel_ids[channel.id], log_time, bytes(payload), publish_time, message.sequence
        )
    writer.finish()
    return f"rewritten: {kind} of message {k}", out.getvalue()


def _records(data: bytes, start: int, end: int) -> list[tuple[int, int, int]]:
    """``(opcode, offset, length)`` of the records in ``data[start:end]`` (whole records)."""
    found, at = [], start
    while at + 9 <= end:
        opcode, length = struct.unpack_from("<BQ", data, at)
        if at + 9 + length > end:
            break
        found.append((opcode, at, 9 + length))
        at += 9 + length
    return found


def mcap_fields(data: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A length or size set to a nasty value with the CRC that covers it computed again: a
    record's length, a record's length inside an uncompressed chunk (its chunk CRC fixed), a
    chunk's declared uncompressed size, or a summary field (the summary CRC fixed)."""
    data = bytearray(data)
    summary_start, _, _ = struct.unpack_from("<QQI", data, len(data) - 8 - 20)
    records = _records(data, len(MCAP_MAGIC), summary_start or len(data) - 8)
    chunks = [r for r in records if r[0] == 0x06]
    kind = rng.choice(["record length", "chunk record length", "chunk size", "summary field"])
    if kind == "record length":
        _, at, length = rng.choice(records)
        struct.pack_into("<Q", data, at + 1, nasty(rng, length - 9, 64))
        return f"fields: record length at {at}", bytes(data)
    _, at, _ = rng.choice(chunks)
    if kind == "chunk size":
        (size,) = struct.unpack_from("<Q", data, at + 9 + 16)
        struct.pack_into("<Q", data, at + 9 + 16, rng.choice([0, 1 << 40, size + 1, size - 1]))
        return f"fields: chunk size at {at}", bytes(data)
    if kind == "chunk record length":
        (name_len,) = struct.unpack_from("<I", data, at + 9 + 28)
        head = at + 9 + 32 + name_len
        compression = bytes(data[at + 9 + 32 : head])
        (records_len,) = struct.unpack_from("<Q", data, head)
        inner = _records(data, head + 8, head + 8 + records_len)
        if compression or not inner:  # compressed: its records are behind the compression
            return mcap_fields(bytes(data), rng)
        _, rat, rlen = rng.choice(inner)
        struct.pack_into("<Q", data, rat + 1, nasty(rng, rlen - 9, 64))
        struct.pack_into(
            "<I", data, at + 9 + 24, zlib.crc32(data[head + 8 : head + 8 + records_len])
        )
        return f"fields: inner record length at {rat}, chunk CRC fixed", bytes(data)
    if not summary_start:
        return mcap_fields(bytes(data), rng)
    end = len(data) - 8 - 29  # the footer record
    inner = _records(data, summary_start, end)
    opcode, sat, slen = rng.choice(inner)
    field = rng.randrange(sat + 9, sat + slen - 7) if slen > 16 else sat + 9
    (old,) = struct.unpack_from("<Q", data, field)
    struct.pack_into("<Q", data, field, nasty(rng, old, 64))
    crc = zlib.crc32(data[summary_start : len(data) - 8 - 4])
    struct.pack_into("<I", data, len(data) - 8 - 4, crc)
    return f"fields: summary record {opcode:#x} at {sat}, byte {field - sat}", bytes(data)


def bag_fields(data: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A ROS 1 bag with a record's header or data length, or a numeric header field (index
    position, counts, chunk position, sizes, the op code), set to a nasty value."""
    data = bytearray(data)
    at, fields, data_at, data_len = rng.choice(list(bag_records(bytes(data))))
    kind = rng.choice(["header length", "data length", "field", "field"])
    if kind == "header length":
        (old,) = struct.unpack_from("<I", data, at)
        struct.pack_into("<I", data, at, nasty(rng, old, 32))
        return f"bag: header length at {at}", bytes(data)
    if kind == "data length":
        struct.pack_into("<I", data, data_at - 4, nasty(rng, data_len, 32))
        return f"bag: data length at {at}", bytes(data)
    name, (value_at, size) = rng.choice(list(fields.items()))
    if size in (1, 4, 8):
        fmt = {1: "<B", 4: "<I", 8: "<Q"}[size]
        (old,) = struct.unpack_from(fmt, data, value_at)
        struct.pack_into(fmt, data, value_at, nasty(rng, old, 8 * size))
    else:  # a string field: another value
        data[value_at : value_at + size] = bytes(rng.randrange(256) for _ in range(size))
    return f"bag: field {name.decode(errors='replace')} at {at}", bytes(data)


def sqlite_blob(db: Path, rng: random.Random) -> str:
    """A rosbag2 sqlite3 database with one message's blob, time stamp or topic changed."""
    with sqlite3.connect(db) as con:
        ids = [r[0] for r in con.execute("SELECT id FROM messages")]
        row = rng.choice(ids)
        kind = rng.choice(["blob bytes", "blob cut", "blob field", "timestamp", "topic"])
        (blob,) = con.execute("SELECT data FROM messages WHERE id = ?", (row,)).fetchone()
        blob = bytearray(blob)
        if kind == "blob bytes":
            for i in rng.sample(range(len(blob)), min(len(blob), rng.randint(1, 6))):
                blob[i] ^= 1 << rng.randrange(8)
        elif kind == "blob cut":
            del blob[rng.randrange(len(blob) + 1) :]
        elif kind == "blob field":
            at = rng.randrange(0, max(1, len(blob) - 4), 4)
            struct.pack_into("<I", blob, at, nasty(rng, struct.unpack_from("<I", blob, at)[0], 32))
        if kind == "timestamp":
            con.execute(
                "UPDATE messages SET timestamp = ? WHERE id = ?",
                (rng.choice([0, -1, 2**63 - 1, 1]), row),
            )
        elif kind == "topic":
            con.execute(
                "UPDATE messages SET topic_id = ? WHERE id = ?", (rng.choice([0, 99, -1]), row)
            )
        else:
            con.execute("UPDATE messages SET data = ? WHERE id = ?", (bytes(blob), row))
    return f"sqlite: {kind} of message {row}"


def lying_png(path: Path, rng: random.Random) -> str:
    """A TUM image replaced by a valid PNG that is not what the folder says it is."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    h, w = image.shape[:2]
    kind = rng.choice(["size", "channels", "depth", "ihdr"])
    if kind == "size":
        lie = cv2.resize(image, (rng.choice([1, w // 2, w + 1]), rng.choice([1, h // 2, h + 3])))
    elif kind == "channels":
        lie = (
            cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            if image.ndim == 3
            else np.dstack([image] * rng.choice([3, 4]))
        )
    elif kind == "depth":
        lie = (
            (image // 256).astype(np.uint8)
            if image.dtype == np.uint16
            else image.astype(np.uint16) * 257
        )
    else:  # a small PNG whose IHDR (CRC fixed) declares a huge or an empty image
        ok, buf = cv2.imencode(".png", image)
        data = bytearray(buf.tobytes())
        size = rng.choice([(1 << 31) - 1, 65535, 0])
        struct.pack_into(">II", data, 16, size, rng.choice([size, h]))
        struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))
        path.write_bytes(bytes(data))
        return f"png: IHDR says {size}"
    ok, buf = cv2.imencode(".png", lie)
    assert ok
    path.write_bytes(buf.tobytes())
    return f"png: {kind} ({lie.shape}, {lie.dtype})"
