"""MCAP records read by their headers and byte ranges, for what ``mcap``'s readers do not
offer: walking a data section without reading its chunks, a chunk's header without its records,
one record at a known offset.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)

# zlib's CRC-32 (the same values), 7x faster: zlib-ng's folding with carry-less multiplies runs
# at ~25 GB/s here, the zlib 1.2.13 that CPython links at 3.5; it releases the GIL as zlib's does.
# Every chunk's records are checked once or twice a run (tests/bench/bench_crc32.py).
from zlib_ng.zlib_ng import crc32

MAGIC = b"\x89MCAP0\r\n"  # the MCAP format's leading and trailing magic bytes

RECORD_HEAD = 1 + 8  # a record's opcode and content length
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4  # start and end time, size, CRC, compression name's length
_FOOTER_RECORD = RECORD_HEAD + 8 + 8 + 4  # summary start, summary offset start, CRC
_DATA_END_RECORD = RECORD_HEAD + 4  # the data section's CRC
_LARGE_READ = 1 << 20  # bytes: a longer record is checked against the file before it is read


def data_records(stream: IO[bytes]) -> Iterator[tuple[int, int, int]]:
    """``(opcode, offset, length)`` of each record of the data section of the MCAP in ``stream``,
    up to and including its DataEnd record, by their headers alone (``length`` counts the whole
    record). Each record is found by seeking, so the caller may read ``stream`` between items.
    Raises EOFError where a record runs past the end."""
    size = stream.seek(0, os.SEEK_END)
    offset = len(MAGIC)
    while True:
        stream.seek(offset)
        head = stream.read(RECORD_HEAD)
        if len(head) < RECORD_HEAD:
            raise EOFError(f"the data section ends inside a record header at byte {offset}")
        opcode, content = struct.unpack("<BQ", head)
        length = RECORD_HEAD + content
        if offset + length > size:
            raise EOFError(f"the record at byte {offset} runs past the end of the file")
        yield opcode, offset, length
        if opcode == Opcode.DATA_END:
            return
        offset += length


# the data section's records that ``mcap``'s stream reader parses field by field (it skips no
# more than their length says and reads on where their fields end): their lengths must hold
# their fields, or the reader and a walk by lengths part ways
_BY_FIELDS: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.ATTACHMENT: Attachment,
    Opcode.METADATA: Metadata,
    Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.DATA_END: DataEnd,
}
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # a message's channel id, sequence, log and publish time


class _Within:
    """Reads of at most ``limit`` bytes from where ``stream`` is; notes a read cut short."""

    def __init__(self, stream: IO[bytes], limit: int) -> None:
        self.stream, self.left, self.cut = stream, limit, False

    def read(self, size: int) -> bytes:
        if size > self.left:
            self.cut, size = True, self.left
        data = self.stream.read(size)
        self.left -= len(data)
        return data


def check_length(stream: IO[bytes], opcode: int, offset: int, length: int) -> None:
    """A ValueError saying so where the record at ``offset`` (``length`` bytes in all, within
    the file) is too short for its fields: ``mcap``'s reader would read on past its end, where
    a walk by lengths goes; a longer record (padding, fields of a later version) is no lie."""
    content = length - RECORD_HEAD
    kind = _BY_FIELDS.get(opcode)
    if opcode == Opcode.MESSAGE:
        fits = content >= _MESSAGE_FIXED
    elif kind is None:
        return  # chunks are checked by their header; others are skipped by their length
    else:
        stream.seek(offset + RECORD_HEAD)
        view = _Within(stream, content)
        with contextlib.suppress(McapError, struct.error, UnicodeDecodeError):
            kind.read(ReadDataStream(view))  # type: ignore[arg-type]
        fits = not view.cut  # what else is wrong with it the readers say
    if not fits:
        name = Opcode(opcode).name.lower().replace("_", " ")
        raise ValueError(
            f"the {name} record at byte {offset} says it is {length} bytes long, "
            "shorter than its own fields"
        )


def record_at(stream: IO[bytes], offset: int, kind, length: int | None = None):
    """The record of class ``kind`` (of ``mcap.records``) at ``offset`` (``length`` bytes long,
    if known), and its bytes."""
    stream.seek(offset)
    if length is None:
        head = stream.read(RECORD_HEAD)
        if len(head) < RECORD_HEAD:
            raise EOFError(f"the file ends inside the record at byte {offset}")
        length = RECORD_HEAD + struct.unpack("<xQ", head)[0]
        stream.seek(offset)
    # a large read is checked against the file first (a read of 2^40 bytes: a MemoryError); a
    # small one after, not to drop a buffered reader's buffer for every small record
    if length > _LARGE_READ:
        if length > stream.seek(0, os.SEEK_END) - offset:
            raise EOFError(f"the file ends inside the record at byte {offset}")
        stream.seek(offset)
    raw = stream.read(length)
    if len(raw) < length:
        raise EOFError(f"the file ends inside the record at byte {offset}")
    content = ReadDataStream(io.BytesIO(raw[RECORD_HEAD:]))
    record = kind.read(content, length - RECORD_HEAD) if kind is Message else kind.read(content)
    return record, raw


def message_index_at(stream: IO[bytes], offset: int, limit: int) -> MessageIndex:
    """The message index record at ``offset``, refused (EOFError) if it says it is longer than
    ``limit`` bytes (its chunk index's ``message_index_length``): never a read of a lied size."""
    stream.seek(offset)
    head = stream.read(RECORD_HEAD)
    if len(head) < RECORD_HEAD:
        raise EOFError(f"the file ends inside the message index at byte {offset}")
    opcode, content = struct.unpack("<BQ", head)
    if opcode != Opcode.MESSAGE_INDEX:
        raise EOFError(f"the chunk index points at byte {offset}, which holds no message index")
    if RECORD_HEAD + content > limit:
        raise EOFError(
            f"the message index at byte {offset} says it is {RECORD_HEAD + content} bytes long, "
            f"more than its chunk's {limit}"
        )
    record, _ = record_at(stream, offset, MessageIndex, RECORD_HEAD + content)
    return record


@dataclass(frozen=True)
class ChunkHeader:
    """The fields of a chunk record before its records, and where they lie in the record."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records_at: int  # from the record's first byte
    records_length: int

    @staticmethod
    def read(stream: IO[bytes], offset: int, length: int) -> ChunkHeader:
        """The header of the chunk record at ``offset`` (``length`` bytes in all)."""
        stream.seek(offset + RECORD_HEAD)
        start, end, size, crc, name_length = struct.unpack("<QQQII", stream.read(_CHUNK_FIXED))
        at = RECORD_HEAD + _CHUNK_FIXED + name_length + 8
        if at > length:
            raise ValueError(f"the chunk at byte {offset} is shorter than its header")
        name = stream.read(name_length)
        (records_length,) = struct.unpack("<Q", stream.read(8))
        if at + records_length > length:
            raise ValueError(f"the chunk at byte {offset} is shorter than its records")
        return ChunkHeader(start, end, size, crc, name.decode(), at, records_length)

    @staticmethod
    def of(chunk: Chunk) -> ChunkHeader:
        """The header of ``chunk`` (an ``mcap.records.Chunk``) as it is written."""
        at = RECORD_HEAD + _CHUNK_FIXED + len(chunk.compression.encode()) + 8
        return ChunkHeader(
            chunk.message_start_time,
            chunk.message_end_time,
            chunk.uncompressed_size,
            chunk.uncompressed_crc,
            chunk.compression,
            at,
            len(chunk.data),
        )


def declared_data_crc(stream: IO[bytes]) -> int | None:
    """The data section CRC that the MCAP's DataEnd record declares (0: none), read where its
    summary section starts, or None where no DataEnd record is found there."""
    footer_at = stream.seek(0, os.SEEK_END) - _FOOTER_RECORD - len(MAGIC)
    if footer_at < 0:
        return None
    stream.seek(footer_at)
    opcode, _, summary_start = struct.unpack("<BQQ", stream.read(RECORD_HEAD + 8))
    # the summary (empty or not) lies between the DataEnd record and the footer
    if opcode != Opcode.FOOTER or not _DATA_END_RECORD <= summary_start <= footer_at:
        return None
    stream.seek(summary_start - _DATA_END_RECORD)
    opcode, length, crc = struct.unpack("<BQI", stream.read(_DATA_END_RECORD))
    return crc if opcode == Opcode.DATA_END and length == 4 else None


def _check_size(offset: int, header: ChunkHeader, size: int) -> None:
    """A ValueError where a chunk's records are not the size its header declares (a copy would
    carry the lie into its own chunk index)."""
    if size != header.uncompressed_size:
        raise ValueError(
            f"the chunk at byte {offset} declares {header.uncompressed_size} bytes of records "
            f"and holds {size}"
        )


class VerifiedChunks:
    """What a reading pass has checked of each chunk it decompressed, so that a later pass over
    the same file need not decompress it again: by chunk offset, the CRC-32 of its bytes as
    stored and a digest of the messages it holds (channel, offset in the records). Thread-safe;
    about 60 bytes a chunk."""

    def __init__(self) -> None:
        self._seen: dict[int, tuple[int, bytes]] = {}
        self._lock = threading.Lock()

    def add(self, offset: int, stored: bytes, held: list[tuple[int, int]]) -> None:
        entry = (crc32(stored), held_digest(held))
        with self._lock:
            self._seen[offset] = entry

    def get(self, offset: int) -> tuple[int, bytes] | None:
        with self._lock:
            return self._seen.get(offset)


def held_digest(held: list[tuple[int, int]]) -> bytes:
    """A digest of a chunk's messages, ``(channel id, offset)`` in any order."""
    import hashlib

    packed = struct.pack(f"<{2 * len(held)}Q", *(v for pair in sorted(held) for v in pair))
    return hashlib.blake2b(packed, digest_size=16).digest()


