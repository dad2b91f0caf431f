"""ROS 1 bag (v2.0) records read by their headers, for what rosbags does not offer: a check of
what each compressed chunk inflates to before anything decompresses it whole (rosbags inflates a
chunk in one call, whatever its size).

The format (wiki.ros.org/Bags/Format/2.0): after the line ``#ROSBAG V2.0``, records of
``header_len`` (uint32), a header of fields (uint32 length, then ``name=value``), ``data_len``
(uint32) and the data. A chunk record (``op`` 0x05) names its ``compression`` (``none``, ``bz2``
or ``lz4``) and declares its inflated ``size`` (uint32); its data are the compressed records.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from typing import IO

from .mcap_records import max_chunk_bytes

MAGIC = b"#ROSBAG V2.0\n"
OP_CHUNK = 0x05
_MAX_HEADER = 1 << 20  # no real record header is near this; a larger one is damage
_PIECE = 1 << 20  # compressed bytes fed to a decompressor at a time


def header_fields(raw: bytes) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header. Raises ValueError where one runs past it."""
    fields = {}
    at = 0
    while at < len(raw):
        if at + 4 > len(raw):
            raise ValueError("a header field's length is cut short")
        (length,) = struct.unpack_from("<I", raw, at)
        at += 4
        if at + length > len(raw):
            raise ValueError("a header field runs past its header")
        name, sep, value = raw[at : at + length].partition(b"=")
        if not sep:
            raise ValueError("a header field has no '='")
        fields[name.decode("latin-1")] = value
        at += length
    return fields


def records(stream: IO[bytes]) -> Iterator[tuple[dict[str, bytes], int, int]]:
    """``(header fields, offset of the data, data length)`` of each top-level record of the bag
    in ``stream``, by their headers alone. Each record is found by seeking, so the caller may
    read ``stream`` between items. Raises ValueError where a record is damaged or cut short."""
    size = stream.seek(0, os.SEEK_END)
    offset = len(MAGIC)
    while offset < size:
        stream.seek(offset)
        head = stream.read(4)
        if len(head) < 4:
            raise ValueError(f"the bag ends inside the record at byte {offset}")
        (header_len,) = struct.unpack("<I", head)
        if header_len > min(_MAX_HEADER, size - offset - 8):
            raise ValueError(f"the record at byte {offset} declares a {header_len}-byte header")
        fields = header_fields(stream.read(header_len))
        (data_len,) = struct.unpack("<I", stream.read(4))
        data_at = offset + 8 + header_len
        if data_at + data_len > size:
            raise ValueError(f"the record at byte {offset} runs past the end of the bag")
        yield fields, data_at, data_len
        offset = data_at + data_len


def _decompressor(compression: str):
    if compression == "bz2":
        import bz2

        return bz2.BZ2Decompressor()
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor()
    return None


def inflated_size(stream: IO[bytes], at: int, length: int, compression: str, limit: int) -> int:
    """What the ``length`` bytes at ``at``, compressed by ``compression``, inflate to: counted by
    decompressing them piece by piece without keeping the output, stopping once past ``limit``.
    A chunk may hold several streams one after the other (Python's ``bz2.decompress``, which
    rosbags uses, reads them all); data after the last that is no stream is ignored, as there."""
    decompressor = _decompressor(compression)
    if decompressor is None:
        return length
    total = 0
    left = length
    pending = b""
    stream.seek(at)
    while total <= limit:
        if not pending and decompressor.needs_input:
            if left == 0:
                break
            pending = stream.read(min(left, _PIECE))
            left -= len(pending)
        try:
            out = decompressor.decompress(pending, max_length=_PIECE)
        except (OSError, EOFError, RuntimeError, ValueError):
            break  # damaged, or trailing bytes: rosbags' decompressor deals with them
        pending = b""
        total += len(out)
        if decompressor.eof:  # one stream ended: what follows may be the next
            pending = decompressor.unused_data
            decompressor = _decompressor(compression)
            if not pending and left == 0:
                break
    return total


# The bags this process has checked, by file identity and limit: a command opens its input more
# than once (an online strategy reads it twice), and the check inflates every bz2 chunk.
_PASSED: set[tuple[int, ...]] = set()


def check_inflation(stream: IO[bytes], where: object) -> None:
    """Refuses a bag with a chunk that inflates beyond :func:`max_chunk_bytes` (a 2.5 MB bag
    can inflate to gigabytes), before rosbags decompresses anything; once per file and limit
    (a file changed since is checked again). Damage that stops the walk is left to rosbags,
    which reports it."""
    from akfs_log.errors import InputError

    limit = max_chunk_bytes()
    st = os.fstat(stream.fileno())
    identity = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, limit)
    if identity in _PASSED:
        return
    stream.seek(0)
    if stream.read(len(MAGIC)) != MAGIC:
        return  # not a v2.0 bag: rosbags says so
    refused = None
    try:
        for fields, at, length in records(stream):
            if fields.get("op") == bytes([OP_CHUNK]):
                compression = fields.get("compression", b"none").decode("latin-1")
                if inflated_size(stream, at, length, compression, limit) > limit:
                    refused = (at, compression)
                    break
    except (ValueError, struct.error, UnicodeDecodeError):
        pass  # the damage: rosbags reports it (what was walked up to it is checked)
    if refused is None:
        _PASSED.add(identity)
        return
    raise InputError(
        f"{where}: the chunk at byte {refused[0]} inflates to more than "
        f"{limit / 2**20:.0f} MiB ({refused[1]}; at most {limit / 2**20:.0f} MiB a chunk, "
        "AKFS_MAX_CHUNK_MIB raises the limit); refusing to decompress it"
    )
