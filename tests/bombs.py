"""Crafted decompression bombs at their real sizes, written without holding them in memory."""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"


def record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _message_head(inflated: int) -> bytes:
    """The head of a message record that fills ``inflated`` bytes of chunk records."""
    return struct.pack("<BQHIQQ", 0x05, 22 + (inflated - 31), 1, 0, 1, 1)  # 31: its header


def _zeros(write, count: int) -> None:
    block = bytes(1 << 20)
    while count > 0:
        write(block[: min(count, len(block))])
        count -= len(block)


def zstd_chunk_mcap(path: Path, inflated: int, declared: int | None = None) -> Path:
    """An MCAP (no summary) whose one zstd chunk holds a message of ``inflated`` zero bytes (its
    frame says so), the chunk header declaring ``declared`` (default: the truth)."""
    import io

    import zstandard

    message_head = _message_head(inflated)
    packed = io.BytesIO()
    compressor = zstandard.ZstdCompressor(level=1)
    with compressor.stream_writer(packed, size=inflated, closefd=False) as writer:
        writer.write(message_head)
        _zeros(writer.write, inflated - len(message_head))
    return _chunk_mcap(path, "zstd", packed.getvalue(), inflated if declared is None else declared)


def lz4_chunk_mcap(path: Path, inflated: int, store_size: bool) -> Path:
    """The same with an lz4 chunk, its frame saying its size or not (``store_size``)."""
    import lz4.frame

    message_head = _message_head(inflated)
    compressor = lz4.frame.LZ4FrameCompressor()
    # a source size given to begin() is stored in the frame header; 0 stores none
    parts = [compressor.begin(inflated if store_size else 0), compressor.compress(message_head)]
    _zeros(lambda block: parts.append(compressor.compress(block)), inflated - len(message_head))
    parts.append(compressor.flush())
    return _chunk_mcap(path, "lz4", b"".join(parts), inflated)


def _chunk_mcap(path: Path, compression: str, records: bytes, size: int) -> Path:
    header = record(0x01, _string("") + _string("bomb"))
    schema = record(
        0x03, struct.pack("<H", 1) + _string("x") + _string("jsonschema") + _string("{}")
    )
    channel = record(
        0x04, struct.pack("<HH", 1, 1) + _string("/bomb") + _string("json") + struct.pack("<I", 0)
    )
    chunk = record(
        0x06,
        struct.pack("<QQQI", 1, 1, size, 0) + _string(compression)
        + struct.pack("<Q", len(records)) + records,
    )  # fmt: skip
    data_end = record(0x0F, struct.pack("<I", 0))
    footer = record(0x02, struct.pack("<QQI", 0, 0, 0))
    path.write_bytes(MAGIC + header + schema + channel + chunk + data_end + footer + MAGIC)
    return path


def bag_records(data: bytes):
    """``(offset, fields, data offset, data length)`` of each top-level record of a ROS 1 bag,
    read here by the format (wiki.ros.org/Bags/Format/2.0), apart from the code under test;
    ``fields`` maps each header field's name to ``(offset of its value, its size)``."""
    at = len(b"#ROSBAG V2.0\n")
    while at + 4 <= len(data):
        (header_len,) = struct.unpack_from("<I", data, at)
        fields, pos = {}, at + 4
        while pos + 4 <= min(at + 4 + header_len, len(data)):
            (n,) = struct.unpack_from("<I", data, pos)
            name = bytes(data[pos + 4 : pos + 4 + n]).partition(b"=")[0]
            fields[name] = (pos + 4 + len(name) + 1, n - len(name) - 1)
            pos += 4 + n
        if pos + 4 > len(data):
            return
        (data_len,) = struct.unpack_from("<I", data, pos)
        yield at, fields, pos + 4, data_len
        at = pos + 4 + data_len


def field(data: bytes, fields: dict, name: bytes) -> bytes:
    """The value of header field ``name`` (``fields`` as :func:`bag_records` gives them)."""
    at, size = fields[name]
    return bytes(data[at : at + size])


