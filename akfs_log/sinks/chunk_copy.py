"""The copy of an MCAP by its chunks: every input chunk and its message indexes written unchanged
(copied in the kernel by byte range), each followed by a chunk of the annotations of the frames
it holds, and every chunk checked on a helper thread (decompression and CRC where it has them,
its messages against its message indexes always). :func:`~.annotated_copy.copy_annotated`
chooses it where no message is to be dropped and the chunks are already compressed as asked.

Reads records through :mod:`akfs_log.converters.containers.mcap_records`; writes with
:class:`~.mcap_copy.ChunkCopyWriter`.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Message, MessageIndex, Metadata

from .. import __version__
from ..converters.containers.mcap_records import (
    ChunkHeader,
    VerifiedChunks,
    chunk_messages,
    crc32,
    data_records,
    declared_data_crc,
    held_digest,
    record_at,
)
from ..errors import InputError
from .annotations import METADATA_NAME, Annotator, FrameRecord
from .mcap_copy import ChunkCopyWriter
from .mcap_frames import MCAP_COMPRESSION

CHECK_THREADS = 2  # chunks decompressed and CRC-checked at once (zstd and crc32 free the GIL)


class _ThreadStreams:
    """One read handle of ``path`` per checking thread (a shared one would be seeked by two)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._local = threading.local()
        self._all: list[IO[bytes]] = []
        self._lock = threading.Lock()

    def get(self) -> IO[bytes]:
        stream = getattr(self._local, "stream", None)
        if stream is None:
            stream = self._local.stream = open(self.path, "rb")  # noqa: SIM115 (closed on exit)
            with self._lock:
                self._all.append(stream)
        return stream

    def __enter__(self) -> _ThreadStreams:
        return self

    def __exit__(self, *_: object) -> None:
        for stream in self._all:
            stream.close()


def _validate(
    path: Path,
    streams: _ThreadStreams,
    offset: int,
    header: Any,
    indexes: list[MessageIndex],
    verified: VerifiedChunks | None = None,
) -> None:
    """A chunk copied unchanged must be what its CRC says (and decompress), and hold exactly the
    messages its message indexes list (the output's statistics are counted from them): a
    flipped byte, a duplicated or a missing index entry is an input error. Reads the chunk at
    ``offset`` with this thread's stream of ``streams``; one that ``verified`` holds (pass 1
    decompressed it and checked its CRC) is checked by the CRC-32 of its stored bytes and the
    digest of its messages instead of being decompressed again."""
    listed = sorted((i.channel_id, at) for i in indexes for _, at in i.records)
    seen = verified.get(offset) if verified is not None else None
    if seen is not None:  # decompressed and checked when it was read: its stored bytes again
        stream = streams.get()
        stream.seek(offset + header.records_at)
        if crc32(stream.read(header.records_length)) != seen[0]:
            raise InputError(f"{path}: the chunk at byte {offset} changed since it was read")
        if held_digest(listed) != seen[1]:
            raise InputError(
                f"{path}: the message indexes of the chunk at byte {offset} do not list the "
                "messages it holds; the file is damaged"
            )
        return
    try:
        held = chunk_messages(streams.get(), offset, header)
    except ValueError as exc:  # (zstd's and lz4's own errors are met by reading())
        raise InputError(f"{path}: {exc}; the file is damaged") from None
    if listed != sorted(held):
        raise InputError(
            f"{path}: the message indexes of the chunk at byte {offset} list {len(listed)} "
            f"messages, the chunk holds {len(held)} (or others); the file is damaged"
        )


class _DataCrc:
    """The running CRC of a data section, fed its byte ranges in order (on one thread)."""

    def __init__(self, path: Path, stream: IO[bytes]) -> None:
        self.path, self.stream, self.value, self.covered = path, stream, 0, 0

    def upto(self, end: int) -> None:
        self.stream.seek(self.covered)
        while self.covered < end:
            block = self.stream.read(min(end - self.covered, 16 << 20))
            self.value = crc32(block, self.value)
            self.covered += len(block)

    def check(self, end: int, declared: int) -> None:
        self.upto(end)
        if self.value != declared:
            raise InputError(
                f"{self.path}: data section CRC mismatch: expected {declared:#010x}, computed "
                f"{self.value:#010x}; the file is damaged"
            )


