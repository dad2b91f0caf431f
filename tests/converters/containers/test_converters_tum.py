"""TUM / Bonn folders: association, interpolation, presets, Bonn correction, undistortion."""

import logging
import shutil

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from akfs_log import InputError
from akfs_log.cli import main
from akfs_log.converters import open_source
from akfs_log.converters.containers.tum import PRESETS, TumSource
from akfs_log.converters.containers.tum_lists import (
    BONN_T_M_PUBLISHED,
    BONN_T_ROS,
    associate,
    bonn_marker_to_sensor,
)


@pytest.fixture(scope="module")
def synth_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("tum") / "seq"
    result = CliRunner().invoke(
        main,
        ["synth", str(root), "--scene", "slow-pan", "--frames", "6", "--size", "64x48", "--quiet"],
    )
    assert result.exit_code == 0
    return root


def copy_as(src, dst, keep_camera=False):
    shutil.copytree(src, dst)
    if not keep_camera:
        (dst / "camera.json").unlink()
    return dst


def write(path, lines):
    path.write_text("\n".join(lines) + "\n")


def test_association_takes_closest_pairs_first_and_each_stamp_once():
    ms = 1_000_000
    assert associate([0, 33 * ms, 66 * ms], [5 * ms, 30 * ms, 100 * ms], 20 * ms) == [
        (0, 0),
        (1, 1),
    ]
    assert associate([0, 10 * ms], [6 * ms], 20 * ms) == [(1, 0)]  # 4 ms beats 6 ms