def fill_byte_jpeg() -> bytes:
    """A real small JPEG with one 0xFF fill byte before its SOF marker and the SOF saying
    24000x24000 (the fill byte hid the size from a header reader that did not skip it)."""
    import cv2
    import numpy as np

    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    assert ok
    data = bytearray(buf.tobytes())
    sof = next(i for i in range(2, len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xC0)
    data[sof + 5 : sof + 9] = (24000).to_bytes(2, "big") * 2
    return bytes(data[:sof] + b"\xff" + data[sof:])


def damage_jpegs(images: list[Path]) -> None:
    """Each image re-encoded as a JPEG with extraneous bytes before its EOI marker: it decodes,
    and libjpeg warns "Corrupt JPEG data" on stderr."""
    import cv2

    for path in images:
        ok, jpeg = cv2.imencode(".jpg", cv2.imread(str(path)))
        assert ok
        data = jpeg.tobytes()
        path.write_bytes(data[:-2] + b"\0\0\0" + data[-2:])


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
    records = list(bag_records(data))
    chunk = next(r for r in records if field(data, r[1], b"op") == b"\x05")
    _, _, chunk_data, chunk_len = chunk
    block = 64 << 20
    zeros = bz2.compress(bytes(block), 9)
    extra = zeros * max(1, inflated // block)
    out = bytearray(data[: chunk_data - 4])
    out += struct.pack("<I", chunk_len + len(extra))
    out += data[chunk_data : chunk_data + chunk_len] + extra
    out += data[chunk_data + chunk_len :]
    _, head, _, _ = records[0]
    assert field(data, head, b"op") == b"\x03"
    at, _ = head[b"index_pos"]  # before the chunk: where it was
    index_pos = struct.unpack("<Q", field(data, head, b"index_pos"))[0] + len(extra)
    out[at : at + 8] = struct.pack("<Q", index_pos)
    path.write_bytes(bytes(out))
    return path


def indexed_zstd_bomb(path: Path, inflated: int, summary: bool = True) -> Path:
    """An MCAP with a summary (or none) whose zstd chunk inflates to ``inflated`` bytes, and a
    channel record before it whose topic was lengthened with its record length left stale: a
    walk of the data section by record lengths stumbles before the chunk; the summary's chunk
    index, which indexed readers go by, points at it, and without one ``mcap``'s stream reader
    reads the channel by its fields and goes on to the chunk."""
    import io

    import zstandard

    packed = io.BytesIO()
    with zstandard.ZstdCompressor(level=1).stream_writer(
        packed, size=inflated, closefd=False
    ) as writer:
        writer.write(_message_head(inflated))
        _zeros(writer.write, inflated - len(_message_head(inflated)))
    records = packed.getvalue()
    header = record(0x01, _string("") + _string("bomb"))
    schema = record(
        0x03, struct.pack("<H", 1) + _string("x") + _string("jsonschema") + _string("{}")
    )
    body = struct.pack("<HH", 1, 1) + _string("/bomb") + _string("json") + struct.pack("<I", 0)
    stale = struct.pack("<HH", 1, 1) + _string("/bomb/lengthened") + _string("json")
    stale += struct.pack("<I", 0)
    channel = struct.pack("<BQ", 0x04, len(body)) + stale  # the length of the shorter topic
    chunk_at = len(MAGIC) + len(header) + len(schema) + len(channel)
    chunk = record(
        0x06,
        struct.pack("<QQQI", 1, 1, inflated, 0) + _string("zstd")
        + struct.pack("<Q", len(records)) + records,
    )  # fmt: skip
    data_end = record(0x0F, struct.pack("<I", 0))
    summary_at = chunk_at + len(chunk) + len(data_end)
    index = record(
        0x08,
        struct.pack("<QQQQ", 1, 1, chunk_at, len(chunk)) + struct.pack("<I", 0)
        + struct.pack("<Q", 0) + _string("zstd") + struct.pack("<QQ", len(records), inflated),
    )  # fmt: skip
    if not summary:
        footer = record(0x02, struct.pack("<QQI", 0, 0, 0))
        path.write_bytes(MAGIC + header + schema + channel + chunk + data_end + footer + MAGIC)
        return path
    footer = record(0x02, struct.pack("<QQI", summary_at, 0, 0))
    path.write_bytes(
        MAGIC + header + schema + channel + chunk + data_end + schema + index + footer + MAGIC
    )
    return path


def without_summary(path: Path) -> Path:
    """``path`` (an MCAP) rewritten in place up to its DataEnd record, then a footer that says
    there is no summary: what a recorder that was killed before its summary leaves, whole."""
    from akfs_log.converters.containers.mcap_records import data_records

    with open(path, "rb") as f:
        *_, (_, offset, length) = data_records(f)  # the last: DataEnd
        f.seek(0)
        data = f.read(offset + length)
    path.write_bytes(data + record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC)
    return path


def image_rows_mcap(path: Path, frames, step: int, height: int = 4096, summary=True) -> Path:
    """A robot's rosbag2 MCAP (roswriters), zstd-chunked by mcap's writer, whose first colour
    image is a legal rgb8 image of 4096 x ``height`` pixels and ``step`` bytes a row, all zero:
    ``height * step`` bytes of rows that compress to next to nothing (``summary`` False: its
    summary cut off, so that it is read as a stream)."""
    import tempfile

    import numpy as np
    import roswriters as rw
    from helpers import rewrite_topic
    from rosbags.typesys import Stores

    msgs = rw._Msgs(Stores.ROS2_HUMBLE)

    def huge(i: int, data: bytes) -> bytes:
        if i:
            return data
        header = msgs.ts.deserialize_cdr(data, "sensor_msgs/msg/Image").header
        image = msgs.Image(
            header=header,
            height=height,
            width=4096,
            encoding="rgb8",
            is_bigendian=0,
            step=step,
            data=np.zeros(height * step, np.uint8),
        )
        return msgs.serialize(image)  # fmt: skip

    with tempfile.TemporaryDirectory() as tmp:
        bag = rw.write_rosbag2(Path(tmp) / "bag", frames)
        (storage,) = bag.glob("*.mcap")
        rewrite_topic(storage, path, "/camera/color/image_raw", huge)
    return path if summary else without_summary(path)


def vp9_log(path: Path, source: Path, declared: tuple[int, int] | None = None) -> Path:
    """``source`` (a Foxglove SDK log of H.264 colour, ``/cam/color/video``) with its video
    re-encoded as VP9 by libvpx (a keyframe every 15 frames), the first keyframe declaring
    ``declared`` (width, height) in its frame header where given."""
    from fractions import Fraction

    import av
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
    from helpers import rewrite_topic

    decoder = av.CodecContext.create("h264", "r")
    encoder: list = []

    def as_vp9(index: int, data: bytes) -> bytes:
        msg = CompressedVideo()
        msg.ParseFromString(data)
        (frame,) = decoder.decode(av.Packet(msg.data))
        if not encoder:
            ctx = av.CodecContext.create("libvpx-vp9", "w")
            ctx.width, ctx.height = frame.width, frame.height
            ctx.pix_fmt, ctx.time_base = "yuv420p", Fraction(1, 30)
            ctx.options = {"g": "15", "lag-in-frames": "0", "deadline": "realtime"}
            encoder.append(ctx)
        frame.pts = index
        (packet,) = encoder[0].encode(frame.reformat(format="yuv420p"))
        payload = bytes(packet)
        if index == 0 and declared is not None:
            payload = vp9_frame_size(payload, *declared)
        msg.data, msg.format = payload, "vp9"
        return msg.SerializeToString()

    return rewrite_topic(source, path, "/cam/color/video", as_vp9)


def vp9_frame_size(packet: bytes, width: int, height: int) -> bytes:
    """A profile 0 VP9 key frame with its frame size fields (VP9 bitstream spec 6.2: bits
    36-67, after the marker, profile and flags, the sync code and a non-RGB colour config)
    rewritten."""
    bits = format(int.from_bytes(packet, "big"), f"0{8 * len(packet)}b")
    assert bits[:2] == "10" and bits[8:32] == format(0x498342, "024b")
    bits = bits[:36] + format(width - 1, "016b") + format(height - 1, "016b") + bits[68:]
    return int(bits, 2).to_bytes(len(packet), "big")
