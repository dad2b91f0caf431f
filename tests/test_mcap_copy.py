"""ChunkCopyWriter on a file written by mcap's own Writer: copied chunks, new messages (also of
the input's channels, as a message outside any chunk would be), metadata and attachments, all
read back with mcap's reader and checked record by record."""

import io

import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer
from mcapcheck import check_indexes, chunks

from akfs_log.converters.containers.mcap_records import ChunkHeader, data_records, record_at
from akfs_log.sinks.mcap_copy import ChunkCopyWriter


@pytest.fixture
def source(tmp_path):
    """Three chunks of two channels, a metadata record and an attachment, zstd."""
    path = tmp_path / "in.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=2000, compression=CompressionType.ZSTD)
        writer.start(profile="test", library="mcap")
        schema = writer.register_schema("raw", "jsonschema", b"{}")
        a = writer.register_channel("/a", "json", schema, {"k": "v"})
        b = writer.register_channel("/b", "json", schema)
        for i in range(60):
            writer.add_message(a if i % 2 else b, 1000 + 10 * i, b'{"i": %d}' % i * 8, 1000 + i)
        writer.add_metadata("info", {"robot": "r1"})
        writer.add_attachment(5, 6, "calib.yaml", "text/yaml", b"fx: 1")
        writer.finish()
    return path