def chunk_records(
    stream: IO[bytes], offset: int, header: ChunkHeader, verified: VerifiedChunks | None = None
) -> bytes:
    """The records of the chunk at ``offset`` (its ``header`` read), decompressed and checked
    against its CRC (where it has one); ``verified`` records what was checked. Raises
    ValueError saying what is wrong."""
    stream.seek(offset + header.records_at)
    stored = data = stream.read(header.records_length)
    if header.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(data, header.uncompressed_size)
    elif header.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif header.compression:
        raise ValueError(f"the chunk at byte {offset}: unknown compression {header.compression!r}")
    _check_size(offset, header, len(data))
    computed = crc32(data)
    if header.uncompressed_crc not in (0, computed):
        raise ValueError(
            f"the chunk at byte {offset}: chunk CRC mismatch: expected "
            f"{header.uncompressed_crc:#010x}, computed {computed:#010x}"
        )
    if verified is not None:
        verified.add(offset, stored, _messages_in(io.BytesIO(data), len(data), 0, offset))
    return data


MAX_CHUNK_MIB = 256  # a chunk may inflate to at most this many MiB (AKFS_MAX_CHUNK_MIB overrides)


def max_chunk_bytes() -> int:
    """The inflation limit of one chunk, in bytes: :data:`MAX_CHUNK_MIB`, or the environment's
    ``AKFS_MAX_CHUNK_MIB`` (a positive number of MiB)."""
    text = os.environ.get("AKFS_MAX_CHUNK_MIB")
    try:
        mib = float(text) if text else MAX_CHUNK_MIB
    except ValueError:
        mib = -1.0
    if not mib > 0:
        from akfs_log.errors import ConfigError

        raise ConfigError(f"AKFS_MAX_CHUNK_MIB must be a number of MiB > 0, got {text!r}")
    return int(mib * 2**20)


