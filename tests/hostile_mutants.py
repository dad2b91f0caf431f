"""The fuzzer's kinds from the second outside trial (issue 38), each a small log that a reader
must refuse in one line or read within its limits: rosbag2 storage files of any name,
file- and message-compressed rosbag2 (damaged, bombs, the wrong format), MCAP record lengths
left stale, RVL streams padded or lying, and deep, cyclic or bursting TF.

Every writer here is a third party's (rosbags' rosbag2 writer, zstandard); the mutation is
what a hostile or broken recorder would leave. Sizes stay small: the fuzzer runs with
AKFS_MAX_CHUNK_MIB at :data:`LIMIT_MIB`, so a bomb costs megabytes, not gigabytes.
"""

from __future__ import annotations

import random
import sqlite3
import struct
from pathlib import Path

import numpy as np
import roswriters as rw
import zstandard
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores

LIMIT_MIB = 16  # AKFS_MAX_CHUNK_MIB while fuzzing

STORAGE_NAMES = ["bag_0.dat", "bag_0", "bag_0.db3", "bag_0.mcap", "räum 0.mcap", ".hidden.mcap"]


def _bag(path: Path, frames, items=None, storage="mcap", mode=None) -> Path:
    """A rosbag2 of ``frames`` (plus ``items(msgs, t0)``) by rosbags' writer, ``mode`` file or
    message zstd compression."""
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    messages = rw.robot_messages(frames, msgs) + (
        items(msgs, frames[0].timestamp_ns) if items else []
    )
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    if mode:
        modes = {"file": CompressionMode.FILE, "message": CompressionMode.MESSAGE}
        writer.set_compression(modes[mode], CompressionFormat.ZSTD)
    with writer:
        rw.write_all(writer, msgs, sorted(messages, key=lambda item: item[2]))
    return path


def _storage(bag: Path) -> Path:
    (found,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    return found


def _rename_storage(bag: Path, name: str) -> Path:
    old = _storage(bag)
    new = old.rename(bag / name)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"- {old.name}", f"- {name!r}"))
    return new


def _zstd_zeros(path: Path, mib: int) -> None:
    with open(path, "wb") as f, zstandard.ZstdCompressor(level=1).stream_writer(f) as w:
        for _ in range(mib):
            w.write(bytes(1 << 20))


def _flip(path: Path, rng: random.Random, cut: bool) -> None:
    data = bytearray(path.read_bytes())
    if cut:
        del data[rng.randrange(len(data)) :]
    else:
        for k in rng.sample(range(len(data)), min(len(data), rng.randint(1, 8))):
            data[k] ^= 1 << rng.randrange(8)
    path.write_bytes(bytes(data))


def rosbag2_names(bag: Path, frames, rng: random.Random) -> str:
    """A storage file named anything (the chunk check looked only at ``*.mcap``), sometimes
    also an MCAP chunk bomb or damaged bytes under that name."""
    storage = rng.choice(["mcap", "sqlite3"])
    _bag(bag, frames, storage=storage)
    name = rng.choice(STORAGE_NAMES)
    path = _rename_storage(bag, name)
    what = rng.choice(["as is", "flipped", "cut", "chunk bomb"])
    if what == "chunk bomb":
        import bombs

        bombs.zstd_chunk_mcap(path, rng.choice([LIMIT_MIB - 4, LIMIT_MIB + 4, 4096]) << 20)
    elif what != "as is":
        _flip(path, rng, cut=what == "cut")
    return f"rosbag2 {storage} as {name!r}: {what}"


