"""The MCAP reader's record parsing (``converters/containers/mcap_records.py``) on records written
by mcap's own Writer and RecordBuilder, and on chunks damaged byte by byte: what it finds and, where
the bytes lie, the error that says so."""

import dataclasses
import io
import struct
import zlib

import pytest
import zstandard
from bombs import record
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Message, MessageIndex
from mcap.writer import CompressionType, Writer
from mcapcheck import chunks

from akfs_log.converters.containers.mcap_records import (
    MAGIC,
    ChunkHeader,
    chunk_messages,
    chunk_records,
    crc32,
    data_records,
    declared_data_crc,
    inflated_size,
    message_index_at,
)


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD, "lz4"])
def test_the_header_of_a_chunk_is_the_one_read_from_its_bytes(tmp_path, compression):
    """``ChunkHeader.of`` (what the copy writer indexes a chunk by) is what ``ChunkHeader.read``
    finds in the record mcap's Writer wrote, field by field."""
    if compression == "lz4":
        compression = CompressionType.LZ4
    path = tmp_path / "c.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=200, compression=compression)
        writer.start()
        channel = writer.register_channel("/a", "json", writer.register_schema("s", "js", b"{}"))
        for i in range(20):
            writer.add_message(channel, 10 + i, b"x" * (5 + i), 10 + i)
        writer.finish()
    with open(path, "rb") as f:
        read = [
            ChunkHeader.read(f, offset, length)
            for opcode, offset, length in data_records(f)
            if opcode == Opcode.CHUNK
        ]
    written = [ChunkHeader.of(chunk) for chunk in chunks(path)]
    assert len(written) > 2 and written == read
    assert all(h.uncompressed_crc != 0 for h in read)  # mcap's Writer gives every chunk a CRC


def _message(channel_id: int, log_time: int, data: bytes) -> bytes:
    builder = RecordBuilder()
    Message(channel_id=channel_id, sequence=1, log_time=log_time, publish_time=log_time,
            data=data).write(builder)  # fmt: skip
    return builder.end()


HOW = ["raw", "crc", "zstd", "lz4"]


def _chunk(records: bytes, how: str) -> tuple[io.BytesIO, ChunkHeader]:
    """A chunk's records as a stream and header: "raw" (no compression, no CRC: read where
    they lie), "crc" (no compression, a CRC: read whole and checked), "zstd" or "lz4"."""
    import lz4.frame

    crc = zlib.crc32(records) if how != "raw" else 0
    compress = {"zstd": zstandard.compress, "lz4": lz4.frame.compress}.get(how, bytes)
    data = compress(records)
    compression = how if how in ("zstd", "lz4") else ""
    return io.BytesIO(data), ChunkHeader(0, 0, len(records), crc, compression, 0, len(data))


@pytest.mark.parametrize("how", HOW)
def test_chunk_messages_finds_each_message_s_channel_and_offset(how):
    first, second = _message(40000, 1, b"abc"), _message(3, 2, b"")  # a channel id past 2^15
    other = struct.pack("<BQ", 0x7F, 4) + b"\0" * 4  # a record of an opcode it does not know
    stream, header = _chunk(first + other + second, how)
    assert chunk_messages(stream, 0, header) == [
        (40000, 0),
        (3, len(first) + len(other)),
    ]


@pytest.mark.parametrize("how", HOW)
@pytest.mark.parametrize(
    ("tail", "error"),
    [
        (b"\x05\0\0\0", "ends inside a record"),  # 4 bytes: not even a record header
        (struct.pack("<BQ", Opcode.MESSAGE, 3) + b"\0\0", "runs past its end"),  # by 1 byte
        (struct.pack("<BQ", Opcode.MESSAGE, 2**64 - 1), "runs past its end"),
        (struct.pack("<BQ", Opcode.MESSAGE, 1) + b"\0", "is cut short"),  # no room for a channel
    ],
)
def test_a_chunk_whose_records_lie_says_where(how, tail, error):
    """After a whole message, a record that is cut short or claims to run past the chunk: the
    error names the chunk and what is wrong, whether the chunk is read where it lies or
    inflated first."""
    stream, header = _chunk(_message(1, 1, b"ok") + tail, how)
    with pytest.raises(ValueError, match=f"chunk at byte 0 {error}"):
        chunk_messages(stream, 0, header)