def inflated_size(stream: IO[bytes], offset: int, header: ChunkHeader) -> int:
    """What the chunk at ``offset`` inflates to: the size its compressed frame declares where
    it declares one (zstd and lz4 allocate that much, whatever the chunk header says), else the
    most its compression can give (lz4: 255x), else its header's size."""
    if header.compression not in ("zstd", "lz4"):
        return header.records_length
    stream.seek(offset + header.records_at)
    head = stream.read(min(header.records_length, 32))
    try:
        if header.compression == "zstd":
            import zstandard

            size = zstandard.frame_content_size(head)
        else:
            import lz4.frame

            size = lz4.frame.get_frame_info(head)["content_size"] or -1
    except Exception:  # not a frame: decompressing it fails, and says so
        return header.uncompressed_size
    if size is None or size < 0:  # not declared: zstd stops at the header's size
        if header.compression == "zstd":
            return header.uncompressed_size
        # lz4 inflates what comes: a byte of a match's length adds at most 255 bytes
        return max(255 * header.records_length, header.uncompressed_size)
    return max(int(size), header.uncompressed_size)


def check_inflation(
    stream: IO[bytes], where: object, chunk_indexes: list[ChunkIndex] | None = None
) -> None:
    """Refuses an MCAP with a chunk that would inflate beyond :func:`max_chunk_bytes`, before
    anything is decompressed (a small file can declare gigabytes). Walks the data section by
    record headers, refusing as damage a record too short for its fields (where ``mcap``'s
    reader would part ways with the walk); damage past which nothing can be walked, such as a
    truncation, is left to the readers. The
    chunks the summary indexes (``chunk_indexes``, read from ``stream`` where not given) are
    checked too."""
    from akfs_log.errors import InputError

    limit = max_chunk_bytes()
    largest = (0, 0)  # (size, offset)
    walked = set()
    lie = None  # a record shorter than its fields: the reader reads on where the walk cannot
    try:
        for opcode, offset, length in data_records(stream):
            try:
                check_length(stream, opcode, offset, length)
            except ValueError as exc:
                lie = str(exc)
                break
            if opcode == Opcode.CHUNK:
                size = inflated_size(stream, offset, ChunkHeader.read(stream, offset, length))
                largest = max(largest, (size, offset))
                walked.add(offset)
                if size > limit:
                    break
    except (EOFError, ValueError, struct.error):
        pass  # the damage: the readers report it (what was walked up to it is checked)
    # the chunks the summary indexes, which the indexed readers go to directly: a wrong record
    # length before one of them ends the walk above early, never this check
    if chunk_indexes is None:
        chunk_indexes = _chunk_indexes(stream)
    for index in chunk_indexes:
        offset, length = index.chunk_start_offset, index.chunk_length
        if offset in walked:
            continue
        try:
            size = inflated_size(stream, offset, ChunkHeader.read(stream, offset, length))
        except (EOFError, ValueError, struct.error):
            continue  # not a chunk where the index says: the readers report it
        largest = max(largest, (size, offset))
    size, offset = largest
    if size > limit:
        raise InputError(
            f"{where}: the chunk at byte {offset} would inflate to {_mib(size)} MiB (at most "
            f"{_mib(limit)} MiB a chunk; AKFS_MAX_CHUNK_MIB raises the limit); "
            "refusing to decompress it"
        )
    if lie is not None:
        raise InputError(f"{where}: the file is damaged: {lie}")