def messages(path):
    with open(path, "rb") as f:
        return sorted(
            (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in make_reader(f).iter_messages()
        )


def test_copied_chunks_and_new_messages_read_back_whole(source, tmp_path):
    out = tmp_path / "out.mcap"
    with open(source, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
    input_channel = next(c.id for c in summary.channels.values() if c.topic == "/a")
    with open(source, "rb") as f_in, open(out, "wb") as f:
        writer = ChunkCopyWriter(f, "zstd")
        writer.start(
            header.profile, "akfs-log test", summary.schemas.values(), summary.channels.values()
        )
        schema = writer.register_schema("note", "jsonschema", b"{}")
        notes = writer.register_channel("/note", "json", schema)
        chunk, indexes = None, []
        for opcode, offset, length in [*data_records(f_in), (None, 0, 0)]:
            if opcode == Opcode.MESSAGE_INDEX:
                indexes.append(record_at(f_in, offset, MessageIndex, length))
                continue
            if chunk is not None:
                writer.copy_chunk_record(f_in, *chunk, indexes)
                end = chunk[2].message_end_time
                writer.add_message(notes, end, b"{}", end)
                writer.flush_chunk()
                chunk, indexes = None, []
            if opcode == Opcode.CHUNK:
                chunk = (offset, length, ChunkHeader.read(f_in, offset, length))
        writer.add_message(input_channel, 5, b"early", 5, 7)  # a channel of the input
        writer.add_metadata("info", {"robot": "r1"})
        writer.add_attachment(5, 6, "calib.yaml", "text/yaml", b"fx: 1")
        writer.finish()

    check_indexes(out)
    got = messages(out)
    assert [m for m in got if m[0] != "/note" and m[4] != b"early"] == messages(source)
    assert ("/a", 5, 5, 7, b"early") in got
    assert sum(m[0] == "/note" for m in got) == len(chunks(source)) == 3
    kept = {c.data for c in chunks(out)}
    assert all(c.data in kept for c in chunks(source))
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "test"
        assert {c.topic: dict(c.metadata) for c in reader.get_summary().channels.values()} == {
            "/a": {"k": "v"},
            "/b": {},
            "/note": {},
        }
        assert [(m.name, dict(m.metadata)) for m in reader.iter_metadata()] == [
            ("info", {"robot": "r1"})
        ]
        assert [(a.name, a.data, a.log_time) for a in reader.iter_attachments()] == [
            ("calib.yaml", b"fx: 1", 6)
        ]


def test_unknown_channels_are_refused():
    writer = ChunkCopyWriter(io.BytesIO(), "")
    writer.start("", "test")
    with pytest.raises(ValueError, match="unknown channel 3"):
        writer.add_message(3, 0, b"", 0)
    with pytest.raises(ValueError, match="unknown channel 4"):
        header = ChunkHeader(0, 0, 0, 0, "", 49, 0)
        writer.copy_chunk_record(io.BytesIO(), 0, 49, header, [(MessageIndex(4, []), b"")])


def summary_of(tmp_path, **options):
    path = tmp_path / "opts.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, **options)
        writer.start()
        channel = writer.register_channel(
            "/a", "json", writer.register_schema("s", "jsonschema", b"{}")
        )
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_chunks_are_copied_only_when_the_input_allows_it(tmp_path):
    from mcap.writer import IndexType

    from akfs_log.sinks.annotated_copy import _copyable

    default = summary_of(tmp_path)
    assert _copyable(default, "zstd", keyframes_only=False)
    assert not _copyable(default, "lz4", keyframes_only=False)
    assert not _copyable(default, "zstd", keyframes_only=True)
    assert _copyable(summary_of(tmp_path, compression=CompressionType.LZ4), "lz4", False)
    assert not _copyable(summary_of(tmp_path, use_chunking=False), "zstd", False)
    assert not _copyable(summary_of(tmp_path, repeat_channels=False), "zstd", False)
    assert not _copyable(summary_of(tmp_path, index_types=IndexType.CHUNK), "zstd", False)


@pytest.mark.parametrize(
    "kernel", ["copy_file_range", "EXDEV", "absent", "short", "short then EXDEV"]
)
def test_a_range_is_copied_whole_with_or_without_the_kernels_copy(tmp_path, monkeypatch, kernel):
    """``copy_range`` copies in the kernel where it can; where the kernel refuses (another file
    system: EXDEV) or has no copy_file_range (not Linux), it copies through a buffer. The kernel
    may copy less than asked ("short": 1000 bytes the first time, as a signal or a file system
    may make it), and refuse after it copied some: the rest is copied from where it stopped."""
    import errno
    import os

    from akfs_log.sinks.mcap_copy import copy_range

    data = os.urandom(3 << 20)
    src, dst = tmp_path / "src.bin", tmp_path / "dst.bin"
    src.write_bytes(data)
    if kernel in ("EXDEV", "short", "short then EXDEV"):
        real, calls = getattr(os, "copy_file_range", None), []

        def kernel_copy(fd_in, fd_out, count, offset_src, offset_dst):
            calls.append(count)
            if kernel == "EXDEV" or (kernel == "short then EXDEV" and len(calls) > 1):
                raise OSError(errno.EXDEV, "cross-device")
            if real is None:
                pytest.skip("no os.copy_file_range on this system")
            if len(calls) == 1:
                count = min(count, 1000)
            return real(fd_in, fd_out, count, offset_src, offset_dst)

        monkeypatch.setattr(os, "copy_file_range", kernel_copy, raising=False)
    elif kernel == "absent":
        monkeypatch.delattr(os, "copy_file_range", raising=False)
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        f_out.write(b"head")
        copy_range(f_in, 1000, len(data) - 2000, f_out)
        f_out.write(b"tail")  # at the end of the copied range
    assert dst.read_bytes() == b"head" + data[1000:-1000] + b"tail"
    if kernel == "short":  # asked for what was left each time
        assert calls == [len(data) - 2000, len(data) - 3000]


@pytest.mark.parametrize("kernel", [True, False])
def test_a_range_past_the_end_of_the_file_is_an_error(tmp_path, monkeypatch, kernel):
    """In the kernel's copy and through the buffer (no copy_file_range) alike, the error names
    the record's offset."""
    import os

    from akfs_log.sinks.mcap_copy import copy_range

    if not kernel:
        monkeypatch.delattr(os, "copy_file_range", raising=False)
    elif not hasattr(os, "copy_file_range"):
        pytest.skip("no os.copy_file_range on this system")
    src = tmp_path / "src.bin"
    src.write_bytes(b"x" * 100)
    with (
        open(src, "rb") as f_in,
        open(tmp_path / "dst.bin", "wb") as f_out,
        pytest.raises(EOFError) as raised,
    ):
        copy_range(f_in, 50, 100, f_out)
    assert str(raised.value) == "the file ends inside the record at byte 50"


def test_a_message_index_that_lies_is_refused_not_copied(tmp_path):
    """An index entry pointing at another message (one listed twice, one missing): copied as
    it was, the output's statistics disagreed with its messages (169 vs 163 in a trial)."""
    from click.testing import CliRunner

    from akfs_log.cli import main
    from akfs_log.samples import sample_path

    log = tmp_path / "in.mcap"
    assert (
        CliRunner().invoke(main, ["convert", str(sample_path()), str(log), "--quiet"]).exit_code
        == 0
    )
    data = bytearray(log.read_bytes())
    with open(log, "rb") as f:
        first = next(
            (offset, length)
            for opcode, offset, length in data_records(f)
            if opcode == Opcode.MESSAGE_INDEX
            and len(record_at(f, offset, MessageIndex, length)[0].records) >= 2
        )
    # records: uint32 byte length, then (uint64 log time, uint64 offset) pairs, after the
    # record head (9 bytes) and the channel id (2)
    at = first[0] + 9 + 2 + 4
    data[at + 16 : at + 32] = data[at : at + 16]  # entry 1 becomes entry 0: listed twice
    log.write_bytes(bytes(data))
    result = CliRunner().invoke(main, ["process", str(log), str(tmp_path / "o.mcap"), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "message indexes of the chunk" in result.output and "damaged" in result.output
    assert not (tmp_path / "o.mcap").exists()


def test_new_schemas_and_channels_are_numbered_after_the_input_s():
    """Schema ids from 1 (0 means no schema), channel ids from 0, as mcap's Writer numbers them;
    after the input's own ids where the writer copies an input."""
    from mcap.records import Channel, Schema

    writer = ChunkCopyWriter(io.BytesIO(), "")
    writer.start("", "test")
    assert [writer.register_schema("s", "jsonschema", b"{}") for _ in range(2)] == [1, 2]
    assert [writer.register_channel("/c", "json", 1) for _ in range(2)] == [0, 1]

    copy = ChunkCopyWriter(io.BytesIO(), "")
    schemas = [Schema(id=i, name="s", encoding="jsonschema", data=b"{}") for i in (2, 5)]
    channels = [
        Channel(id=i, topic="/c", message_encoding="json", schema_id=2, metadata={}) for i in (0, 7)
    ]
    copy.start("", "test", schemas, channels)
    assert copy.register_schema("s", "jsonschema", b"{}") == 6
    assert copy.register_channel("/c", "json", 6) == 8


def _statistics(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().statistics


def test_an_empty_log_has_the_summary_mcap_s_writer_gives_one(tmp_path):
    ours, theirs = tmp_path / "ours.mcap", tmp_path / "theirs.mcap"
    with open(ours, "wb") as f:
        writer = ChunkCopyWriter(f, "zstd")
        writer.start("p", "lib")
        writer.finish()
    with open(theirs, "wb") as f:
        writer = Writer(f)
        writer.start("p", "lib")
        writer.finish()
    check_indexes(ours)
    assert _statistics(ours) == _statistics(theirs)
    assert (_statistics(ours).message_start_time, _statistics(ours).message_end_time) == (0, 0)


@pytest.mark.parametrize("compression", ["", "zstd", "lz4"])
def test_new_chunks_are_written_in_the_compression_asked_for(tmp_path, compression):
    """Two chunks of new messages (one at log time 0, the statistics' start), sequence 0 unless
    given, in each compression an output may have; read back by mcap's reader."""
    out = tmp_path / "out.mcap"
    with open(out, "wb") as f:
        writer = ChunkCopyWriter(f, compression)
        writer.start("p", "lib")
        channel = writer.register_channel("/c", "json", writer.register_schema("s", "js", b"{}"))
        writer.add_message(channel, 0, b"a", 1)
        writer.add_message(channel, 20, b"b", 21, 3)
        writer.flush_chunk()
        writer.add_message(channel, 10, b"c", 11)
        writer.finish()
    check_indexes(out)
    assert [c.compression for c in chunks(out)] == [compression] * 2
    assert messages(out) == [
        ("/c", 0, 1, 0, b"a"),
        ("/c", 10, 11, 0, b"c"),
        ("/c", 20, 21, 3, b"b"),
    ]
    assert (_statistics(out).message_start_time, _statistics(out).message_end_time) == (0, 20)


def test_an_unknown_compression_is_named():
    from akfs_log.sinks.mcap_copy import compress

    with pytest.raises(ValueError, match="unknown chunk compression 'bz2'"):
        compress(b"x", "bz2")


def _copy(src, out, verified):
    from akfs_log.sinks.chunk_copy import copy_chunks

    with open(src, "rb") as f:
        summary = make_reader(f).get_summary()
    copy_chunks(src, out, summary, [], io.BytesIO(), {"k": "v"}, "cam", "world", "zstd", verified)


def _read_all(path):
    """Every chunk decompressed and checked as pass 1's reader reads them (chunk_records with
    the log's VerifiedChunks: converters/containers/mcap.py)."""
    from akfs_log.converters.containers.mcap_records import VerifiedChunks, chunk_records

    verified = VerifiedChunks()
    with open(path, "rb") as f:
        for index in make_reader(f).get_summary().chunk_indexes:
            offset = index.chunk_start_offset
            chunk_records(f, offset, ChunkHeader.read(f, offset, index.chunk_length), verified)
    return verified


def test_chunks_read_in_pass_1_are_checked_by_their_stored_bytes_not_inflated_again(
    source, tmp_path, monkeypatch
):
    """What pass 1 decompressed and CRC-checked, pass 2 checks by the CRC-32 of the stored
    bytes and the digest of the messages: the same output, without a second inflation."""
    import akfs_log.sinks.chunk_copy as chunk_copy

    verified = _read_all(source)
    _copy(source, tmp_path / "plain.mcap", None)

    def inflate(*_):
        raise AssertionError("a verified chunk was decompressed again")

    monkeypatch.setattr(chunk_copy, "chunk_messages", inflate)
    _copy(source, tmp_path / "fast.mcap", verified)
    assert (tmp_path / "fast.mcap").read_bytes() == (tmp_path / "plain.mcap").read_bytes()


def test_a_chunk_that_changed_after_pass_1_read_it_is_refused(source, tmp_path):
    from akfs_log.errors import InputError

    verified = _read_all(source)
    data = bytearray(source.read_bytes())
    with open(source, "rb") as f:
        first = next(offset for op, offset, _ in data_records(f) if op == Opcode.CHUNK)
        header = ChunkHeader.read(f, first, len(data) - first)
    data[first + header.records_at + 5] ^= 0x40  # a stored byte of the first chunk
    source.write_bytes(bytes(data))
    with pytest.raises(InputError, match="changed since it was read"):
        _copy(source, tmp_path / "out.mcap", verified)
