"""Video-coded colour (issue 37): logs written by the Foxglove SDK (foxglove.CompressedVideo,
H.264 and H.265 from libx264/libx265 through PyAV) and rosbag2 MCAPs with
foxglove_msgs/msg/CompressedVideo and ffmpeg_image_transport's FFMPEGPacket, processed with no
topic flags. The judge of every decoded image is PyAV's own decode of the input, read here with
mcap's decoders and a fresh decoder, in order; the keyframes-only output is read back with PyAV
and with OpenCV (an independent PNG reader)."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from helpers import (
    VIDEO_FRAMES,
    h264_sps,
    message_hashes,
    rewrite_topic,
    run,
    with_video_data,
    write_video_log,
)
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from akfs_log.converters.images import video
from akfs_log.synthetic import Renderer, build_scene, kinect_camera
from akfs_log.synthetic.drivers import DriverLog, write_driver_log

LAYOUTS = ("foxglove-h264", "foxglove-h265", "ros2-h264", "ros2-ffmpeg")
VIDEO_TOPIC = {
    "foxglove-h264": "/cam/color/video",
    "foxglove-h265": "/cam/color/video",
    "ros2-h264": "/camera/camera/color/image_raw/foxglove",
    "ros2-ffmpeg": "/camera/camera/color/image_raw/ffmpeg",
}
DECODER = {"h264": "h264", "h265": "hevc", "libx264": "h264"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("video")
    return {layout: write_video_log(root / f"{layout}.mcap", layout) for layout in LAYOUTS}


def _messages(path: Path, topic: str):
    """``(log time, decoded message)`` of ``topic``, with mcap's own decoders."""
    from akfs_log.converters.roslike.ros1 import Ros1DecoderFactory  # (a ROS 1 bag's MCAP copy)

    factories = [ProtobufDecoderFactory(), Ros2DecoderFactory(), Ros1DecoderFactory()]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=factories)
        for _, _, message, decoded in reader.iter_decoded_messages(topics=[topic]):
            yield message.log_time, decoded


def _stamp(msg) -> int:
    t = msg.header.stamp if hasattr(msg, "header") else msg.timestamp
    if hasattr(t, "nanosec"):
        return t.sec * 10**9 + t.nanosec
    return t.seconds * 10**9 + t.nanos


def pyav_decode(path: Path, topic: str) -> dict[int, np.ndarray]:
    """stamp (ns) -> RGB of each frame a fresh PyAV decoder gives, fed every packet in order (the
    packets it refuses, before the first keyframe say, give nothing)."""
    decoder = None
    out: dict[int, np.ndarray] = {}
    stamps: dict[int, int] = {}
    for i, (_, msg) in enumerate(_messages(path, topic)):
        fmt = (msg.format if hasattr(msg, "format") else msg.encoding).lower()
        if decoder is None:
            decoder = av.CodecContext.create(DECODER[fmt], "r")
        packet = av.Packet(bytes(msg.data))
        packet.pts = i
        stamps[i] = _stamp(msg)
        try:
            frames = decoder.decode(packet)
        except av.error.InvalidDataError:
            continue
        for frame in frames:
            out[stamps[frame.pts]] = frame.to_ndarray(format="rgb24")
    for frame in decoder.decode(None):
        out[stamps[frame.pts]] = frame.to_ndarray(format="rgb24")
    return out


def exported_rgb(folder: Path) -> dict[int, np.ndarray]:
    out = {}
    for line in (folder / "rgb.txt").read_text().splitlines():
        if line.startswith("#"):
            continue
        stamp, name = line.split()
        image = cv2.cvtColor(cv2.imread(str(folder / name)), cv2.COLOR_BGR2RGB)
        out[round(float(stamp) * 1e6)] = image
    return out