def copy_chunks(
    mcap_path: Path,
    out: Path,
    summary,
    records: list[FrameRecord],
    spool,
    metadata: dict[str, str],
    camera_frame: str,
    world_frame: str,
    compression: str,
    verified: VerifiedChunks | None = None,
) -> None:
    """The copy when the input's chunks can be kept as they are (see
    :func:`~.annotated_copy.copy_annotated`): every input chunk and its message indexes are written
    unchanged, each followed by a chunk of the annotations of the frames it holds (colour log
    time up to the chunk's end). A message outside any chunk joins the next annotation chunk.

    The input's data section is walked by record headers; a chunk's bytes are copied by the
    kernel; on a helper thread, each chunk is checked against its CRC (decompressed where it is
    compressed) and its messages against its message indexes (a raw chunk without a CRC: by its
    records' headers alone)."""
    checks: deque[Future[None]] = deque()  # the checks run beside the copy (zstd, crc32: no GIL)

    def check(wait: int) -> None:
        while len(checks) > wait:
            checks.popleft().result()

    streams = _ThreadStreams(mcap_path)  # each checking thread reads with its own
    with (
        open(mcap_path, "rb") as f_in,
        open(mcap_path, "rb") as f_check,  # the data section CRC's (one thread, in order)
        open(out, "wb") as f_out,
        ThreadPoolExecutor(1, thread_name_prefix="akfs-crc") as helper,
        ThreadPoolExecutor(CHECK_THREADS, thread_name_prefix="akfs-chunk") as checkers,
        streams,
    ):
        writer = ChunkCopyWriter(f_out, MCAP_COMPRESSION[compression])
        profile = make_reader(f_in).get_header().profile
        writer.start(
            profile,
            f"akfs-log {__version__}",
            summary.schemas.values(),
            summary.channels.values(),
        )
        annotator = Annotator(writer, profile, records, spool, camera_frame, world_frame)
        declared = declared_data_crc(f_in)  # most writers declare none (0)
        if declared is None:
            raise InputError(
                f"{mcap_path}: no DataEnd record ends the data section where the footer says the "
                "summary starts; the file is damaged"
            )
        data_crc = _DataCrc(mcap_path, f_check) if declared != 0 else None
        chunk: tuple[int, int, ChunkHeader] | None = None
        indexes: list[tuple[MessageIndex, bytes]] = []
        # Every chunk the walk meets must be one the summary indexes, and every indexed one met:
        # a damaged record length would otherwise copy garbage, or skip a chunk, silently.
        indexed = {i.chunk_start_offset: i.chunk_length for i in summary.chunk_indexes}

        def copy_pending() -> None:
            nonlocal chunk, indexes
            if chunk is not None:
                offset, length, header = chunk
                parsed = [index for index, _ in indexes]
                checks.append(
                    checkers.submit(_validate, mcap_path, streams, offset, header, parsed, verified)
                )
                writer.copy_chunk_record(f_in, offset, length, header, indexes)
                annotator.until(header.message_end_time)
                writer.flush_chunk()
            chunk, indexes = None, []

        for opcode, offset, length in data_records(f_in):
            if opcode == Opcode.MESSAGE_INDEX:
                indexes.append(record_at(f_in, offset, MessageIndex, length))
                continue
            copy_pending()
            if data_crc is not None:
                checks.append(helper.submit(data_crc.upto, offset))
            if opcode == Opcode.CHUNK:
                if indexed.pop(offset, None) != length:
                    raise InputError(
                        f"{mcap_path}: the chunk at byte {offset} is not the one the file's "
                        "index lists there; the file is damaged"
                    )
                header = ChunkHeader.read(f_in, offset, length)
                check(wait=2 * CHECK_THREADS)  # a damaged chunk still fails the run, a few later
                chunk = (offset, length, header)
            elif opcode == Opcode.MESSAGE:
                message, _ = record_at(f_in, offset, Message, length)
                writer.add_message(
                    message.channel_id,
                    message.log_time,
                    message.data,
                    message.publish_time,
                    message.sequence,
                )
            elif opcode == Opcode.METADATA:
                meta, _ = record_at(f_in, offset, Metadata, length)
                if meta.name != METADATA_NAME:
                    writer.add_metadata(meta.name, meta.metadata)
            elif opcode == Opcode.ATTACHMENT:
                att, _ = record_at(f_in, offset, Attachment, length)
                writer.add_attachment(
                    att.create_time, att.log_time, att.name, att.media_type, att.data
                )
            elif opcode == Opcode.DATA_END and data_crc is not None:
                checks.append(helper.submit(data_crc.check, offset, declared))
            # Header, schemas and channels were written by start(); indexes are rebuilt.
        if indexed:
            raise InputError(
                f"{mcap_path}: the chunk at byte {min(indexed)} is in the file's index but not "
                "in its data section; the file is damaged"
            )
        copy_pending()
        check(wait=0)
        annotator.until(None)
        writer.add_metadata(METADATA_NAME, metadata)
        writer.finish()
