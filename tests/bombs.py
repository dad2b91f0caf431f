"""Crafted decompression bombs at their real sizes, written without holding them in memory."""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def zstd_chunk_mcap(path: Path, inflated: int, declared: int | None = None) -> Path:
    """An MCAP (no summary) whose one zstd chunk holds a message of ``inflated`` zero bytes (its
    frame says so), the chunk header declaring ``declared`` (default: the truth)."""
    import io

    import zstandard

    message_head = struct.pack("<BQHIQQ", 0x05, 22 + (inflated - 31), 1, 0, 1, 1)  # 31: its header
    payload = inflated - len(message_head)
    packed = io.BytesIO()
    compressor = zstandard.ZstdCompressor(level=1)
    with compressor.stream_writer(packed, size=inflated, closefd=False) as writer:
        writer.write(message_head)
        block = bytes(1 << 20)
        left = payload
        while left > 0:
            writer.write(block[: min(left, len(block))])
            left -= len(block)
    records = packed.getvalue()
    header = _record(0x01, _string("") + _string("bomb"))
    schema = _record(
        0x03, struct.pack("<H", 1) + _string("x") + _string("jsonschema") + _string("{}")
    )
    channel = _record(
        0x04, struct.pack("<HH", 1, 1) + _string("/bomb") + _string("json") + struct.pack("<I", 0)
    )
    size = inflated if declared is None else declared
    chunk = _record(
        0x06,
        struct.pack("<QQQI", 1, 1, size, 0) + _string("zstd") + struct.pack("<Q", len(records))
        + records,
    )  # fmt: skip
    data_end = _record(0x0F, struct.pack("<I", 0))
    footer = _record(0x02, struct.pack("<QQI", 0, 0, 0))
    path.write_bytes(MAGIC + header + schema + channel + chunk + data_end + footer + MAGIC)
    return path


def _bag_records(data: bytes):
    """``(offset, header fields, data offset, data length)`` of each top-level record of a ROS 1
    bag, read here by the format (wiki.ros.org/Bags/Format/2.0), apart from the code under test."""
    at = len(b"#ROSBAG V2.0\n")
    while at < len(data):
        (header_len,) = struct.unpack_from("<I", data, at)
        fields, pos = {}, at + 4
        while pos < at + 4 + header_len:
            (n,) = struct.unpack_from("<I", data, pos)
            name, _, value = data[pos + 4 : pos + 4 + n].partition(b"=")
            fields[name] = value
            pos += 4 + n
        (data_len,) = struct.unpack_from("<I", data, pos)
        yield at, fields, pos + 4, data_len
        at = pos + 4 + data_len


def bz2_chunk_bag(path: Path, frames, inflated: int) -> Path:
    """A real RGB-D ROS 1 bag (rosbags' writer, bz2 chunks) whose first chunk inflates to about
    ``inflated`` bytes: bz2 streams of zeros appended after its own stream (``bz2.decompress``,
    which rosbags calls on a whole chunk, reads every stream; the messages' offsets still hold).
    Its chunk header keeps declaring the true size; the bag header's index position is moved."""
    import bz2

    import roswriters as rw
    from rosbags.rosbag1 import Writer

    msgs = rw._Msgs(rw.Stores.ROS1_NOETIC)
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat.BZ2)
    with writer:
        rw.write_all(writer, msgs, rw.robot_messages(frames, msgs))
    data = path.read_bytes()
    records = list(_bag_records(data))
    chunk = next(r for r in records if r[1][b"op"] == b"\x05")
    _, _, chunk_data, chunk_len = chunk
    block = 64 << 20
    zeros = bz2.compress(bytes(block), 9)
    extra = zeros * max(1, inflated // block)
    out = bytearray(data[: chunk_data - 4])
    out += struct.pack("<I", chunk_len + len(extra))
    out += data[chunk_data : chunk_data + chunk_len] + extra
    out += data[chunk_data + chunk_len :]
    head_at, head_fields, _, _ = records[0]
    assert head_fields[b"op"] == b"\x03"
    index_pos = struct.unpack("<Q", head_fields[b"index_pos"])[0] + len(extra)
    field = out.index(b"index_pos=", head_at) + len(b"index_pos=")
    out[field : field + 8] = struct.pack("<Q", index_pos)
    path.write_bytes(bytes(out))
    return path