def rosbag2_compressed(bag: Path, frames, rng: random.Random) -> str:
    """A file- or message-compressed rosbag2: damaged, a zstd bomb, not zstd, or its
    metadata naming another format."""
    storage, mode = rng.choice(["mcap", "sqlite3"]), rng.choice(["file", "message"])
    if mode == "message":
        storage = "sqlite3"  # (rosbags compresses MCAP storage by file only)
    _bag(bag, frames, storage=storage, mode=mode)
    what = rng.choice(["as is", "flipped", "cut", "bomb", "not zstd", "format"])
    meta = bag / "metadata.yaml"
    if what == "format":
        other = rng.choice(["lz4", "bz2", "gzip", "''", "zstd\x00"])
        meta.write_text(
            meta.read_text().replace("compression_format: zstd", f"compression_format: {other!r}")
        )
    elif mode == "file":
        path = _storage(bag)
        if what == "bomb":
            _zstd_zeros(path, rng.choice([LIMIT_MIB // 2, LIMIT_MIB + 2]))
        elif what == "not zstd":
            path.write_bytes(rng.randbytes(rng.randint(0, 4096)))
        elif what != "as is":
            _flip(path, rng, cut=what == "cut")
    elif what != "as is":
        (db,) = bag.glob("*.db3")
        with sqlite3.connect(db) as con:
            ids = [r[0] for r in con.execute("SELECT id FROM messages")]
            target = rng.choice(ids)
            (blob,) = con.execute("SELECT data FROM messages WHERE id = ?", (target,)).fetchone()
            if what == "bomb":
                blob = zstandard.ZstdCompressor(level=1).compress(bytes((LIMIT_MIB + 1) << 20))
            elif what == "not zstd":
                blob = rng.randbytes(rng.randint(0, 256))
            else:
                data = bytearray(blob)
                if what == "cut":
                    del data[rng.randrange(len(data)) :]
                else:
                    data[rng.randrange(len(data))] ^= 0xFF
                blob = bytes(data)
            con.execute("UPDATE messages SET data = ? WHERE id = ?", (blob, target))
    return f"rosbag2 {storage} {mode}-compressed: {what}"


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """``(opcode, offset, length)`` of the MCAP's top-level records, by their headers."""
    out, at = [], 8
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        out.append((opcode, at, length))
        if opcode == 0x02:  # footer: the end
            break
        at += 9 + length
    return out


def stale_length(data: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A record's body lengthened or shortened with its length left as it was (a lengthened
    topic made the walk end before a chunk, whose check then never ran), or its length off by
    a little with the body as it was."""
    records = [r for r in _records(data) if r[0] in (0x03, 0x04, 0x06)]  # schema, channel, chunk
    opcode, at, length = rng.choice(records)
    name = {0x03: "schema", 0x04: "channel", 0x06: "chunk"}[opcode]
    out = bytearray(data)
    what = rng.choice(["longer body", "shorter body", "length off"])
    body = at + 9
    if what == "longer body":
        k = body + rng.randrange(length + 1)
        out[k:k] = rng.randbytes(rng.randint(1, 64))
    elif what == "shorter body":
        k = body + rng.randrange(max(length, 1))
        del out[k : k + rng.randint(1, 16)]
    else:
        off = rng.choice([-8, -1, 1, 8, 4096])
        struct.pack_into("<Q", out, at + 1, max(0, length + off))
    return f"mcap stale length: {name} {what}", bytes(out)


def rvl_padded(
    bag: Path, frames, rng: random.Random, what: str | None = None, pad: int | None = None
) -> str:
    """A rosbag2 whose depth is compressedDepth RVL (image_transport's encoding, from the
    oracle), one or every image padded with ``pad`` zeros or noise, its size header lying, or
    its stream cut (``what``; chosen by ``rng`` where not given)."""
    from transport_oracle import compressed_depth

    kinds = ["zero padding", "noise padding", "size lies", "cut", "every image padded"]
    what = what or rng.choice(kinds)
    size = rng.choice([(0, 0), (1, 1 << 20), (1 << 16, 1 << 16), (64, 47), (65, 48)])
    pad = pad or rng.choice([1 << 10, 1 << 20, 4 << 20])

    def payload(depth_mm: np.ndarray, first: bool) -> tuple[str, bytes]:
        fmt, data = compressed_depth(depth_mm, codec="rvl")
        if what == "every image padded" or first:
            if what in ("zero padding", "every image padded"):
                data += bytes(pad)
            elif what == "noise padding":
                data += rng.randbytes(pad)
            elif what == "size lies":
                data = data[:12] + struct.pack("<II", *size) + data[20:]
            else:
                data = data[: rng.randrange(12, len(data))]
        return fmt, data

    def items(msgs, t0):
        out = []
        for k, f in enumerate(frames):
            fmt, data = payload(np.rint(f.depth * 1000).astype(np.uint16), k == 0)
            header = msgs.header(f.timestamp_ns, rw.CAMERA)
            msg = msgs.Compressed(header=header, format=fmt, data=np.frombuffer(data, np.uint8))
            topic = "/camera/aligned_depth_to_color/image_raw/compressedDepth"
            out.append((topic, "sensor_msgs/msg/CompressedImage", f.timestamp_ns + 3_000_500, msg))
        return out

    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    messages = [m for m in rw.robot_messages(frames, msgs) if "aligned_depth" not in m[0]]
    messages += items(msgs, frames[0].timestamp_ns)
    with Ros2Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, sorted(messages, key=lambda item: item[2]))
    return f"rosbag2 RVL depth: {what}"


def deep_tf(bag: Path, frames, rng: random.Random) -> str:
    """TF that is deep (around tf2's 1000 and far past it), cyclic, or one burst of many
    transforms in either order (the walk was quadratic; 250k transforms took 112 s)."""
    what = rng.choice(["deep", "cycle", "burst", "many messages"])
    eye = np.eye(4)

    def items(msgs, t0):
        if what == "deep":
            depth = rng.choice([999, 1000, 1001, 3000])
            chain = [
                (t0, "base_link" if i == 0 else f"d{i - 1}", f"d{i}", eye) for i in range(depth)
            ]
            chain.append((t0, f"d{depth - 1}", "camera_link", rw.T_BASE_LINK))
            return [("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 500, msgs.tf(chain))]
        if what == "cycle":
            loop = [(t0, "camera_link", "base_link", eye), (t0, "base_link", "camera_link", eye)]
            return [("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 500, msgs.tf(loop))]
        if what == "burst":
            n = rng.choice([9_999, 10_000, 10_001, 30_000])
            sign = rng.choice([-1, 1])
            burst = [(t0 + sign * k * 1000, "map", "other", eye) for k in range(n)]
            return [("/tf", "tf2_msgs/msg/TFMessage", t0 - 400, msgs.tf(burst))]
        return [
            ("/tf", "tf2_msgs/msg/TFMessage", t0 - 400 + k, msgs.tf([(t0 - k, "map", "x", eye)]))
            for k in range(2000)
        ]

    _bag(bag, frames, items)
    return f"rosbag2 TF: {what}"


FOLDER_KINDS = {
    "rosbag2 names": rosbag2_names,
    "rosbag2 compressed": rosbag2_compressed,
    "rvl": rvl_padded,
    "deep tf": deep_tf,
}


VIDEO_TOPIC = "/cam/color/video"  # the Foxglove SDK layout's colour (synthetic/video.py)
VIDEO_KEYINT = 15
VIDEO_FORMATS = ["h264", "h265", "vp9", "av1", "mjpeg", ""]


def video_corpus(root: Path) -> dict[str, Path]:
    """Two small video logs (the third outside trial's kinds): the Foxglove SDK's H.264 layout
    (libx264 through PyAV) and the same re-encoded as VP9 by libvpx."""
    import bombs
    from helpers import VIDEO_FRAMES, write_video_log

    assert VIDEO_FRAMES % VIDEO_KEYINT == 0
    h264 = write_video_log(root / "h264.mcap", "foxglove-h264")
    return {"h264": h264, "vp9": bombs.vp9_log(root / "vp9.mcap", h264)}


def video_packets(videos: dict[str, Path], path: Path, rng: random.Random) -> str:
    """A video log whose packets lie: empty ones (one, every other, all), one cut short, a
    keyframe declaring another (small) picture size, the stream labelled another codec, or
    a keyframe declaring a huge picture in each codec's own header."""
    import bombs
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
    from helpers import av1_sequence_header, h264_sps, h265_sps, rewrite_topic

    codec = rng.choice(sorted(videos))
    what = rng.choice(["empty", "truncated", "size change", "mislabelled", "huge"])
    empty = rng.choice(["one", "every other", "all"])
    at = rng.randrange(40)
    key = VIDEO_KEYINT * rng.randrange(3)
    side = rng.choice([64, 16000, 30000, 65536])
    label = rng.choice([f for f in VIDEO_FORMATS if f != codec])
    huge = rng.choice(["h264", "h265", "vp9", "av1"])

    def sized(data: bytes, width: int, height: int) -> bytes:
        if codec == "vp9":
            return bombs.vp9_frame_size(data, width, height)
        start = data.index(b"\x00\x00\x00\x01\x67")  # the keyframe's own SPS, replaced
        end = data.index(b"\x00\x00\x00\x01", start + 4)
        return data[:start] + h264_sps(width // 16, height // 16) + data[end:]

    def change(i: int, data: bytes) -> bytes:
        msg = CompressedVideo()
        msg.ParseFromString(data)
        if what == "empty" and (empty == "all" or i == at or (empty == "every other" and i % 2)):
            msg.data = b""
        elif what == "truncated" and i == at:
            msg.data = msg.data[: rng.randrange(len(msg.data))]
        elif what == "size change" and i == key and i > 0:
            msg.data = sized(msg.data, 64, 48)
        elif what == "mislabelled":
            msg.format = label
        elif what == "huge" and i == key:
            if huge == codec:
                msg.data = sized(msg.data, side, side)
            else:  # the stream relabelled, its keyframe a header of that codec
                msg.format = huge
                msg.data = {
                    "h264": h264_sps(side // 16, side // 16),
                    "h265": h265_sps(side, side),
                    "vp9": b"\x82\x49\x83\x42\x00" + (side - 1).to_bytes(2, "big") * 2 + bytes(8),
                    "av1": av1_sequence_header(min(side, 65536), min(side, 65536)),
                }[huge]
        return msg.SerializeToString()  # fmt: skip

    rewrite_topic(videos[codec], path, VIDEO_TOPIC, change)
    detail = {"empty": empty, "truncated": f"packet {at}", "size change": f"at {key}",
              "mislabelled": repr(label),
              "huge": f"{huge} {side}x{side} at {key}"}[what]  # fmt: skip
    return f"video {codec}: {what} ({detail})"
