"""Logs shaped as camera drivers record them (``akfs-log synth --layout``): realsense2_camera
through image_transport (JPEG + compressedDepth 16UC1 / 32FC1), raw with depth from its own
camera, a YUYV usb_cam, a ROS 1 bag; processed with no topic flags, every input message kept, the
exported depth checked against the renderer's colour-view truth beside the log."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import message_hashes, run
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from akfs_log.app.specs import DRIVER_LAYOUTS
from akfs_log.synthetic import Renderer, build_scene, kinect_camera
from akfs_log.synthetic.drivers import LAYOUTS, DriverLog, write_driver_log

CASES = {
    "realsense-16UC1": ("realsense", "16UC1", False),
    "realsense-32FC1": ("realsense", "32FC1", False),
    "realsense-unaligned": ("realsense-unaligned", "16UC1", False),
    "usb-yuyv": ("usb-yuyv", "16UC1", False),
    "realsense-ros1": ("realsense", "16UC1", True),
    "realsense-raw": ("realsense-raw", "16UC1", False),
}


def write(path: Path, layout: str, depth: str = "16UC1", ros1: bool = False, **kw) -> Path:
    # the unaligned log is noise-free: its test measures the registration, not sensor noise
    # (two Kinect-like noisy views differ by ~2 cm in the median at 3-4 m by themselves)
    noise = layout != "realsense-unaligned"
    renderer = Renderer(build_scene("walking", 24), kinect_camera(160, 120), noise=noise)
    return write_driver_log(renderer, path, DriverLog(layout, depth, 90, ros1, **kw), 0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("drivers")
    out = {}
    for name, (layout, depth, ros1) in CASES.items():
        out[name] = write(root / (name + (".bag" if ros1 else ".mcap")), layout, depth, ros1)
    return out


@pytest.fixture(scope="module")
def processed(logs, tmp_path_factory):
    root = tmp_path_factory.mktemp("processed")
    out = {}
    for name, path in logs.items():
        result = run("process", path, root / f"{name}.mcap", "--quiet")
        assert result.exit_code == 0, (name, result.output)
        out[name] = root / f"{name}.mcap"
    return out


def test_the_synth_layouts_and_the_writer_agree():
    assert set(DRIVER_LAYOUTS) == set(LAYOUTS)


@pytest.mark.parametrize("name", list(CASES))
def test_process_without_topic_flags_keeps_every_input_message(logs, processed, name):
    before, after = message_hashes(logs[name]), message_hashes(processed[name])
    assert before and all(after[topic] == items for topic, items in before.items())
    assert any(t.startswith("/akfs/") for t in after)
    with open(processed[name], "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert meta["akfs"]["frames"] == "24" and meta["akfs"]["skipped"] == "0"


def truth_depth(log: Path) -> dict[str, np.ndarray]:
    """Colour stamp -> the renderer's colour-view depth (metres) kept beside the log."""
    root = log.with_name(log.name + ".truth")
    rows = [
        [line.split() for line in (root / f).read_text().splitlines() if line[0] != "#"]
        for f in ("rgb.txt", "depth.txt")
    ]
    return {
        r[0]: cv2.imread(str(root / d[1]), cv2.IMREAD_UNCHANGED) / 5000.0
        for r, d in zip(*rows, strict=True)
    }


def exported_depth(processed: Path, tmp: Path) -> dict[str, np.ndarray]:
    """Keyframe colour stamp -> exported depth (metres), from a TUM export."""
    out = tmp / "export"
    result = run("export", processed, out, "--quiet", "--format", "tum")
    assert result.exit_code == 0, result.output
    scale = json.loads((out / "camera.json").read_text())["depth_scale"]
    rgb = [ln.split() for ln in (out / "rgb.txt").read_text().splitlines() if ln[0] != "#"]
    depth = [ln.split() for ln in (out / "depth.txt").read_text().splitlines() if ln[0] != "#"]
    return {
        r[0]: cv2.imread(str(out / d[1]), cv2.IMREAD_UNCHANGED) / scale
        for r, d in zip(rgb, depth, strict=True)
    }


