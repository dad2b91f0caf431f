"""``export --format nerfstudio|colmap|csv``, each read back by an independent reader: pycolmap for
the COLMAP model, JSON checks against nerfstudio's transforms.json layout, the csv module."""

import csv
import json

import cv2
import numpy as np
import pycolmap
import pytest
from helpers import run

from akfs_log.converters import open_source

OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def annotated(tmp_path_factory):
    """A processed 64x48 synthetic walk (30 frames, 6 keyframes) and its frames by timestamp."""
    tmp = tmp_path_factory.mktemp("exports")
    args = ("--scene", "walking", "--frames", "30", "--size", "64x48", "--seed", "7", "--quiet")
    assert run("synth", tmp / "seq", *args).exit_code == 0
    out = tmp / "out.mcap"
    assert run("process", tmp / "seq", out, "--keyframes", "6", "--quiet").exit_code == 0
    frames = {f.timestamp_ns: f for f in open_source(tmp / "seq")}
    return out, frames


def keyframes(annotated, fmt, tmp_path):
    out, frames = annotated
    result = run("export", out, tmp_path / fmt, "--format", fmt, "--quiet")
    assert result.exit_code == 0, result.output
    assert "6 keyframes" in result.output
    return tmp_path / fmt, frames


def test_colmap_model_reads_back_in_pycolmap_with_every_pose(annotated, tmp_path):
    folder, frames = keyframes(annotated, "colmap", tmp_path)
    model = pycolmap.Reconstruction()
    model.read_text(str(folder / "sparse" / "0"))
    assert len(model.images) == 6 and len(model.cameras) == 1 and len(model.points3D) == 0
    camera = next(iter(model.cameras.values()))
    some = next(iter(frames.values())).camera
    assert camera.model_name == "PINHOLE" and (camera.width, camera.height) == (64, 48)
    np.testing.assert_allclose(camera.params, [some.fx, some.fy, some.cx + 0.5, some.cy + 0.5])
    by_name = {image.name: image for image in model.images.values()}
    exported = sorted(by_name)
    assert exported == sorted(p.name for p in (folder / "images").iterdir())
    kept = list(frames.values())
    for name in exported:
        image = by_name[name]
        cam_from_world = np.vstack([image.cam_from_world().matrix(), [0, 0, 0, 1]])
        world_from_cam = np.linalg.inv(cam_from_world)
        matches = [f for f in kept if np.allclose(f.pose, world_from_cam, atol=1e-8)]
        assert len(matches) == 1, name  # each exported pose is one frame's pose of the log
        png = cv2.imread(str(folder / "images" / name), cv2.IMREAD_COLOR_RGB)
        np.testing.assert_array_equal(png, matches[0].rgb)


def test_nerfstudio_transforms_follow_its_layout_and_conventions(annotated, tmp_path):
    folder, frames = keyframes(annotated, "nerfstudio", tmp_path)
    data = json.loads((folder / "transforms.json").read_text())
    for key, kind in (("fl_x", float), ("fl_y", float), ("cx", float), ("cy", float),
                      ("w", int), ("h", int), ("camera_model", str), ("frames", list)):  # fmt: skip
        assert isinstance(data[key], kind), key
    assert data["camera_model"] == "OPENCV" and (data["w"], data["h"]) == (64, 48)
    some = next(iter(frames.values())).camera
    assert data["cx"] == pytest.approx(some.cx + 0.5) and data["fl_x"] == pytest.approx(some.fx)
    assert len(data["frames"]) == 6
    for entry in data["frames"]:
        matrix = np.array(entry["transform_matrix"])
        assert matrix.shape == (4, 4)
        np.testing.assert_allclose(matrix[3], [0, 0, 0, 1])
        np.testing.assert_allclose(matrix[:3, :3] @ matrix[:3, :3].T, np.eye(3), atol=1e-9)
        frame = frames[entry["akfs_timestamp_ns"]]
        # OpenGL camera: +y up and +z backwards, so the optical axis (+z of OpenCV) is -z
        np.testing.assert_allclose(matrix, frame.pose @ OPENGL_FROM_OPENCV, atol=1e-12)
        np.testing.assert_allclose(-matrix[:3, 2], frame.pose[:3, 2], atol=1e-12)
        rgb = cv2.imread(str(folder / entry["file_path"]), cv2.IMREAD_COLOR_RGB)
        np.testing.assert_array_equal(rgb, frame.rgb)
        depth = cv2.imread(str(folder / entry["depth_file_path"]), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        metres = depth * data["depth_unit_scale_factor"]
        np.testing.assert_allclose(metres, np.nan_to_num(frame.depth), atol=0.5e-3 + 1e-9)


def test_csv_has_one_row_per_keyframe_with_its_decision(annotated, tmp_path):
    folder, frames = keyframes(annotated, "csv", tmp_path)
    with open(folder / "keyframes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert list(rows[0]) == ["frame_index", "timestamp_ns", "reason", "error", "threshold",
                             "tx", "ty", "tz", "qx", "qy", "qz", "qw"]  # fmt: skip
    assert rows[0]["reason"] == "first" and rows[0]["frame_index"] == "0"
    assert all(r["reason"].startswith("planned") for r in rows[1:])
    assert [int(r["frame_index"]) for r in rows] == sorted(int(r["frame_index"]) for r in rows)
    for r in rows:
        frame = frames[int(r["timestamp_ns"])]
        assert int(r["frame_index"]) == frame.index
        np.testing.assert_allclose([float(r[k]) for k in ("tx", "ty", "tz")], frame.pose[:3, 3],
                                   atol=1e-8)  # fmt: skip
        assert float(r["error"]) >= 0 or r is rows[0]


def _log_in_tenths_of_a_millimetre(path, frames, far=False):
    """A D405-like ROS 2 log: 16-bit depth at 10000 units per metre, the calibration on /calib
    beside a second camera's (so that a command must be told which); ``far``: a quarter of
    each depth image at 20 m."""
    import roswriters as rw
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    items = []
    for topic, ty, log, msg in rw.robot_messages(
        frames, msgs, depth_per_metre=1000 if far else 10000, info_topic="/calib"
    ):
        items.append((topic, ty, log, msg))
        if topic == "/calib":
            items.append(("/other/camera_info", ty, log + 1, msg))
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, items)
    return path