def _chunk_indexes(stream: IO[bytes]) -> list[ChunkIndex]:
    """The summary's chunk indexes (none where the file has no readable summary); the summary's
    records are read, nothing is decompressed."""
    from mcap.reader import make_reader

    try:
        stream.seek(0)
        summary = make_reader(stream).get_summary()
    except Exception:  # no summary, or a damaged one: the data section's walk is all there is
        return []
    return list(summary.chunk_indexes) if summary is not None else []


def _mib(size: int) -> str:
    """``size`` bytes in MiB, to the MiB from 10 MiB up, else to two figures (0.25)."""
    mib = size / 2**20
    return f"{mib:.0f}" if mib >= 10 else f"{mib:.2g}"


_MESSAGE_HEAD = RECORD_HEAD + 2  # a message record's opcode, length and channel id


def chunk_messages(stream: IO[bytes], offset: int, header: ChunkHeader) -> list[tuple[int, int]]:
    """``(channel id, offset in the records)`` of every message in the chunk at ``offset``, in
    order: decompressed and CRC-checked (:func:`chunk_records`) where the chunk is compressed or
    has a CRC, else read record header by record header where it lies. Raises ValueError where a
    record runs past the chunk."""
    view: IO[bytes]
    if header.compression or header.uncompressed_crc:
        data = chunk_records(stream, offset, header)
        view, size = io.BytesIO(data), len(data)
        base = 0
    else:
        view, size, base = stream, header.records_length, offset + header.records_at
        _check_size(offset, header, size)
    return _messages_in(view, size, base, offset)


def _messages_in(view: IO[bytes], size: int, base: int, offset: int) -> list[tuple[int, int]]:
    """``(channel id, offset)`` of the messages in the ``size`` bytes of records at ``base`` of
    ``view`` (the chunk at ``offset``'s)."""
    found = []
    at = 0
    while at < size:
        view.seek(base + at)
        head = view.read(_MESSAGE_HEAD)
        if len(head) < RECORD_HEAD:
            raise ValueError(f"the chunk at byte {offset} ends inside a record")
        opcode, length = struct.unpack_from("<BQ", head)
        if at + RECORD_HEAD + length > size:
            raise ValueError(f"a record of the chunk at byte {offset} runs past its end")
        if opcode == Opcode.MESSAGE:
            if len(head) < _MESSAGE_HEAD:
                raise ValueError(f"a message of the chunk at byte {offset} is cut short")
            found.append((struct.unpack_from("<H", head, RECORD_HEAD)[0], at))
        at += RECORD_HEAD + length
    return found