@pytest.mark.parametrize("name", ["realsense-16UC1", "realsense-raw", "usb-yuyv", "realsense-ros1"])
def test_exported_aligned_16_bit_depth_is_the_truth_to_the_millimetre(
    logs, processed, tmp_path, name
):
    truth, got = truth_depth(logs[name]), exported_depth(processed[name], tmp_path)
    assert len(got) >= 2
    for stamp, depth in got.items():
        expected = truth[stamp]
        np.testing.assert_array_equal(depth > 0, expected > 0)
        assert np.abs(depth - expected).max() <= 0.0005 + 1e-6  # mm rounding of the driver


def test_unaligned_depth_is_registered_into_the_colour_camera(logs, processed, tmp_path):
    name = "realsense-unaligned"
    truth, got = truth_depth(logs[name]), exported_depth(processed[name], tmp_path)
    for stamp, depth in got.items():
        expected = truth[stamp]
        assert depth.shape == expected.shape == (120, 160)  # the colour camera's, not 212x120
        valid = expected > 0
        both = valid & (depth > 0)
        coverage = both.sum() / valid.sum()
        median = float(np.median(np.abs(depth[both] - expected[both])))
        assert coverage >= 0.80, coverage
        assert median <= 0.01, median


def test_registration_matches_a_pixel_loop_written_from_depth_image_proc():
    """``Registration.register`` against register.cpp's loop, pixel by pixel."""
    from akfs_log.converters.geometry.registration import Registration
    from akfs_log.frames import CameraModel

    rng = np.random.default_rng(1)
    depth_cam = CameraModel(40, 30, 35.0, 36.0, 19.2, 14.7)
    color_cam = CameraModel(32, 24, 30.0, 30.0, 15.5, 11.5)
    T = np.eye(4)
    T[:3, 3] = (-0.05, 0.01, 0.002)
    c, s = np.cos(0.03), np.sin(0.03)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    depth = rng.uniform(0.5, 3.0, (30, 40)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0
    expected = np.zeros((24, 32), np.float64)
    for v in range(30):
        for u in range(40):
            d = float(depth[v, u])
            if not d > 0:
                continue
            p = T @ np.array([(u - 19.2) * d / 35.0, (v - 14.7) * d / 36.0, d, 1.0])
            if p[2] <= 0:
                continue
            ur, vr = int(30.0 * p[0] / p[2] + 15.5 + 0.5), int(30.0 * p[1] / p[2] + 11.5 + 0.5)
            if 0 <= ur < 32 and 0 <= vr < 24 and (expected[vr, ur] == 0 or expected[vr, ur] > p[2]):
                expected[vr, ur] = p[2]
    got = Registration(depth_cam, color_cam, T, footprint=False).register(depth)
    np.testing.assert_allclose(got, expected.astype(np.float32), rtol=1e-6)
    assert (got > 0).sum() > 300


def test_without_an_extrinsic_the_error_names_both_frames(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    log = write(tmp_path / "u.mcap", "realsense-unaligned")
    # the same log without /tf_static: the depth camera's frame is not connected
    bag = tmp_path / "bag"
    with open(log, "rb") as f, Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        reader = make_reader(f)
        summary = reader.get_summary()
        conns = {}
        for _, channel, message in reader.iter_messages():
            if channel.topic == "/tf_static":
                continue
            if channel.topic not in conns:
                typ = summary.schemas[channel.schema_id].name
                conns[channel.topic] = w.add_connection(
                    channel.topic, typ, typestore=get_typestore(Stores.ROS2_HUMBLE)
                )
            w.write(conns[channel.topic], message.log_time, message.data)
    result = run("process", next(bag.glob("*.mcap")), tmp_path / "o.mcap", "--quiet")
    assert result.exit_code == 2, result.output
    line = result.output.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert "camera_depth_optical_frame" in line or "camera_color_optical_frame" in line


def test_two_cameras_are_listed_chosen_and_noted(tmp_path):
    log = write(tmp_path / "two.mcap", "realsense-raw", cameras=("front", "rear"))
    result = run("inspect", log, "--json")
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert "note:" in result.stderr  # on stderr: the JSON stays clean
    assert [c["namespace"] for c in info["cameras"]] == ["/front/front", "/rear/rear"]
    assert all(c["aligned"] for c in info["cameras"])
    for ns in ("/front/front", "/rear/rear"):
        picked = json.loads(run("inspect", log, "--json", "--camera", ns).stdout)
        assert picked["roles"]["rgb"] == f"{ns}/color/image_raw"
        assert picked["roles"]["depth"] == f"{ns}/aligned_depth_to_color/image_raw"
        assert picked["roles"]["camera_info"] == f"{ns}/color/camera_info"
    result = run("process", log, tmp_path / "o.mcap", "--quiet")
    assert result.exit_code == 0, result.output
    assert "note:" in result.output and "using /front/front" in result.output
    assert "/rear/rear" in result.output
    result = run("process", log, tmp_path / "o2.mcap", "--quiet", "--camera", "/rear/rear")
    assert result.exit_code == 0 and "note:" not in result.output
    bad = run("inspect", log, "--camera", "/side")
    assert bad.exit_code == 2 and "no RGB-D camera /side" in bad.output
    assert "/front/front, /rear/rear" in bad.output


def test_one_camera_needs_no_note(logs, tmp_path):
    result = run("process", logs["realsense-16UC1"], tmp_path / "o.mcap", "--quiet")
    assert result.exit_code == 0 and "note:" not in result.output


def test_every_command_reads_a_processed_ros1_bag(processed, tmp_path):
    out = processed["realsense-ros1"]
    info = run("inspect", out, "--json")
    assert info.exit_code == 0, info.output
    assert json.loads(info.stdout)["frames"] == 24
    for fmt in ("tum", "nerfstudio", "colmap", "csv"):
        result = run("export", out, tmp_path / fmt, "--format", fmt, "--quiet")
        assert result.exit_code == 0, (fmt, result.output)
    result = run("view", out, "--rrd", tmp_path / "v.rrd", "--quiet")
    assert result.exit_code == 0 and (tmp_path / "v.rrd").stat().st_size > 0, result.output
    again = tmp_path / "again.mcap"
    result = run("process", out, again, "--quiet")
    assert result.exit_code == 0, result.output
    assert (
        message_hashes(again)["/camera/camera/color/image_raw/compressed"]
        == (message_hashes(out)["/camera/camera/color/image_raw/compressed"])
    )
    result = run("convert", out, tmp_path / "c.mcap", "--quiet")
    assert result.exit_code == 0, result.output
    result = run("batch", out, "--out-dir", tmp_path / "fleet", "--quiet")
    assert result.exit_code == 0, result.output
    result = run("eval", out, "--out", tmp_path / "eval", "--kfcr", "90", "--quiet")
    assert result.exit_code == 0 and (tmp_path / "eval" / "results.csv").is_file(), result.output


def test_synth_cli_writes_a_driver_log_and_its_truth(tmp_path):
    out = tmp_path / "rs.bag"
    args = ["synth", out, "--scene", "static", "--frames", "4", "--size", "64x48"]
    result = run(*args, "--layout", "realsense", "--depth-encoding", "32FC1", "--quiet")
    assert result.exit_code == 0, result.output
    assert out.is_file() and (tmp_path / "rs.bag.truth" / "groundtruth.txt").is_file()
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    depth = "/camera/camera/aligned_depth_to_color/image_raw/compressedDepth"
    assert topics[depth] == "sensor_msgs/msg/CompressedImage"
    bad = run("synth", tmp_path / "x.txt", "--layout", "realsense", "--quiet")
    assert bad.exit_code == 2 and ".mcap" in bad.output


@pytest.mark.parametrize("name", ["realsense-raw", "realsense-unaligned"])
def test_frames_read_at_the_analysis_scale_equal_the_analysis_of_full_frames(logs, name):
    """Without a JPEG, reading at the analysis width is exactly the analysis's own reduction."""
    from akfs_log.converters import open_source
    from akfs_log.selection.offline.analysis import analysis_frame

    full = [analysis_frame(f, 64) for f in open_source(logs[name])]
    source = open_source(logs[name])
    source.reduced_width = 64
    reduced = list(source)
    assert len(reduced) == len(full) == 24
    for a, b in zip(full, reduced, strict=True):
        assert a.camera == b.camera and b.camera.width == 64
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        assert vars(a.source) == vars(b.source)  # (SourceRef compares by identity)


def test_a_jpeg_is_decoded_in_the_dct_at_the_analysis_scale(logs, monkeypatch):
    from akfs_log.converters import open_source
    from akfs_log.converters.images import decode as decoders
    from akfs_log.selection.offline.analysis import analysis_frame

    calls = []
    decode = decoders.decode_color
    monkeypatch.setattr(decoders, "decode_color", lambda *a: calls.append(a[2]) or decode(*a))
    originals = list(open_source(logs["realsense-16UC1"]))
    assert all(f.source.rgb_encoded is not None for f in originals)  # the JPEG's own bytes
    assert all(f.source.depth_units is not None for f in originals)
    full = [analysis_frame(f, 64) for f in originals]
    # what pass 2 keeps of a frame: a few KB, not its encoded image or its 16-bit depth
    assert all(a.source.rgb_encoded is None and a.source.depth_units is None for a in full)
    source = open_source(logs["realsense-16UC1"])
    source.reduced_width = 64  # 160 px wide: 1/2 leaves 80 >= 64, 1/4 would leave 40
    calls.clear()
    reduced = list(source)
    assert set(calls) == {2}
    for a, b in zip(full, reduced, strict=True):
        assert a.camera == b.camera
        np.testing.assert_array_equal(a.depth, b.depth)
        mse = np.mean((a.rgb.astype(float) - b.rgb.astype(float)) ** 2)
        assert 10 * np.log10(255**2 / mse) >= 30.0  # the same picture (PSNR ~36 dB here)


def test_export_reads_the_camera_process_used(tmp_path):
    log = write(tmp_path / "two.mcap", "realsense-raw", cameras=("front", "rear"))
    out = tmp_path / "o.mcap"
    assert run("process", log, out, "--quiet", "--camera", "/rear/rear").exit_code == 0
    with open(out, "rb") as f:
        meta = next(dict(m.metadata) for m in make_reader(f).iter_metadata() if m.name == "akfs")
    assert meta["rgb_topic"] == "/rear/rear/color/image_raw"
    assert meta["camera_info_topic"] == "/rear/rear/color/camera_info"
    result = run("export", out, tmp_path / "csv", "--format", "csv", "--quiet")
    assert result.exit_code == 0 and "note:" not in result.output, result.output
    chosen = run("export", out, tmp_path / "tum", "--quiet", "--camera", "/front/front")
    assert chosen.exit_code == 0 and "note:" not in chosen.output, chosen.output


def test_the_truth_folder_never_lands_on_an_input(tmp_path):
    """The truth folder beside OUT is an output too: refused on the trajectory it renders along,
    --force or not (it was checked against no input)."""
    import akfs_log.synthetic as synthetic

    trajectory = tmp_path / "x.mcap.truth"
    source = Path(synthetic.__file__).parent / "trajectories" / "freiburg1_xyz-groundtruth.txt"
    trajectory.write_bytes(source.read_bytes())
    args = ["synth", tmp_path / "x.mcap", "--scene", "trajectory", "--trajectory", trajectory,
            "--frames", "3", "--size", "32x24", "--layout", "realsense", "--quiet",
            "--force"]  # fmt: skip
    result = run(*args)
    assert result.exit_code == 2 and "the truth folder" in result.output, result.output
    assert "is the input" in result.output
    assert trajectory.read_bytes() == source.read_bytes()
    assert not (tmp_path / "x.mcap").exists()