def test_a_zstd_chunk_without_a_declared_size_inflates_to_its_header_s():
    """A zstd frame need not say its content size (a streaming compressor's does not): the
    chunk header's uncompressed size bounds it."""
    records = _message(1, 1, b"data" * 100)
    frame = zstandard.ZstdCompressor(write_content_size=False).compress(records)
    assert zstandard.frame_content_size(frame) == -1
    header = ChunkHeader(0, 0, len(records), zlib.crc32(records), "zstd", 0, len(frame))
    assert chunk_records(io.BytesIO(frame), 0, header) == records


def test_a_chunk_of_an_unknown_compression_is_named():
    stream, header = _chunk(_message(1, 1, b"ok"), "crc")
    with pytest.raises(ValueError, match="chunk at byte 0: unknown compression 'bz2'"):
        chunk_records(stream, 0, dataclasses.replace(header, compression="bz2"))


class Counting(io.BytesIO):
    """A stream that counts the bytes read from it."""

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self.read_bytes = 0

    def read(self, size=-1):
        data = super().read(size)
        self.read_bytes += len(data)
        return data


def test_a_chunk_read_where_it_lies_reads_its_record_heads_only():
    """An uncompressed chunk without a CRC is walked in the file, record head by record head:
    a few bytes a message, not the rest of the file each time."""
    records = b"".join(_message(1, t, b"x" * 1000) for t in range(50))
    header = ChunkHeader(0, 0, len(records), 0, "", 0, len(records))
    stream = Counting(records + b"\0" * (1 << 20))  # the rest of a file after the chunk
    assert len(chunk_messages(stream, 0, header)) == 50
    assert stream.read_bytes <= 50 * 11


