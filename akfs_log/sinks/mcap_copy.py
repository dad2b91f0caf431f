"""An MCAP writer that copies the chunks of an existing MCAP as they are and adds messages of its
own, so that ``process`` need not decompress and re-compress every image of a log.

``mcap.writer.Writer`` can only take messages one by one, and re-compressing a 640x480 log's
chunks costs ~6 ms per frame at zstd's default level: more than a third of ``process``. This
writer takes an input chunk record and the message index records that follow it unchanged
(compressed bytes, CRC, message offsets) and writes its own messages (the annotations) into
chunks of their own, between the copied ones. Records are encoded with ``mcap.records``; the
summary section (schemas, channels, statistics, chunk / attachment / metadata indexes, summary
offsets, footer CRC) is laid out as ``mcap.writer.Writer`` lays it out.

Copied chunks do not pass through this process where the kernel can copy them
(``os.copy_file_range``):
:func:`~akfs_log.converters.containers.mcap_records.data_records` walks the input's data section
by record headers, and :meth:`ChunkCopyWriter.copy_chunk_record`
copies a chunk record by its byte range.

It duck-types the part of ``mcap.writer.Writer`` that
:class:`~akfs_log.sinks.mcap_frames.ProtobufChannels` and
``mcap_protobuf.writer.register_schema`` use (``register_schema``, ``register_channel``,
``add_message``).

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import errno
import os
import struct
from collections import defaultdict
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ..converters.containers.mcap_records import MAGIC, ChunkHeader, crc32


def copy_range(source: IO[bytes], offset: int, length: int, target: IO[bytes]) -> None:
    """Writes ``length`` bytes of ``source`` from ``offset`` at ``target``'s position (both
    files): in the kernel (``os.copy_file_range``) where it can, else through a buffer."""
    target.flush()
    at = target.tell()
    done = 0
    if hasattr(os, "copy_file_range"):
        try:
            while done < length:
                n = os.copy_file_range(
                    source.fileno(), target.fileno(), length - done, offset + done, at + done
                )
                if n == 0:
                    raise EOFError(f"the file ends inside the record at byte {offset}")
                done += n
        except OSError as exc:  # a file system or kernel that cannot: copied below
            if exc.errno not in (errno.EXDEV, errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
                raise
    source.seek(offset + done)
    target.seek(at + done)
    while done < length:
        block = source.read(min(length - done, 16 << 20))
        if not block:
            raise EOFError(f"the file ends inside the record at byte {offset}")
        target.write(block)
        done += len(block)
    target.seek(at + length)


def _encoded(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def compress(data: bytes, compression: str) -> bytes:
    """Chunk data compressed as ``mcap.writer.Writer`` compresses it (``""`` = none)."""
    if compression == "zstd":
        import zstandard

        return zstandard.compress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(data)
    if compression == "":
        return data
    raise ValueError(f"unknown chunk compression {compression!r}")


class ChunkCopyWriter:
    """Writes into a binary stream positioned at 0; call :meth:`start` first, :meth:`finish` last.

    ``compression`` is the MCAP name of the compression of the chunks this writer builds
    (``"zstd"``, ``"lz4"`` or ``""``); copied chunks keep their own.
    """

    def __init__(self, stream, compression: str) -> None:
        self._stream = stream
        self._compression = compression
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._start_time: int | None = None
        self._end_time = 0
        self._pending: list[Message] = []  # this writer's messages not yet in a chunk

    # -- records -----------------------------------------------------------------------------

    def _write(self, record) -> tuple[int, int]:
        """Writes a record; returns (offset, length) of what was written."""
        data = _encoded(record)
        offset = self._stream.tell()
        self._stream.write(data)
        return offset, len(data)

    def _times(self, start: int, end: int) -> None:
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)

    def start(self, profile: str, library: str, schemas=(), channels=()) -> None:
        """The header, then the given schemas and channels (the input's, with their ids)."""
        self._stream.write(MAGIC)
        self._write(Header(profile=profile, library=library))
        for schema in schemas:
            self._schemas[schema.id] = schema
            self._write(schema)
        for channel in channels:
            self._channels[channel.id] = channel
            self._write(channel)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(
            id=max(self._schemas, default=0) + 1, data=data, encoding=encoding, name=name
        )
        self._schemas[schema.id] = schema
        self._write(schema)
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        channel = Channel(
            id=max(self._channels, default=-1) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata=dict(metadata or {}),
            schema_id=schema_id,
        )
        self._channels[channel.id] = channel
        self._write(channel)
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Buffers a message of a known channel; :meth:`flush_chunk` writes the buffered ones as
        one chunk."""
        if channel_id not in self._channels:
            raise ValueError(f"message of unknown channel {channel_id}")
        self._pending.append(
            Message(
                channel_id=channel_id,
                log_time=log_time,
                data=data,
                publish_time=publish_time,
                sequence=sequence,
            )
        )

    # -- chunks ------------------------------------------------------------------------------

    def copy_chunk_record(
        self,
        source: IO[bytes],
        offset: int,
        length: int,
        header: ChunkHeader,
        indexes: list[tuple[MessageIndex, bytes]],
    ) -> None:
        """Writes the chunk record at ``offset`` of ``source`` (``length`` bytes) and its message
        index records (each parsed, and its bytes) unchanged. Their channels must have been given
        to :meth:`start`."""
        for index, _ in indexes:
            if index.channel_id not in self._channels:
                raise ValueError(f"chunk has messages of unknown channel {index.channel_id}")
        chunk_offset = self._stream.tell()
        copy_range(source, offset, length, self._stream)
        self._indexed(chunk_offset, length, header, indexes)

    def flush_chunk(self) -> None:
        """Writes the messages buffered by :meth:`add_message` (if any) as one chunk."""
        if not self._pending:
            return
        self._pending.sort(key=lambda m: m.log_time)  # stable: equal times keep their order
        builder = RecordBuilder()
        offsets: dict[int, list[tuple[int, int]]] = {}
        for message in self._pending:
            offsets.setdefault(message.channel_id, []).append((message.log_time, builder.count))
            message.write(builder)
        data = builder.end()
        times = [m.log_time for m in self._pending]
        self._pending = []
        packed = compress(data, self._compression)
        chunk = Chunk(
            compression=self._compression,
            data=packed,
            message_start_time=min(times),
            message_end_time=max(times),
            uncompressed_crc=crc32(data),
            uncompressed_size=len(data),
        )
        chunk_offset, chunk_length = self._write(chunk)
        header = ChunkHeader.of(chunk)
        indexes = [MessageIndex(channel_id=c, records=r) for c, r in offsets.items()]
        self._indexed(chunk_offset, chunk_length, header, [(i, _encoded(i)) for i in indexes])

    def _indexed(
        self,
        chunk_offset: int,
        chunk_length: int,
        header: ChunkHeader,
        indexes: list[tuple[MessageIndex, bytes]],
    ) -> None:
        """Writes a chunk's message index records (after the chunk) and indexes the chunk."""
        index_offsets = {}
        index_start = self._stream.tell()
        for index, raw in indexes:
            index_offsets[index.channel_id] = self._stream.tell()
            self._stream.write(raw)
            self._counts[index.channel_id] += len(index.records)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=header.message_start_time,
                message_end_time=header.message_end_time,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=self._stream.tell() - index_start,
                compression=header.compression,
                compressed_size=header.records_length,
                uncompressed_size=header.uncompressed_size,
            )
        )
        if any(index.records for index, _ in indexes):
            self._times(header.message_start_time, header.message_end_time)

    # -- other records -----------------------------------------------------------------------

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        offset, length = self._write(Metadata(name=name, metadata=dict(metadata)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        offset, length = self._write(
            Attachment(
                create_time=create_time,
                log_time=log_time,
                name=name,
                media_type=media_type,
                data=data,
            )
        )
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    def finish(self) -> None:
        """Writes the last chunk, the data end, the summary section and the footer."""
        self.flush_chunk()
        self._write(DataEnd(data_section_crc=0))  # 0: no data section CRC, as Writer's default
        summary_start = self._stream.tell()
        builder = RecordBuilder()
        offsets = []

        def group(opcode: Opcode, records) -> None:
            start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=builder.count - start,
                )
            )

        statistics = Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels),
            channel_message_counts=dict(self._counts),
            chunk_count=len(self._chunk_indexes),
            message_count=sum(self._counts.values()),
            message_end_time=self._end_time,
            message_start_time=self._start_time or 0,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        # The footer's CRC covers the summary section and the footer up to its own CRC field.
        crc = crc32(summary)
        crc = crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc
        )
        self._stream.write(summary)
        self._write(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._stream.write(MAGIC)