def assert_equal_to_pyav(folder: Path, reference: dict[int, np.ndarray], tolerance: int = 1):
    by_us = {round(stamp / 1e3): rgb for stamp, rgb in reference.items()}
    exported = exported_rgb(folder)
    assert exported
    for stamp, rgb in exported.items():
        diff = np.abs(rgb.astype(int) - by_us[stamp].astype(int))
        assert diff.max() <= tolerance, (stamp, diff.max())


@pytest.mark.parametrize("layout", LAYOUTS)
def test_process_with_no_flags_keeps_every_message_and_exports_pyav_decode(logs, layout, tmp_path):
    src, out = logs[layout], tmp_path / "out.mcap"
    result = run("process", src, out, "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["frames"] == VIDEO_FRAMES and summary["skipped"] == {}
    before, after = message_hashes(src), message_hashes(out)
    for topic, hashes in before.items():
        assert after[topic] == hashes, topic
    result = run("export", out, tmp_path / "tum")
    assert result.exit_code == 0, result.output
    reference = pyav_decode(src, VIDEO_TOPIC[layout])
    assert len(reference) == VIDEO_FRAMES
    assert_equal_to_pyav(tmp_path / "tum", reference)
    assert len(exported_rgb(tmp_path / "tum")) == summary["keyframes"]


def test_a_stream_that_starts_mid_gop_skips_and_counts_the_frames_before_its_keyframe(
    logs, tmp_path
):
    src = rewrite_topic(
        logs["foxglove-h264"], tmp_path / "mid.mcap", "/cam/color/video",
        lambda i, data: None if i < 5 else data,
    )  # fmt: skip
    out = tmp_path / "out.mcap"
    result = run("process", src, out, "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    skipped = json.loads((tmp_path / "s.json").read_text())["skipped"]
    # frames 5..14 come before the keyframe at 15; their depth images have no colour then
    assert skipped[video.BEFORE_KEYFRAME] == 10
    assert skipped["depth without rgb"] == 15
    assert message_hashes(out)["/cam/color/video"] == message_hashes(src)["/cam/color/video"]
    assert run("export", out, tmp_path / "tum").exit_code == 0
    assert_equal_to_pyav(tmp_path / "tum", pyav_decode(src, "/cam/color/video"))


def _process_warning_once(src: Path, tmp_path: Path) -> tuple[str, dict, Path]:
    """``process src`` in a child (its stderr as a user sees it) with a summary: exit 0 and one
    warning line that the frames up to the next keyframe are skipped. Returns that line, the
    summary's skip counts and the output."""
    import subprocess
    import sys

    out, summary = tmp_path / "out.mcap", tmp_path / "s.json"
    done = subprocess.run(
        [sys.executable, "-m", "akfs_log", "process", str(src), str(out), "--summary",
         str(summary)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "next keyframe" in lines[0], done.stderr
    return lines[0], json.loads(summary.read_text())["skipped"], out


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_packet_is_one_warning_and_the_frames_it_breaks_are_counted(
    logs, tmp_path, damage, capfd
):
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    def change(i: int, data: bytes) -> bytes:
        if i != 20:
            return data
        msg = CompressedVideo()
        msg.ParseFromString(data)
        payload = msg.data[: len(msg.data) // 3] if damage == "truncated" else bytes(range(256))
        return with_video_data(data, b"\x00\x00\x00\x01" + payload[4:])

    src = rewrite_topic(logs["foxglove-h264"], tmp_path / "bad.mcap", "/cam/color/video", change)
    _, skipped, out = _process_warning_once(src, tmp_path)
    assert 1 <= skipped[video.DAMAGED] <= 10  # frames 20..29: the next keyframe is 30
    assert run("export", out, tmp_path / "tum").exit_code == 0
    assert_equal_to_pyav(tmp_path / "tum", pyav_decode(src, "/cam/color/video"))


@pytest.mark.parametrize("empty", ["one", "every other"])
def test_an_empty_packet_skips_to_the_next_keyframe_and_the_log_goes_on(logs, tmp_path, empty):
    """A zero-length video packet (one, or every other one from packet 21 on) is damage like
    any other, not the decoder's end of stream: one warning naming the file, topic and log time,
    the frames up to the next keyframe skipped and counted, the rest decoded as PyAV decodes
    them, exit 0. (An empty packet flushed the decoder for good: every later packet was refused
    with "End of file", and the flush at the end raised it as the log's error, exit 2.)"""

    def change(i: int, data: bytes) -> bytes:
        hit = i == 20 if empty == "one" else i >= 21 and i % 2 == 1
        return with_video_data(data, b"") if hit else data

    src = rewrite_topic(logs["foxglove-h264"], tmp_path / "empty.mcap", "/cam/color/video", change)
    said, skipped, out = _process_warning_once(src, tmp_path)
    assert str(src) in said and "/cam/color/video" in said and "log time" in said
    assert "empty packet" in said
    if empty == "one":
        assert skipped[video.DAMAGED] == 10  # frames 20..29: the next keyframe is 30
    else:  # 21..29 and 31..44 (30 is a keyframe and whole): 9 + 14
        assert skipped[video.DAMAGED] == 23
    assert run("export", out, tmp_path / "tum").exit_code == 0
    decoded = exported_rgb(tmp_path / "tum")
    assert len(decoded) > 0
    assert_equal_to_pyav(tmp_path / "tum", pyav_decode(logs["foxglove-h264"], "/cam/color/video"))


def test_a_flush_the_decoder_refuses_at_the_end_loses_its_frames_not_the_log(logs, monkeypatch):
    """The decoder's flush at the end of a stream (what it held back) refused: the log is still
    read, whatever the decoder held is counted as damaged (here nothing: one thread and no
    B-frames give every frame out at once), not raised as the log's error."""
    from akfs_log.converters import open_source

    real = video.VideoDecoder.decode

    def refusing(self, data, pts=0):
        if data is None:
            raise video.DamagedPacketError("the h264 decoder refuses it (End of file)")
        return real(self, data, pts)

    monkeypatch.setattr(video.VideoDecoder, "decode", refusing)
    source = open_source(logs["foxglove-h264"])
    frames = list(source)
    assert len(frames) == VIDEO_FRAMES and source.skipped[video.DAMAGED] == 0


def test_a_colour_size_change_mid_stream_is_said_as_one_with_its_topic_and_time(logs, tmp_path):
    """The video's second GOP (frames 15..29) encoded again by PyAV at 128x96: the error says
    the colour changes size, where and from what to what (it said depth must be registered,
    though the depth is aligned), exit 2."""
    from akfs_log.synthetic.video import VideoEncoder

    encoder = VideoEncoder("h264", 128, 96)
    smaller = {}
    for i in range(15):
        rgb = np.full((96, 128, 3), 40 + 10 * i, np.uint8)
        for data, key, n in encoder.encode(rgb) + (encoder.flush() if i == 14 else []):
            smaller[n] = (data, key)
    assert smaller[0][1] and len(smaller) == 15  # a GOP of its own: its keyframe first

    def change(i: int, data: bytes) -> bytes:
        return with_video_data(data, smaller[i - 15][0]) if 15 <= i < 30 else data

    src = rewrite_topic(
        logs["foxglove-h264"], tmp_path / "resized.mcap", "/cam/color/video", change
    )
    result = run("process", src, tmp_path / "out.mcap")
    assert result.exit_code == 2, result.output
    said = result.output.strip().splitlines()[-1]
    assert "the colour images change size here, from 160x120 to 128x96" in said, said
    assert str(src) in said and "/cam/color/video at log time" in said
    assert "(--from, --to)" in said  # what to do, in the command's own flags
    assert "must be registered" not in result.output
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_keyframes_only_colour_decodes_alone_to_the_input_decode(logs, layout, tmp_path):
    src, out = logs[layout], tmp_path / "kept.mcap"
    result = run("process", src, out, "--keyframes-only", "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert "lossless PNG" in summary["reencoded"]
    reference = pyav_decode(src, VIDEO_TOPIC[layout])
    kept = list(_messages(out, VIDEO_TOPIC[layout]))
    assert len(kept) == summary["keyframes"]
    assert sorted(_stamp(m) for _, m in kept) == sorted(summary["keyframe_timestamps_ns"])
    for _, msg in kept:
        data = bytes(msg.data)
        fresh = av.CodecContext.create("png", "r")  # a decoder that sees only this message
        (frame,) = fresh.decode(av.Packet(data))
        with_pyav = frame.to_ndarray(format="rgb24")
        with_opencv = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), 1), 4)
        for image in (with_pyav, with_opencv):
            diff = np.abs(image.astype(int) - reference[_stamp(msg)].astype(int))
            assert diff.max() <= 2
    assert run("process", out, tmp_path / "again.mcap").exit_code == 0  # readable again


def test_a_stream_that_declares_a_huge_picture_is_refused(logs, tmp_path):
    bomb = h264_sps(1875, 1875)  # 30000 x 30000

    def change(i: int, data: bytes) -> bytes:
        from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

        msg = CompressedVideo()
        msg.ParseFromString(data)
        if i % 15:
            return data
        start = msg.data.index(b"\x00\x00\x00\x01\x67")  # the keyframe's own SPS, replaced
        end = msg.data.index(b"\x00\x00\x00\x01", start + 4)
        return with_video_data(data, msg.data[:start] + bomb + msg.data[end:])

    src = rewrite_topic(logs["foxglove-h264"], tmp_path / "bomb.mcap", "/cam/color/video", change)
    result = run("process", src, tmp_path / "out.mcap")
    assert result.exit_code == 2, result.output
    assert "30000x30000" in result.output and "image limit" in result.output
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize(
    "codec, encoder", [("h264", "libx264"), ("h265", "libx265"), ("vp9", "libvpx-vp9"),
                       ("av1", "libsvtav1")],
)  # fmt: skip
def test_keyframes_are_told_by_the_bitstream_as_the_encoder_flags_them(codec, encoder):
    try:
        ctx = av.CodecContext.create(encoder, "w")
    except Exception:
        pytest.skip(f"{encoder} is not in this PyAV build")
    ctx.width, ctx.height, ctx.pix_fmt = 128, 96, "yuv420p"
    ctx.time_base = Fraction(1, 30)
    ctx.options = {"g": "7", "bf": "0"} if codec != "h265" else {
        "x265-params": "keyint=7:bframes=0:log-level=none"}  # fmt: skip
    rng = np.random.default_rng(1)
    packets = []
    for i in range(30):
        frame = av.VideoFrame.from_ndarray(
            rng.integers(0, 255, (96, 128, 3), dtype=np.uint8), format="rgb24"
        )
        frame.pts = i
        packets += ctx.encode(frame)
    packets += ctx.encode(None)
    flags = [bool(p.is_keyframe) for p in packets]
    assert sum(flags) >= 4
    assert [video.is_keyframe(codec, bytes(p)) for p in packets] == flags


def test_video_formats_by_name():
    assert video.video_format("h264") == "h264"
    assert video.video_format("libx264") == "h264"
    assert video.video_format("hevc_nvenc") == "h265"
    assert video.video_format("h265;yuv420p;bgr8;rgb8") == "h265"
    assert video.video_format("mjpeg") is None


def test_a_stream_with_b_frames_is_read_in_presentation_order(tmp_path):
    """libx264 with two B-frames: the messages come in decoding order (a B-frame after the
    P-frame it leans on), each stamped with its own presentation time, as a B-frame stream in a
    Foxglove log must be; every frame is read, paired and exported as PyAV decodes it."""
    from akfs_log.synthetic.video import write_foxglove_log
    from akfs_log.synthetic.writer import RenderedFolder

    renderer = Renderer(build_scene("walking", 30), kinect_camera(160, 120), seed=5)
    src = tmp_path / "b.mcap"
    truth = RenderedFolder(renderer, tmp_path / "truth", 0)

    class Quiet:
        def step(self, n: int = 1) -> None:
            pass

    write_foxglove_log(renderer, src, "h264", truth, Quiet(), bframes=2)
    stamps = [_stamp(m) for _, m in _messages(src, "/cam/color/video")]
    assert stamps != sorted(stamps)  # decoding order is not presentation order
    out = tmp_path / "out.mcap"
    result = run("process", src, out, "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["frames"] == 30 and summary["skipped"] == {}
    assert run("export", out, tmp_path / "tum").exit_code == 0
    assert_equal_to_pyav(tmp_path / "tum", pyav_decode(src, "/cam/color/video"))


def test_a_ros1_bag_of_foxglove_compressed_video_is_read_too(tmp_path):
    """foxglove_msgs/CompressedVideo in a ROS 1 bag (rosbags' writer): processed with no flags,
    copied whole into a ros1 MCAP, exported as PyAV decodes the copied messages."""
    renderer = Renderer(build_scene("walking", 30), kinect_camera(160, 120), seed=2)
    src = write_driver_log(renderer, tmp_path / "v.bag", DriverLog("ros2-h264", ros1=True), 0)
    out = tmp_path / "out.mcap"
    result = run("process", src, out, "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["frames"] == 30 and summary["skipped"] == {}
    topic = VIDEO_TOPIC["ros2-h264"]
    assert len(message_hashes(out)[topic]) == len(message_hashes(src)[topic]) == 30
    assert run("export", out, tmp_path / "tum").exit_code == 0
    assert_equal_to_pyav(tmp_path / "tum", pyav_decode(out, topic))


def test_packets_waiting_for_a_wanted_frame_are_held_in_bounded_memory(logs, monkeypatch):
    """export's reading holds the undecoded packets since a GOP's keyframe until a wanted frame
    of that GOP comes; one long GOP would hold a whole log. Past GOP_BYTES they are decoded as
    they come instead; the wanted frame is still PyAV's own decode."""
    from akfs_log.converters.roslike import messages as m

    monkeypatch.setattr(video, "GOP_BYTES", 4000)
    src = logs["foxglove-h264"]
    reference = pyav_decode(src, "/cam/color/video")
    packets = [(t, m.as_image("foxglove.CompressedVideo", msg)) for t, msg in
               _messages(src, "/cam/color/video")]  # fmt: skip
    wanted = {packets[13][0], packets[44][0]}  # late in their GOPs (keyframes at 0, 15, 30)
    frames = video.VideoFrames("/cam/color/video", src, lambda *_: None, wanted.__contains__)
    largest, out = max(len(p.data) for _, p in packets), {}
    for log_time, packet in packets:
        frames.add(log_time, packet)
        assert frames.gop_bytes <= video.GOP_BYTES + largest
        out.update((t, img) for _, t, img in frames.ready() if img.pixels is not None)
    frames.finish()
    out.update((t, img) for _, t, img in frames.ready(final=True) if img.pixels is not None)
    assert set(out) == wanted
    for img in out.values():
        np.testing.assert_array_equal(img.pixels, reference[img.stamp_ns])


def test_every_command_runs_on_a_video_log_and_on_its_output(logs, tmp_path):
    src, out = logs["foxglove-h264"], tmp_path / "out.mcap"
    assert run("inspect", src).exit_code == 0
    assert run("process", src, out).exit_code == 0
    for target in (src, out):
        assert run("inspect", target).exit_code == 0
        result = run("view", target, "--rrd", tmp_path / f"{target.stem}.rrd")
        assert result.exit_code == 0, result.output
    for fmt in ("tum", "nerfstudio", "colmap", "csv"):
        result = run("export", out, tmp_path / fmt, "--format", fmt)
        assert result.exit_code == 0, result.output
    assert run("process", out, tmp_path / "again.mcap").exit_code == 0
    assert (
        message_hashes(tmp_path / "again.mcap")["/cam/color/video"]
        == message_hashes(src)["/cam/color/video"]
    )