def test_the_depth_scale_and_roles_process_was_given_travel_to_export_and_view(tmp_path):
    """``process --depth-scale 10000`` read a D405's depth right, but ``export`` read the output
    at 1000 units per metre (28.476 m for 2.848 m) and ``view`` asked for the calibration topic
    again: both now read the output as process read its input (its metadata record)."""
    import dataclasses

    from akfs_log.synthetic import render_frames

    rendered = [r.frame for r in render_frames("walking", frames=12, size=(64, 48), seed=3)]
    # (16 bits at 10000 per metre end at 6.5535 m: farther is no depth, as on a D405)
    frames = [dataclasses.replace(f, depth=np.where(f.depth < 6.5, f.depth, 0)) for f in rendered]
    log = _log_in_tenths_of_a_millimetre(tmp_path / "d405", frames)
    out = tmp_path / "out.mcap"
    asked = run("process", log, out, "--keyframes", "4", "--quiet")
    assert asked.exit_code == 2 and "/calib" in asked.output and "/other" in asked.output
    flags = ("--depth-scale", "10000", "--camera-info-topic", "/calib")
    assert run("process", log, out, "--keyframes", "4", "--quiet", *flags).exit_code == 0
    by_stamp = {f.timestamp_ns: f.depth for f in frames}
    for fmt in ("tum", "nerfstudio"):
        result = run("export", out, tmp_path / fmt, "--format", fmt, "--quiet")
        assert result.exit_code == 0, result.output
    tum = tmp_path / "tum"
    text = (tum / "associations.txt").read_text().splitlines()
    rows = [ln.split() for ln in text if not ln.startswith("#")]
    assert len(rows) == 4
    for rgb_t, _, _, depth_file in rows:
        png = cv2.imread(str(tum / depth_file), cv2.IMREAD_UNCHANGED) / 5000.0
        truth = by_stamp[round(float(rgb_t) * 1e6) * 1000]
        assert np.abs(png - truth).max() < 1e-3
    nerf = json.loads((tmp_path / "nerfstudio" / "transforms.json").read_text())
    for f in nerf["frames"]:
        png = cv2.imread(str(tmp_path / "nerfstudio" / f["depth_file_path"]), -1) / 1000.0
        assert np.abs(png - by_stamp[f["akfs_timestamp_ns"]]).max() < 1e-3
    viewed = run("view", out, "--rrd", tmp_path / "v.rrd", "--quiet")
    assert viewed.exit_code == 0, viewed.output
    # the user's own flags still win over the record
    wrong = run("export", out, tmp_path / "x", "--format", "nerfstudio", "--depth-scale", "1000")
    assert wrong.exit_code == 0, wrong.output
    f = json.loads((tmp_path / "x" / "transforms.json").read_text())["frames"][0]
    png = cv2.imread(str(tmp_path / "x" / f["depth_file_path"]), -1) / 1000.0
    truth = by_stamp[f["akfs_timestamp_ns"]]
    seen = (truth > 0) & (png > 0)
    assert np.median(png[seen] / truth[seen]) == pytest.approx(10, rel=1e-3)


def test_depth_beyond_what_tum_holds_is_counted_and_written_as_no_depth(tmp_path):
    """TUM's 16-bit depth at 5000 per metre ends at 13.107 m: farther pixels were clipped to
    13.107 m without a word; now they are 0 (no depth) and counted, nerfstudio's (65.5 m)
    keeps them."""
    import dataclasses

    from akfs_log.synthetic import render_frames

    frames = [r.frame for r in render_frames("walking", frames=8, size=(64, 48), seed=3)]
    far = []
    for f in frames:
        depth = f.depth.copy()
        depth[:24, :32] = 20.0
        far.append(dataclasses.replace(f, depth=depth))
    log = _log_in_tenths_of_a_millimetre(tmp_path / "far", far, far=True)
    out = tmp_path / "out.mcap"
    args = ("--keyframes", "3", "--quiet", "--camera-info-topic", "/calib")
    assert run("process", log, out, *args).exit_code == 0
    result = run("export", out, tmp_path / "tum", "--quiet")
    assert result.exit_code == 0
    assert "warning: 2304 depth pixels in 3 keyframes lie beyond 13.107 m" in result.output
    for png in (tmp_path / "tum" / "depth").iterdir():
        depth = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        assert (depth[:24, :32] == 0).all() and (depth[24:] > 0).any()
    result = run("export", out, tmp_path / "nerf", "--format", "nerfstudio", "--quiet")
    assert result.exit_code == 0 and "warning" not in result.output
    for png in (tmp_path / "nerf" / "depth").iterdir():
        assert (cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[:24, :32] == 20000).all()