def test_a_chunk_with_a_crc_is_checked_and_one_compressed_is_inflated_even_without():
    records = _message(1, 1, b"data") + _message(2, 2, b"more")
    damaged = records[:-1] + b"?"  # a byte of the last message's data
    header = ChunkHeader(0, 0, len(records), zlib.crc32(records), "", 0, len(records))
    with pytest.raises(ValueError, match="chunk CRC mismatch"):
        chunk_messages(io.BytesIO(damaged), 0, header)
    frame = zstandard.compress(records)
    header = ChunkHeader(0, 0, len(records), 0, "zstd", 0, len(frame))
    assert chunk_messages(io.BytesIO(frame), 0, header) == [(1, 0), (2, len(records) // 2)]


@pytest.mark.parametrize("size", [0, 1, 15, 16, 63, 64, 65, 4095, 1 << 20, (4 << 20) + 7])
def test_the_chunk_crc_is_zlib_s_at_every_length_and_split(size):
    """The CRC-32 that checks chunks and writes the copy's (zlib-ng's) is zlib's: what mcap's
    writers put in a file, at lengths around its SIMD folding widths and on unaligned views, in
    one call and fed in pieces."""
    import numpy as np

    data = np.random.default_rng(size).integers(0, 256, size + 3, dtype=np.uint8).tobytes()
    view = memoryview(data)[3:]  # an unaligned start
    assert crc32(view) == zlib.crc32(view)
    assert crc32(view, 0x12345678) == zlib.crc32(view, 0x12345678)
    cut = size // 3
    assert crc32(view[cut:], crc32(view[:cut])) == zlib.crc32(view)


def _data_end_and_footer(crc: int, *, opcode: int = Opcode.DATA_END, length: int = 4) -> bytes:
    """The end of an MCAP: a DataEnd record (or what stands in its place), the footer pointing
    just after it as the summary's start, the magic."""
    data_end = struct.pack("<BQI", opcode, length, crc)
    summary_start = len(MAGIC) + len(data_end)
    footer = struct.pack("<BQQQI", Opcode.FOOTER, 20, summary_start, 0, 0)
    return MAGIC + data_end + footer + MAGIC


def test_the_declared_data_crc_is_read_off_the_data_end_the_footer_points_after():
    """The DataEnd record ends where the summary starts (here an empty summary: the footer's
    place); anything else there, or a footer pointing past itself, is no declared CRC."""
    assert declared_data_crc(io.BytesIO(_data_end_and_footer(0xDEADBEEF))) == 0xDEADBEEF
    for lie in (
        {"opcode": 0x7F},  # not a DataEnd record where the summary starts
        {"length": 5},  # a DataEnd of another length
    ):
        assert declared_data_crc(io.BytesIO(_data_end_and_footer(0xDEADBEEF, **lie))) is None
    damaged = bytearray(_data_end_and_footer(0xDEADBEEF))
    damaged[-len(MAGIC) - 29] = 0x7F  # the footer's opcode
    assert declared_data_crc(io.BytesIO(bytes(damaged))) is None
    for summary_start in (10**6, 2**64 - 1):  # past the end of the file: nothing there
        damaged = bytearray(_data_end_and_footer(0xDEADBEEF))
        damaged[-len(MAGIC) - 20 : -len(MAGIC) - 12] = struct.pack("<Q", summary_start)
        assert declared_data_crc(io.BytesIO(bytes(damaged))) is None
    assert declared_data_crc(io.BytesIO(b"\0" * 36)) is None  # too short for a footer


def test_what_a_chunk_inflates_to_is_what_its_frame_says_else_the_most_it_can_give():
    """Read off the frame's first 32 bytes, before anything is inflated: zstd and lz4 allocate
    what their frame declares whatever the chunk header says; a zstd frame that declares
    nothing stops at the header's size; lz4 then inflates what comes (at most 255x)."""
    import lz4.frame

    records = b"\0" * 100_000

    def size(compression, data, declared):
        stream = Counting(b"x" * 7 + data)  # the chunk's records at byte 7 of the record
        header = ChunkHeader(0, 0, declared, 0, compression, 7, len(data))
        got = inflated_size(stream, 0, header)
        assert stream.read_bytes <= 32
        return got

    assert size("zstd", zstandard.compress(records), 10) == 100_000
    assert size("zstd", zstandard.compress(records), 200_000) == 200_000
    quiet = zstandard.ZstdCompressor(write_content_size=False).compress(records)
    assert size("zstd", quiet, 1000) == 1000 < 255 * len(quiet)  # not lz4's bound
    assert size("lz4", lz4.frame.compress(records, store_size=True), 10) == 100_000
    quiet = lz4.frame.compress(records, store_size=False)
    assert size("lz4", quiet, 10) == 255 * len(quiet) >= 100_000
    assert size("zstd", b"not a frame" * 10, 77) == 77  # inflating it fails, and says so
    assert size("", records, 5) == 100_000  # no compression: the records as they lie


def test_a_message_index_is_read_only_within_its_chunk_s_limit():
    """The limit is its chunk index's ``message_index_length``: an index of exactly that many
    bytes is read, a longer one (or one of 2^64 bytes) refused before its bytes are read."""
    index = MessageIndex(channel_id=3, records=[(1, 0), (2, 40)])
    builder = RecordBuilder()
    index.write(builder)
    raw = builder.end()
    stream = io.BytesIO(b"pad" + raw)
    got = message_index_at(stream, 3, len(raw))
    assert (got.channel_id, got.records) == (3, [(1, 0), (2, 40)])
    with pytest.raises(EOFError, match=f"{len(raw)} bytes long, more than its chunk's 30"):
        message_index_at(stream, 3, 30)
    huge = struct.pack("<BQ", Opcode.MESSAGE_INDEX, 2**64 - 1)
    with pytest.raises(EOFError, match="more than its chunk's 100"):
        message_index_at(io.BytesIO(huge), 0, 100)
    with pytest.raises(EOFError, match="the file ends inside the message index at byte 3"):
        message_index_at(io.BytesIO(b"pad\x07\0"), 3, 100)
    with pytest.raises(EOFError, match="points at byte 0, which holds no message index"):
        message_index_at(io.BytesIO(_message(1, 1, b"")), 0, 100)


def _chunk_record(
    records: bytes, compression: str = "", records_length: int | None = None, size: int = 7
) -> bytes:
    """A chunk record (times 1 and 2, inflating to ``size`` bytes, CRC 0) whose records are
    ``records``, saying it holds ``records_length`` bytes of them (by default, as many as it
    does)."""
    name = compression.encode()
    length = len(records) if records_length is None else records_length
    body = struct.pack("<QQQII", 1, 2, size, 0, len(name)) + name + struct.pack("<Q", length)
    return record(Opcode.CHUNK, body + records)


def _uncompressed_chunk(size: int) -> bytes:
    """A chunk record of ``size`` bytes of records (zeros: no record is read here)."""
    return _chunk_record(bytes(size), size=size)


DATA_END = record(Opcode.DATA_END, struct.pack("<I", 0))  # a DataEnd of no data CRC


def test_a_chunk_may_inflate_to_the_limit_and_not_a_byte_more(monkeypatch):
    """At most the limit a chunk (AKFS_MAX_CHUNK_MIB): one of exactly the limit passes, and the
    walk goes on past it to the next, which is refused by its offset."""
    from akfs_log.converters.containers.mcap_records import check_inflation
    from akfs_log.errors import InputError

    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "0.25")
    limit = 1 << 18
    first = MAGIC + _uncompressed_chunk(limit)
    check_inflation(io.BytesIO(first + DATA_END), "ok.mcap")
    with pytest.raises(InputError) as raised:
        check_inflation(io.BytesIO(first + _uncompressed_chunk(limit + 1) + DATA_END), "x.mcap")
    assert str(raised.value) == (
        f"x.mcap: the chunk at byte {len(first)} would inflate to 0.25 MiB (at most 0.25 MiB a "
        "chunk; AKFS_MAX_CHUNK_MIB raises the limit); refusing to decompress it"
    )


def test_sizes_in_messages_are_in_mib_to_the_mib_or_to_two_figures_below_10():
    from akfs_log.converters.containers.mcap_records import _mib

    assert [_mib(n) for n in (4608 << 20, 10 << 20, 8 << 20, 1 << 18, 3 << 17)] == [
        "4608", "10", "8", "0.25", "0.38"]  # fmt: skip


@pytest.mark.parametrize(
    ("text", "limit"),
    [(None, 256 << 20), ("", 256 << 20), ("0.25", 1 << 18), ("4", 4 << 20), ("1e-6", 1)],
)
def test_the_chunk_limit_is_a_positive_number_of_mib(monkeypatch, text, limit):
    from akfs_log.converters.containers.mcap_records import max_chunk_bytes

    if text is None:
        monkeypatch.delenv("AKFS_MAX_CHUNK_MIB", raising=False)
    else:
        monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", text)
    assert max_chunk_bytes() == limit


@pytest.mark.parametrize("text", ["0", "-3", "lots", "nan"])
def test_a_chunk_limit_that_is_no_positive_number_is_refused(monkeypatch, text):
    from akfs_log.converters.containers.mcap_records import max_chunk_bytes
    from akfs_log.errors import ConfigError

    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", text)
    with pytest.raises(
        ConfigError, match=f"AKFS_MAX_CHUNK_MIB must be a number of MiB > 0, got '{text}'"
    ):
        max_chunk_bytes()


def test_the_data_section_walk_and_record_reads_say_where_the_file_ends():
    from akfs_log.converters.containers.mcap_records import record_at

    message = _message(1, 5, b"abc")
    walk = MAGIC + message + DATA_END
    assert [(op, at, n) for op, at, n in data_records(io.BytesIO(walk))] == [
        (Opcode.MESSAGE, 8, len(message)),
        (Opcode.DATA_END, 8 + len(message), 13),
    ]
    with pytest.raises(EOFError, match="runs past the end of the file"):
        list(data_records(io.BytesIO(walk[:-1])))  # the DataEnd one byte short
    with pytest.raises(EOFError, match="the record at byte 8 runs past the end of the file"):
        list(data_records(io.BytesIO(MAGIC + b"\x05" + b"\xff" * 8 + bytes(100))))  # 2^64 - 1
    with pytest.raises(EOFError, match=f"ends inside a record header at byte {8 + len(message)}"):
        list(data_records(io.BytesIO(MAGIC + message + b"\x0f\x04")))
    got, raw = record_at(io.BytesIO(b"pad" + message), 3, Message)
    assert (got.channel_id, got.log_time, got.data, raw) == (1, 5, b"abc", message)
    for cut in (b"pad\x05\x01", b"pad" + message[:-1], b"pad\x05" + b"\xff" * 8):
        with pytest.raises(EOFError, match="the file ends inside the record at byte 3"):
            record_at(io.BytesIO(cut), 3, Message)


def test_a_chunk_header_is_read_up_to_its_records_and_refused_where_its_lengths_lie():
    """``ChunkHeader.read`` of a chunk with records, and of one with none (its header ends where
    the record does); a chunk whose name or records length runs past the record is refused
    (ValueError, which the readers report as a damaged file), its offset named."""
    for records, compression in ((b"abc", "zstd"), (b"", "")):
        chunk = _chunk_record(records, compression)
        at = 9 + 32 + len(compression) + 8
        got = ChunkHeader.read(io.BytesIO(b"pad" + chunk), 3, len(chunk))
        assert got == ChunkHeader(1, 2, 7, 0, compression, at, len(records))
        assert at + len(records) == len(chunk)
    chunk = _chunk_record(b"abc", "zstd")
    for length, error in ((9 + 32 + 4 + 7, "header"), (9 + 32 + 4 + 8 + 2, "records")):
        with pytest.raises(ValueError) as raised:  # the record cut short of either
            ChunkHeader.read(io.BytesIO(b"pad" + chunk), 3, length)
        assert str(raised.value) == f"the chunk at byte 3 is shorter than its {error}"
    for lie in (4, 2**63, 2**64 - 1):  # one byte past its end, and sizes a signed read negates
        chunk = _chunk_record(b"abc", "zstd", records_length=lie)
        with pytest.raises(ValueError, match=r"^the chunk at byte 3 is shorter than its records$"):
            ChunkHeader.read(io.BytesIO(b"pad" + chunk), 3, len(chunk))


class _Watched(io.BytesIO):
    """A stream that notes each read's size and each seek to the end."""

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self.reads: list[int] = []
        self.ends = 0

    def read(self, size: int | None = -1) -> bytes:
        self.reads.append(-1 if size is None else size)
        return super().read(size)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        self.ends += whence == io.SEEK_END
        return super().seek(offset, whence)


def test_a_large_record_is_checked_against_the_file_before_it_is_read_and_a_small_one_is_not():
    """Past ``_LARGE_READ`` bytes a record's length is checked against the file's end before
    the read (a read of what a lying length says could take the machine's memory on a real
    file): one that fits is read whole, one a byte longer than the file refused with no read
    of its length. At exactly ``_LARGE_READ`` it is read at once, the stream never sought to
    its end (a buffered reader would drop its buffer for every record)."""
    from akfs_log.converters.containers.mcap_records import _LARGE_READ, record_at

    for data_length in (_LARGE_READ + 1 - 9 - 22, _LARGE_READ + 100):
        message = _message(1, 5, b"x" * (data_length))
        stream = _Watched(b"pad" + message)
        got, raw = record_at(stream, 3, Message)
        assert (got.log_time, raw, stream.ends) == (5, message, 1)
        cut = _Watched(b"pad" + message[:-1])
        with pytest.raises(EOFError, match=r"^the file ends inside the record at byte 3$"):
            record_at(cut, 3, Message)
        assert (cut.reads, cut.ends) == ([9], 1)  # its head, then no read of its length
        lie = _Watched(b"pad" + message)
        with pytest.raises(EOFError, match=r"^the file ends inside the record at byte 3$"):
            record_at(lie, 3, Message, len(message) + 1)  # a length the caller was told
        assert (lie.reads, lie.ends) == ([], 1)
    message = _message(1, 5, b"x" * (_LARGE_READ - 9 - 22))
    assert len(message) == _LARGE_READ
    stream = _Watched(b"pad" + message[:-1])
    with pytest.raises(EOFError, match=r"^the file ends inside the record at byte 3$"):
        record_at(stream, 3, Message)
    assert stream.ends == 0 and max(stream.reads) == _LARGE_READ
