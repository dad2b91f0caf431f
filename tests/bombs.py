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
