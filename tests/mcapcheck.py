"""Independent checks of an MCAP file's indexes, with mcap's record classes only."""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import MAGIC_SIZE, StreamReader


def chunks(path):
    """Every chunk record of a file, in file order, read with mcap's stream reader."""
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def _inflate(chunk):
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    assert chunk.compression == "", chunk.compression
    return chunk.data


def _messages(data):
    """(offset, channel id, log time) of every message record in a chunk's records."""
    out, at = [], 0
    while at < len(data):
        op, length = struct.unpack_from("<BQ", data, at)
        if op == Opcode.MESSAGE:
            channel_id, _, log_time = struct.unpack_from("<HIQ", data, at + 9)
            out.append((at, channel_id, log_time))
        at += 9 + length
    assert at == len(data), "the records overrun their chunk"
    return out


def check_indexes(path):
    """The summary of ``path`` is true to its data, field by field. Each chunk index: its chunk
    at ``chunk_start_offset`` of ``chunk_length`` bytes, its ``compression``,
    ``compressed_size``, ``uncompressed_size`` and time range; ``message_index_offsets`` naming
    exactly the channels with messages in the chunk, each at a message index of that channel
    listing every one of them (log time, offset of a message record of that channel and time);
    ``message_index_length`` the bytes of the message indexes that follow the chunk. The
    statistics: every count (messages, per channel, schemas, channels, attachments, metadata,
    chunks) and the time range, as a reader of the records finds them. Independent of the
    project's writer."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        size = f.seek(0, 2)
        counts = defaultdict(int)
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset)
            opcode, length = struct.unpack("<BQ", f.read(9))
            assert opcode == Opcode.CHUNK and 9 + length == index.chunk_length
            chunk = Chunk.read(ReadDataStream(f))
            assert (chunk.message_start_time, chunk.message_end_time) == (
                index.message_start_time,
                index.message_end_time,
            )
            assert index.compression == chunk.compression
            assert index.compressed_size == len(chunk.data)
            data = _inflate(chunk)
            assert index.uncompressed_size == chunk.uncompressed_size == len(data)
            assert chunk.uncompressed_crc in (0, zlib.crc32(data))  # 0: the writer gave none
            inside = _messages(data)
            if inside:
                times = [t for *_, t in inside]
                assert (min(times), max(times)) == (
                    index.message_start_time,
                    index.message_end_time,
                )
            by_channel = defaultdict(list)
            for at, channel_id, log_time in inside:
                by_channel[channel_id].append((log_time, at))
            # the message indexes follow the chunk, back to back, message_index_length bytes
            start = index.chunk_start_offset + index.chunk_length
            end = start + index.message_index_length
            assert end <= size
            found, at = {}, start
            while at < end:
                f.seek(at)
                op, length = struct.unpack("<BQ", f.read(9))
                assert op == Opcode.MESSAGE_INDEX, (at, op)
                found[MessageIndex.read(ReadDataStream(f)).channel_id] = at
                at += 9 + length
            assert at == end, "message_index_length ends inside a record"
            assert found == index.message_index_offsets
            assert set(index.message_index_offsets) == set(by_channel)
            for channel_id, offset in index.message_index_offsets.items():
                f.seek(offset + 9)
                message_index = MessageIndex.read(ReadDataStream(f))
                assert message_index.channel_id == channel_id
                assert sorted(message_index.records) == sorted(by_channel[channel_id])
                counts[channel_id] += len(message_index.records)
        read, times = defaultdict(int), []
        f.seek(0)
        for _, channel, message in make_reader(f).iter_messages():
            read[channel.id] += 1
            times.append(message.log_time)
        f.seek(0)
        kinds = defaultdict(set)
        for record in StreamReader(f).records:  # every record, chunks opened
            name = type(record).__name__
            if name in ("Schema", "Channel"):
                kinds[name].add(record.id)
            elif name in ("Attachment", "Metadata"):
                kinds[name].add(len(kinds[name]))
    stats = summary.statistics
    # a log without messages: 0 and 0, as mcap's Writer leaves them
    expected_times = (min(times), max(times)) if times else (0, 0)
    assert (stats.message_start_time, stats.message_end_time) == expected_times
    assert dict(counts) == dict(read) == dict(stats.channel_message_counts)
    assert stats.message_count == sum(read.values())
    assert stats.chunk_count == len(summary.chunk_indexes) == len(chunks(path))
    assert stats.schema_count == len(kinds["Schema"]) == len(summary.schemas)
    assert stats.channel_count == len(kinds["Channel"]) == len(summary.channels)
    assert stats.attachment_count == len(kinds["Attachment"])
    assert stats.metadata_count == len(kinds["Metadata"])
    with open(path, "rb") as f:  # every record, chunk CRCs checked (the summary CRC: below)
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0
        _check_summary_offsets(f)


def _check_summary_offsets(f):
    """The footer (a record of 20 bytes before the closing magic, its summary CRC true) points at
    the summary section and at its summary offsets, which come last and name each group of
    records of one opcode in the summary by its start and length, in order (mutation testing
    found none of this read)."""
    size = f.seek(0, 2)
    footer_at = size - MAGIC_SIZE - FOOTER_SIZE
    f.seek(footer_at)
    op, length, summary_start, offsets_start, crc = struct.unpack("<BQQQI", f.read(29))
    assert (op, length) == (Opcode.FOOTER, 20)
    # summary_crc: the summary section and the footer up to this field (0: none given)
    f.seek(summary_start or footer_at)
    covered = f.read(footer_at + 25 - (summary_start or footer_at))
    assert crc in (0, zlib.crc32(covered)), "the footer's summary CRC is wrong"
    groups, offsets, at = [], [], summary_start
    while summary_start and at < footer_at:
        f.seek(at)
        op, length = struct.unpack("<BQ", f.read(9))
        if op == Opcode.SUMMARY_OFFSET:
            assert offsets or at == offsets_start, "summary_offset_start is not the first offset"
            offsets.append(struct.unpack("<BQQ", f.read(17)))
        else:
            assert not offsets, "a summary record after the summary offsets"
            if groups and groups[-1][0] == op:
                groups[-1][2] += 9 + length
            else:
                groups.append([op, at, 9 + length])
        at += 9 + length
    assert at == footer_at or not summary_start, "the summary does not end at the footer"
    # a group with no records has an offset of length 0, as mcap's own Writer writes it
    assert [tuple(g) for g in groups] == [o for o in offsets if o[2]], (groups, offsets)
    assert all(summary_start <= o[1] <= offsets_start for o in offsets if not o[2])
    assert offsets or offsets_start == 0
