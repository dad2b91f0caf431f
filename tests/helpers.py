"""The builders the tests share, in one place: frames, TF, message hashes, the command line, video
logs and codec headers written from their specifications. A test module imports what it shares
from here, never from another test module."""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import Writer

from akfs_log import CameraModel, Frame
from akfs_log.cli import main


def pose_from(rotvec=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = translation
    return pose


def textured_rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    return np.kron(base, np.ones((4, 4, 1), np.uint8))[:h, :w].copy()


def make_frame(index, rgb, depth, pose, camera=None, timestamp_ns=None) -> Frame:
    h, w = depth.shape
    camera = camera or CameraModel(w, h, 0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2)
    ts = index * 33_333_333 if timestamp_ns is None else timestamp_ns
    return Frame(index, ts, rgb, depth.astype(np.float32), pose, camera)


def warp_image(src, depth, cam_key, pose_key, cam_cur, pose_cur):
    """Fresh ``(warped, mask)`` arrays of one warp (the selector keeps a Warper instead)."""
    from akfs_log.selection.warp import Warper

    warper = Warper()
    warper.warp(
        np.ascontiguousarray(src, np.float32),
        np.ascontiguousarray(depth, np.float32),
        cam_key,
        pose_key,
        cam_cur,
        pose_cur,
    )
    return warper.warped.copy(), warper.mask.copy()


def read_tf(reader, **buffer_options):
    """The whole TF of a log reader (every TF-schema topic), as the converters read it."""
    from akfs_log.converters.roslike import messages as m
    from akfs_log.converters.roslike.tf import TfBuffer, add_transforms

    tf = TfBuffer(**buffer_options)
    topics = [t.topic for t in reader.topics() if t.schema in m.TF_SCHEMAS]
    for topic, schema, log_time, msg in reader.messages(topics):
        add_transforms(tf, topic, schema, msg, f"{reader.path} {topic} at log time {log_time}")
    return tf


def default_signals() -> None:
    """A child's ``preexec_fn``: SIGINT and SIGTERM at their default dispositions, whatever the
    test run inherited (a shell's background job ignores SIGINT, and an ignored signal stays
    ignored across exec: the child would never see the Ctrl-C the test sends)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def message_hashes(path) -> dict[str, list[tuple[int, str]]]:
    """topic -> (log time, SHA-256) of every message of a log, read with the third-party reader
    of its format: mcap for an ``.mcap`` file, rosbags for a ROS 1 bag or a rosbag2 folder."""
    import hashlib
    from collections import defaultdict
    from pathlib import Path

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    out: dict[str, list[tuple[int, str]]] = defaultdict(list)
    if path.is_file() and path.suffix == ".mcap":
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                out[channel.topic].append(
                    (message.log_time, hashlib.sha256(message.data).hexdigest())
                )
        return out
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, log_time, raw in reader.messages():
            out[conn.topic].append((log_time, hashlib.sha256(bytes(raw)).hexdigest()))
    return out


FLAT_CAMERA = CameraModel(8, 6, 5.0, 5.0, 3.5, 2.5)  # 5 px at fx = 5: 1 m at 1 m away


def flat_frame(index, timestamp_ns, pose=None, valid_columns=8, depth=None) -> Frame:
    """A black plane 1 m away (nothing for an error to see) in an 8x6 view, seen from ``pose``
    (a sideways move of 0.4 m shifts it 2 of its 8 columns), with depth in its first
    ``valid_columns`` columns, or ``depth``."""
    if depth is None:
        depth = np.zeros((6, 8))
        depth[:, :valid_columns] = 1.0
    rgb = np.zeros((6, 8, 3), np.uint8)
    pose = np.eye(4) if pose is None else pose
    return make_frame(index, rgb, depth, pose, FLAT_CAMERA, timestamp_ns)


# --- the command line -----------------------------------------------------------------------
def run(*args):
    """``akfs-log ARGS`` in this process (click's runner)."""
    return CliRunner().invoke(main, [str(a) for a in args])


def digest(path):
    if path.is_dir():
        return {p.relative_to(path): digest(p) for p in sorted(path.rglob("*")) if p.is_file()}
    return hashlib.sha256(path.read_bytes()).hexdigest()


def refused(result, *pieces, code=2):
    text = result.output.strip()
    assert result.exit_code == code, text
    assert len(text.splitlines()) == 1 and text.startswith("error: "), text
    for piece in pieces:
        assert piece in text, text


# --- video logs and codec headers -----------------------------------------------------------
VIDEO_FRAMES = 45  # three GOPs of video.KEYINT 15


def write_video_log(path: Path, layout: str) -> Path:
    """A camera driver's log of ``layout`` (``synth --layout``): :data:`VIDEO_FRAMES` walking
    frames at 160x120, three GOPs."""
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.drivers import DriverLog, write_driver_log

    renderer = Renderer(build_scene("walking", VIDEO_FRAMES), kinect_camera(160, 120), seed=3)
    return write_driver_log(renderer, path, DriverLog(layout), 0)


def rewrite_topic(src: Path, dst: Path, topic: str, change) -> Path:
    """``src`` written again with mcap's writer (zstd chunks, its profile, schemas and channels
    with their metadata), ``change(index, data)`` of each message of ``topic`` (None: left
    out)."""
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out)
        writer.start(reader.get_header().profile, "test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        index = 0
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            data = message.data
            if channel.topic == topic:
                data = change(index, data)
                index += 1
                if data is None:
                    continue
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()
    return dst


def with_video_data(data: bytes, payload: bytes) -> bytes:
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    msg = CompressedVideo()
    msg.ParseFromString(data)
    msg.data = payload
    return msg.SerializeToString()


def h264_sps(width_mbs: int, height_mbs: int) -> bytes:
    """A baseline-profile H.264 SPS NAL unit declaring ``width_mbs`` x ``height_mbs``
    macroblocks (ITU-T H.264 7.3.2.1.1, written bit by bit)."""
    bits: list[str] = []

    def u(n: int, v: int) -> None:
        bits.append(format(v, f"0{n}b"))

    def ue(v: int) -> None:
        v += 1
        u(v.bit_length() - 1, 0)
        u(v.bit_length(), v)

    u(8, 66), u(8, 0), u(8, 30), ue(0), ue(0), ue(2), ue(1), u(1, 0)
    ue(width_mbs - 1), ue(height_mbs - 1), u(1, 1), u(1, 1), u(1, 0), u(1, 0), u(1, 1)
    text = "".join(bits)
    text += "0" * (-len(text) % 8)
    return b"\x00\x00\x00\x01\x67" + bytes(int(text[i : i + 8], 2) for i in range(0, len(text), 8))


class BitWriter:
    """Writes the fields of a header as its specification lists them."""

    def __init__(self) -> None:
        self.bits: list[str] = []

    def u(self, n: int, v: int) -> BitWriter:
        if n:
            self.bits.append(format(v, f"0{n}b"))
        return self

    def ue(self, v: int) -> BitWriter:
        v += 1
        return self.u(v.bit_length() - 1, 0).u(v.bit_length(), v)

    def bytes(self) -> bytes:
        text = "".join(self.bits) + "1"  # rbsp_stop_one_bit (H.26x), trailing_one_bit (AV1)
        text += "0" * (-len(text) % 8)
        return bytes(int(text[i : i + 8], 2) for i in range(0, len(text), 8))


def h265_sps(width: int, height: int, sub_layers: int = 0) -> bytes:
    """An H.265 SPS NAL unit (7.3.2.2.1) up to its picture size; ``sub_layers`` - 1 with their
    profile and level present."""
    w = BitWriter().u(4, 0).u(3, sub_layers).u(1, 1)
    w.u(2, 0).u(1, 0).u(5, 1).u(32, 0x60000000).u(4, 0b1001).u(43, 0).u(1, 0).u(8, 93)
    for _ in range(sub_layers):
        w.u(1, 1).u(1, 1)
    if sub_layers:
        w.u(2 * (8 - sub_layers), 0)
    for _ in range(sub_layers):
        w.u(88, 0).u(8, 90)
    w.ue(0).ue(1).ue(width).ue(height)
    return b"\x00\x00\x00\x01" + bytes([33 << 1, 1]) + w.bytes()


def av1_sequence_header(width: int, height: int, timing: bool = False) -> bytes:
    """A temporal delimiter and a sequence header OBU (5.5.1), with sizes fields; ``timing``:
    timing and decoder model info, two operating points with their parameters."""
    w = BitWriter().u(3, 0).u(1, 0).u(1, 0)
    w.u(1, int(timing))
    if timing:
        w.u(32, 1).u(32, 30).u(1, 1).u(1, 1)  # equal_picture_interval: uvlc 0 is one bit
        w.u(1, 1).u(5, 9).u(32, 1).u(5, 4).u(5, 4)  # decoder model info
    w.u(1, 1)  # initial_display_delay_present_flag
    points = 2 if timing else 1
    w.u(5, points - 1)
    for _ in range(points):
        w.u(12, 0).u(5, 8).u(1, 0)  # seq_level_idx 8 > 7: seq_tier
        if timing:
            w.u(1, 1).u(10, 5).u(10, 5).u(1, 0)
        w.u(1, 1).u(4, 9)
    w.u(4, 15).u(4, 15).u(16, width - 1).u(16, height - 1)
    body = w.bytes()
    return bytes([0x12, 0x00]) + bytes([0x0A, len(body)]) + body


# --- poses ----------------------------------------------------------------------------------
def rpe(estimated, truth, step):
    """RMS translation (m) and rotation (degrees) of the relative pose error over ``step``
    frames (the TUM benchmark's evaluate_rpe.py: inv(inv(Q_i) Q_j) inv(P_i) P_j)."""
    moves, turns = [], []
    for i in range(len(estimated) - step):
        j = i + step
        error = np.linalg.inv(np.linalg.inv(truth[i]) @ truth[j]) @ (
            np.linalg.inv(estimated[i]) @ estimated[j]
        )
        moves.append(np.linalg.norm(error[:3, 3]))
        cos = np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1)
        turns.append(np.degrees(np.arccos(cos)))
    return float(np.sqrt(np.mean(np.square(moves)))), float(np.sqrt(np.mean(np.square(turns))))


# --- what akfs-log wrote ------------------------------------------------------------------
def annotations(path):
    """topic -> decoded /akfs/* messages, with mcap-protobuf-support's decoder."""
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        topics = [
            "/akfs/keyframe",
            "/akfs/error",
            "/akfs/threshold",
            "/akfs/mask",
            "/akfs/keyframe_pose",
            "/akfs/plan",
            "/akfs/change_mask",
        ]
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            out[channel.topic].append((message.log_time, decoded))
    return out


def read_rrd(path):
    """entity -> column name -> list of (frame or None, value), from every chunk."""
    import rerun.chunk as rc

    out = defaultdict(lambda: defaultdict(list))
    for chunk in rc.RrdReader(str(path)).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = batch.column("frame").to_pylist() if "frame" in names else [None] * batch.num_rows
        for name in names:
            if name in ("frame", "log_time") or name.startswith("rerun."):
                continue
            for f, value in zip(frames, batch.column(name).to_pylist(), strict=True):
                out[str(chunk.entity_path)][name].append((f, value))
    return out


def series(entity_columns, column="Scalars:scalars"):
    return sorted((f, v[0]) for f, v in entity_columns[column] if v is not None)
