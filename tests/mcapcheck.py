"""Independent checks of an MCAP file's indexes, with mcap's record classes only."""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader


def chunks(path):
    """Every chunk record of a file, in file order, read with mcap's stream reader."""
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def check_indexes(path):
    """The summary of ``path`` is true to its data: every chunk index points at its chunk, every
    message index entry at a message record of that channel and log time inside the decompressed
    chunk, and the statistics count what a reader reads. Independent of the project's writer."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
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
            data = chunk.data
            if chunk.compression == "zstd":
                data = zstandard.ZstdDecompressor().decompress(
                    data, max_output_size=chunk.uncompressed_size
                )
            elif chunk.compression == "lz4":
                data = lz4.frame.decompress(data)
            assert chunk.uncompressed_crc in (0, zlib.crc32(data))  # 0: the writer gave none
            for channel_id, offset in index.message_index_offsets.items():
                f.seek(offset + 9)
                message_index = MessageIndex.read(ReadDataStream(f))
                assert message_index.channel_id == channel_id
                for log_time, at in message_index.records:
                    op, _, ch, _, t = struct.unpack_from("<BQHIQ", data, at)
                    assert (op, ch, t) == (Opcode.MESSAGE, channel_id, log_time)
                    counts[channel_id] += 1
        read, times = defaultdict(int), []
        f.seek(0)
        for _, channel, message in make_reader(f).iter_messages():
            read[channel.id] += 1
            times.append(message.log_time)
    stats = summary.statistics
    assert (stats.message_start_time, stats.message_end_time) == (min(times), max(times))
    assert dict(counts) == dict(read) == dict(stats.channel_message_counts)
    assert stats.message_count == sum(read.values())
    assert stats.chunk_count == len(summary.chunk_indexes) == len(chunks(path))
    with open(path, "rb") as f:  # every record, CRCs checked (chunks and the footer's summary CRC)
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0
