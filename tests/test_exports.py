"""``export --format nerfstudio|colmap|csv``, each read back by an independent reader: pycolmap for
the COLMAP model, JSON checks against nerfstudio's transforms.json layout, the csv module."""

import csv
import json

import cv2
import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from akfs_log.cli import main
from akfs_log.converters import open_source

OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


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