def test_pose_interpolation_is_linear_and_slerp(tmp_path, synth_folder):
    root = copy_as(synth_folder, tmp_path / "seq", keep_camera=True)
    rgb = [line.split() for line in (root / "rgb.txt").read_text().splitlines()[3:]]
    t_img = float(rgb[2][0])
    angle = np.radians(50)
    q0 = np.array([0, 0, 0, 1.0])
    q1 = np.array([0, np.sin(angle / 2), 0, np.cos(angle / 2)])  # 50 deg about y
    t0, t1 = t_img - 0.03, t_img + 0.05  # a = 0.375
    write(
        root / "groundtruth.txt",
        [
            "# ground truth",
            "# file",
            "# timestamp tx ty tz qx qy qz qw",
            f"{t0 - 5:.4f} 0 0 0 0 0 0 1",
            f"{t0:.4f} 1 2 3 " + " ".join(map(str, q0)),
            f"{t1:.4f} 3 2 1 " + " ".join(map(str, q1)),
            f"{t1 + 0.05:.4f} 3 2 1 " + " ".join(map(str, q1)),
        ],
    )
    source = TumSource(root)
    frames = list(source)
    assert source.skipped["ground-truth gap"] == 2  # the images inside the 5 s hole
    frame = next(f for f in frames if f.timestamp_ns == round(t_img * 1e6) * 1000)
    from decimal import Decimal  # exact stamps: float seconds near 1.7e9 carry 0.2 us of rounding

    d_img, d0, d1 = Decimal(rgb[2][0]), Decimal(f"{t0:.4f}"), Decimal(f"{t1:.4f}")
    a = float((d_img - d0) / (d1 - d0))
    np.testing.assert_allclose(
        frame.pose[:3, 3], (1 - a) * np.array([1, 2, 3]) + a * np.array([3, 2, 1]), atol=1e-9
    )
    # SLERP by hand: rotation about y by a * 50 degrees
    c, s = np.cos(a * angle), np.sin(a * angle)
    np.testing.assert_allclose(frame.pose[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-9)
    assert source.skipped["outside ground truth"] == len(rgb) - len(frames) - 2


def test_presets_by_folder_name_and_overrides(tmp_path, synth_folder, caplog):
    fr1 = copy_as(synth_folder, tmp_path / "rgbd_dataset_freiburg1_xyz")
    with caplog.at_level(logging.WARNING):
        cam = next(iter(TumSource(fr1))).camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx(at_64x48(PRESETS["freiburg1"]))
    assert cam.distortion == PRESETS["freiburg1"][4]  # of normalised coordinates: any size
    assert "freiburg1 intrinsics are those of a 640x480 camera, scaled to the 64x48" in caplog.text
    cam = next(iter(open_source(fr1, intrinsics=(100.0, 101.0, 30.0, 20.0)))).camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (100.0, 101.0, 30.0, 20.0)
    halved = next(iter(open_source(fr1, depth_scale=10000.0)))
    full = next(iter(open_source(fr1)))
    np.testing.assert_allclose(halved.depth * 2, full.depth, rtol=1e-6)
    unknown = copy_as(synth_folder, tmp_path / "my_sequence")
    with caplog.at_level(logging.WARNING):
        cam = next(iter(TumSource(unknown))).camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (52.5, 52.5, 31.5, 23.5)  # the centre of 64x48
    assert "ROS default" in caplog.text


def at_64x48(preset):
    """A 640x480 preset's fx, fy, cx, cy for images a tenth the size: pixel centres map as
    ``u' = (u + 0.5) s - 0.5`` (cv2.resize)."""
    fx, fy, cx, cy, _ = preset
    return fx / 10, fy / 10, (cx + 0.5) / 10 - 0.5, (cy + 0.5) / 10 - 0.5


def test_a_preset_of_another_aspect_ratio_is_refused(tmp_path, synth_folder):
    """A 640x480 preset cannot describe 64x40 images (a crop, or another camera): process
    refuses, with what to do, and --intrinsics runs it."""
    fr3 = copy_as(synth_folder, tmp_path / "rgbd_dataset_freiburg3_walking")
    for sub in ("rgb", "depth"):
        for image in (fr3 / sub).iterdir():
            cv2.imwrite(str(image), cv2.imread(str(image), cv2.IMREAD_UNCHANGED)[4:44])
    result = CliRunner().invoke(main, ["inspect", str(fr3)])
    assert result.exit_code == 2
    assert result.output.startswith(f"error: {fr3}: the preset freiburg3 intrinsics are of a ")
    assert "640x480 camera and rgb/" in result.output and "is 64x40, another aspect ratio" in (
        result.output
    )
    assert "pass --intrinsics fx,fy,cx,cy or add a camera.json" in result.output
    cam = next(iter(open_source(fr3, intrinsics=(50.0, 50.0, 32.0, 20.0)))).camera
    assert (cam.width, cam.height, cam.cx) == (64, 40, 32.0)


def test_bonn_folders_get_the_marker_to_camera_correction(tmp_path, synth_folder):
    t_m = bonn_marker_to_sensor()
    rot = t_m[:3, :3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert np.abs(rot - BONN_T_M_PUBLISHED[:3, :3]).max() < 0.1  # the nearest rotation
    np.testing.assert_array_equal(t_m[:3, 3], BONN_T_M_PUBLISHED[:3, 3])
    bonn = copy_as(synth_folder, tmp_path / "rgbd_bonn_balloon")
    plain = list(open_source(bonn, bonn_correction=False))
    corrected = list(open_source(bonn))
    assert next(iter(corrected)).camera.fx == pytest.approx(PRESETS["rgbd_bonn"][0] / 10)
    for p, c in zip(plain, corrected, strict=True):
        np.testing.assert_allclose(
            c.pose, np.linalg.inv(BONN_T_ROS) @ p.pose @ BONN_T_ROS @ t_m, atol=1e-12
        )
    forced = list(open_source(copy_as(synth_folder, tmp_path / "other"), bonn_correction=True))
    np.testing.assert_allclose(forced[0].pose, corrected[0].pose, atol=1e-12)


def test_undistort_uses_the_published_coefficients(tmp_path, synth_folder):
    fr1 = copy_as(synth_folder, tmp_path / "rgbd_dataset_freiburg1_desk")
    raw = next(iter(open_source(fr1)))
    und = next(iter(open_source(fr1, undistort=True)))
    assert und.camera.distortion is None
    fx, fy, cx, cy = at_64x48(PRESETS["freiburg1"])
    dist = PRESETS["freiburg1"][4]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    expected = cv2.undistort(raw.rgb, K, np.array(dist))
    diff = np.abs(und.rgb.astype(int) - expected.astype(int))
    # cv2.undistort interpolates with 1/32-pixel fixed-point maps, the converter with float maps
    assert diff.mean() < 0.5 and diff.max() <= 4
    assert not np.array_equal(und.rgb, raw.rgb)
    with pytest.raises(InputError, match="distortion"):
        next(iter(open_source(synth_folder, undistort=True)))  # camera.json has none


@pytest.mark.parametrize("bad", ["../outside.png", "/etc/passwd"])
def test_paths_leaving_the_folder_are_refused(tmp_path, synth_folder, bad):
    root = copy_as(synth_folder, tmp_path / "seq", keep_camera=True)
    lines = (root / "rgb.txt").read_text().splitlines()
    stamp = lines[3].split()[0]
    lines[3] = f"{stamp} {bad}"
    write(root / "rgb.txt", lines)
    with pytest.raises(InputError, match="leaves the dataset folder"):
        list(TumSource(root))


def test_associations_file_and_crlf_comments_are_read(tmp_path, synth_folder):
    root = copy_as(synth_folder, tmp_path / "seq", keep_camera=True)
    rgb = (root / "rgb.txt").read_text().splitlines()[3:]
    depth = (root / "depth.txt").read_text().splitlines()[3:]
    (root / "rgb.txt").write_bytes(
        (
            "# c\r\n# c\r\n# c\r\n" + "\r\n".join("  ".join(line.split()) for line in rgb) + "\r\n"
        ).encode()
    )
    want = [f.timestamp_ns for f in TumSource(root)]
    write(root / "associations.txt", [f"{r} {d}" for r, d in zip(rgb, depth, strict=True)][:4])
    got = [f.timestamp_ns for f in TumSource(root)]
    assert got == want[:4]
