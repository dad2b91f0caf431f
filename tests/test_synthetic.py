"""The synthetic renderer: TUM-exact output, true geometry, the noise model, real trajectories."""

import hashlib
import json
import math
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import warp_image
from scipy.spatial.transform import Rotation, Slerp

from akfs_log import AdaptiveSelector
from akfs_log.cli import main
from akfs_log.converters.containers.tum import TumSource
from akfs_log.selection.metrics import to_gray
from akfs_log.synthetic import Renderer, Scene, kinect_camera, kinect_sigma, render_frames
from akfs_log.synthetic.scene import Geometry, look_pose
from akfs_log.synthetic.scenes import ROOM_TEXTURES


def synth(out, *args):
    result = CliRunner().invoke(main, ["synth", str(out), "--quiet", *args])
    assert result.exit_code == 0, result.output
    return out


def parse_list(path):
    lines = path.read_text().splitlines()
    assert len(lines) >= 4
    assert all(line.startswith("# ") for line in lines[:3])
    assert not any(line.startswith("#") for line in lines[3:])
    return [line.split() for line in lines[3:]]


def test_synth_writes_a_tum_folder_in_the_benchmark_formats(tmp_path):
    root = synth(tmp_path / "walk", "--scene", "walking", "--frames", "12", "--size", "64x48")
    rgb = parse_list(root / "rgb.txt")
    depth = parse_list(root / "depth.txt")
    gt = parse_list(root / "groundtruth.txt")
    assert len(rgb) == len(depth) == 12
    for rows, folder in ((rgb, "rgb"), (depth, "depth")):
        for stamp, rel in rows:
            assert len(stamp.split(".")[1]) == 6  # TUM writes microsecond stamps
            assert rel == f"{folder}/{stamp}.png"
            img = cv2.imread(str(root / rel), cv2.IMREAD_UNCHANGED)
            assert img.shape[:2] == (48, 64)
            if folder == "rgb":
                assert img.dtype == np.uint8 and img.shape == (48, 64, 3)
            else:
                assert img.dtype == np.uint16 and img.ndim == 2
                metres = img[img > 0] / 5000.0
                assert metres.min() >= 0.4 and metres.max() <= 7.0  # valid range, to the quantum
    rgb_t = np.array([float(s) for s, _ in rgb])
    depth_t = np.array([float(s) for s, _ in depth])
    offsets = np.abs(rgb_t - depth_t)
    assert np.all(offsets > 0) and np.all(offsets < 0.01)  # a few ms apart, as a real Kinect
    assert np.all(np.diff(rgb_t) > 0)
    gt_arr = np.array([[float(v) for v in row] for row in gt])
    assert gt_arr.shape[1] == 8
    assert np.median(np.diff(gt_arr[:, 0])) == pytest.approx(0.01, abs=1e-4)  # 100 Hz
    assert gt_arr[0, 0] < rgb_t[0] and gt_arr[-1, 0] > rgb_t[-1]
    assert not np.isin(np.round(rgb_t, 4), np.round(gt_arr[:, 0], 4)).all()  # its own clock
    np.testing.assert_allclose(np.linalg.norm(gt_arr[:, 4:], axis=1), 1.0, atol=1e-5)
    camera = json.loads((root / "camera.json").read_text())
    assert {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"} <= camera.keys()
    labels = (root / "truth" / "labels.csv").read_text().splitlines()
    assert labels[0].startswith("index,") and len(labels) == 13
    assert {line.split(",")[3] for line in labels[1:]} <= {
        "static",
        "slow",
        "fast",
        "dynamic",
        "lighting",
    }
    masks = sorted((root / "truth" / "masks").glob("*.png"))
    assert len(masks) == 12
    assert set(np.unique(cv2.imread(str(masks[-1]), cv2.IMREAD_UNCHANGED))) <= {0, 255}
    assert json.loads((root / "truth" / "scene.json").read_text())["scene"] == "walking"


def digest(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_gives_byte_identical_output(tmp_path):
    a = synth(
        tmp_path / "a", "--scene", "elevator", "--frames", "6", "--size", "48x36", "--seed", "7"
    )
    b = synth(
        tmp_path / "b", "--scene", "elevator", "--frames", "6", "--size", "48x36", "--seed", "7"
    )
    c = synth(
        tmp_path / "c", "--scene", "elevator", "--frames", "6", "--size", "48x36", "--seed", "8"
    )
    assert digest(a) == digest(b)
    assert digest(a) != digest(c)


def test_the_shipped_sample_regenerates_byte_for_byte(tmp_path):
    """README: `bash samples/regenerate.sh` rewrites the shipped sample byte-identical (its
    ground truth had 6 decimals where synth writes 9)."""
    import subprocess
    import sys

    samples = Path(__file__).resolve().parents[1] / "samples"
    shutil.copytree(samples, tmp_path / "samples", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    script = tmp_path / "samples" / "regenerate.sh"
    subprocess.run(["bash", str(script)], check=True, env=env, capture_output=True, timeout=300)
    assert digest(tmp_path / "samples" / "walking_160x120") == digest(samples / "walking_160x120")


def test_existing_output_needs_force_and_bad_size_is_a_usage_error(tmp_path):
    out = synth(tmp_path / "x", "--frames", "2", "--size", "16x12")
    result = CliRunner().invoke(main, ["synth", str(out), "--frames", "2", "--size", "16x12"])
    assert result.exit_code == 2 and "--force" in result.output
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "y"), "--size", "big"])
    assert result.exit_code == 2 and "WIDTHxHEIGHT" in result.output
    assert not (tmp_path / "y").exists()


@pytest.mark.parametrize(
    "scene, k, t", [("slow-pan", 0, 20), ("walking", 10, 16), ("tum-fr1-xyz", 0, 25)]
)
def test_warping_with_true_depth_and_poses_reproduces_the_frame(request, scene, k, t):
    options = {}
    if scene == "tum-fr1-xyz":
        options = {"trajectory_dir": request.getfixturevalue("shared_data") / "trajectories"}
    # 320x240: below that, nearest-pixel resampling of the textures alone costs ~0.03
    frames = list(render_frames(scene, frames=t + 1, size=(320, 240), noise=False, **options))
    a, b = frames[k], frames[t]
    args = (a.frame.depth, a.frame.camera, a.frame.pose, b.frame.camera, b.frame.pose)
    warped, mask = warp_image(to_gray(a.frame.rgb), *args)
    was_dynamic, _ = warp_image(a.dynamic_mask.astype(np.float32), *args)
    static = mask & ~b.dynamic_mask & (was_dynamic == 0)
    assert static.mean() > 0.6
    error = np.abs(to_gray(b.frame.rgb) - warped)[static].mean()
    assert error < 0.02


def wall_scene(distance: float, frames: int = 1) -> Scene:
    """A camera looking straight at the +y wall of an empty room from ``distance`` metres."""
    pose = look_pose((0.0, 4.0 - distance, 1.5), math.radians(90), 0.0)
    return Scene(
        "wall",
        (-4.0, -4.0, 0.0, 4.0, 4.0, 3.0),
        ROOM_TEXTURES,
        np.arange(frames) / 30.0,
        lambda t: pose.copy(),
        lambda t: Geometry(),
    )


@pytest.mark.parametrize("distance", [1.0, 2.3, 3.2])
def test_depth_equals_the_analytic_distance_to_the_plane(distance):
    item = next(iter(Renderer(wall_scene(distance), kinect_camera(80, 60), noise=False)))
    np.testing.assert_allclose(item.clean_depth, distance, rtol=1e-6)  # float32 depth
    valid = item.frame.depth > 0
    assert valid.mean() > 0.95
    np.testing.assert_allclose(item.frame.depth[valid], distance, atol=1 / 5000)


@pytest.mark.parametrize("distance", [1.0, 2.5, 4.0])
def test_depth_noise_follows_the_kinect_axial_model(distance):
    renderer = Renderer(wall_scene(distance, frames=3), kinect_camera(160, 120), seed=1)
    residuals = np.concatenate(
        [(r.frame.depth - r.clean_depth)[r.frame.depth > 0] for r in renderer]
    )
    assert abs(residuals.mean()) < 0.1 * kinect_sigma(distance)
    assert residuals.std() == pytest.approx(kinect_sigma(distance), rel=0.10)


def test_rendered_poses_follow_the_real_tum_trajectory(shared_data):
    traj = shared_data / "trajectories"
    rendered = list(
        render_frames("tum-fr1-xyz", frames=40, size=(32, 24), noise=False, trajectory_dir=traj)
    )
    gt = np.loadtxt(traj / "freiburg1_xyz-groundtruth.txt")
    stamps = np.loadtxt(traj / "freiburg1_xyz-rgbdslam.txt")[:, 0]
    stamps = stamps[(stamps >= gt[0, 0]) & (stamps <= gt[-1, 0])][:40]
    slerp = Slerp(gt[:, 0], Rotation.from_quat(gt[:, 4:8]))
    for item, t in zip(rendered, stamps, strict=True):
        assert item.frame.timestamp_ns == pytest.approx(t * 1e9, abs=1e3)
        expected_xyz = [np.interp(t, gt[:, 0], gt[:, i]) for i in (1, 2, 3)]
        np.testing.assert_allclose(item.frame.pose[:3, 3], expected_xyz, atol=1e-9)
        np.testing.assert_allclose(item.frame.pose[:3, :3], slerp([t]).as_matrix()[0], atol=1e-9)


def keyframes_per_second(scene, frames):
    # 320x240: at 160x120 texture aliasing alone lifts a slow pan's error towards theta0
    result = AdaptiveSelector().run(
        r.frame for r in render_frames(scene, frames=frames, size=(320, 240))
    )
    return (result.keyframes - 1) / (frames / 30.0), result


def test_selector_behaviour_on_the_named_scenes():
    _, static = keyframes_per_second("static", 60)
    assert static.keyframe_indices == [0]
    slow, _ = keyframes_per_second("slow-pan", 120)
    fast, _ = keyframes_per_second("fast-rotation", 120)
    walking, _ = keyframes_per_second("walking", 120)
    assert fast >= 3 * max(slow, 0.25)
    assert walking >= 3 * max(slow, 0.25)


def test_tum_reader_gets_back_what_synth_wrote(tmp_path):
    root = synth(tmp_path / "w", "--scene", "walking", "--frames", "10", "--size", "64x48")
    rendered = list(render_frames("walking", frames=10, size=(64, 48), seed=0))
    read = list(TumSource(root))
    assert len(read) == 10
    for got, want in zip(read, rendered, strict=True):
        np.testing.assert_array_equal(got.rgb, want.frame.rgb)
        np.testing.assert_array_equal(got.depth, want.frame.depth)
        assert got.timestamp_ns == want.frame.timestamp_ns
        np.testing.assert_allclose(got.pose, want.frame.pose, atol=1e-5)
        assert got.camera == want.frame.camera


def test_box_culling_rectangles_hold_every_pixel_of_the_box():
    """The ray caster skips a box outside its projected rectangle; no pixel of it may be lost."""
    from akfs_log.synthetic import raycast
    from akfs_log.synthetic.scene import box_row
    from akfs_log.synthetic.textures import texture_atlas

    rng = np.random.default_rng(5)
    cam = kinect_camera(96, 72)
    room = np.array([-6.0, -6.0, -1.0, 6.0, 6.0, 5.0])
    room_tex = np.tile([0.0, 1.0], (6, 1))
    empty = np.zeros((0, 7)), np.zeros((0, 8))
    rgb = np.empty((72, 96, 3), np.float32)
    depth = np.empty((72, 96), np.float32)
    obj = np.empty((72, 96), np.int32)
    checked = 0
    for _ in range(60):
        pose = look_pose(
            rng.uniform(-1, 1, 3) + np.array([0, 0, 1.5]),
            rng.uniform(-np.pi, np.pi),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.3, 0.3),
        )
        rot = Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix()
        box = box_row(
            rng.uniform(-2.5, 2.5, 3) + np.array([0, 0, 1.5]),
            rng.uniform(0.05, 2.0, 3),
            "brick",
            obj=1,
            rotation=rot,
        )[None]
        raycast.render(
            pose[:3, :3].copy(),
            pose[:3, 3].copy(),
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            96,
            72,
            room,
            room_tex,
            box,
            *empty,
            texture_atlas(),
            np.array([0, 0, 1.0]),
            0.5,
            1.0,
            rgb,
            depth,
            obj,
        )
        u0, u1, v0, v1 = raycast._box_rects(
            box, pose[:3, :3].copy(), pose[:3, 3].copy(), cam.fx, cam.fy, cam.cx, cam.cy, 96, 72
        )[0]
        # every ray that meets the box, by a plain NumPy slab test (no culling)
        v, u = np.mgrid[0:72, 0:96]
        rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, float)], -1)
        d = rays @ pose[:3, :3].T @ rot  # direction in box coordinates
        lo = (pose[:3, 3] - box[0, :3]) @ rot
        half = box[0, 12:15]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - lo) / d, (half - lo) / d
        near = np.nanmax(np.minimum(t1, t2), axis=-1)
        far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hits = (near <= far) & (far > 1e-6)
        assert (obj == 1).sum() <= hits.sum()
        vs, us = np.nonzero(hits)
        if len(us):
            checked += 1
            assert us.min() >= u0 and us.max() <= u1 and vs.min() >= v0 and vs.max() <= v1
    assert checked >= 15


def test_any_tum_trajectory_file_and_the_corridor_walk(tmp_path, shared_data):
    traj = shared_data / "trajectories" / "freiburg1_xyz-groundtruth.txt"
    out = synth(
        tmp_path / "t",
        "--scene",
        "trajectory",
        "--trajectory",
        str(traj),
        "--frames",
        "5",
        "--size",
        "32x24",
    )
    rgb = parse_list(out / "rgb.txt")
    gt = np.loadtxt(traj)
    assert float(rgb[0][0]) == pytest.approx(gt[0, 0], abs=1e-6)  # 30 Hz from the first pose
    assert np.diff([float(r[0]) for r in rgb]) == pytest.approx(1 / 30, abs=1e-6)
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "u"), "--scene", "trajectory"])
    assert result.exit_code == 2 and "--trajectory FILE" in result.output
    corridor = [r.frame for r in render_frames("corridor", frames=31, size=(32, 24), noise=False)]
    walked = corridor[-1].pose[:3, 3] - corridor[0].pose[:3, 3]
    assert walked[1] == pytest.approx(1.2, abs=0.05)  # 1 s at 1.2 m/s along the corridor


def test_motion_blur_smooths_fast_motion_only():
    def sharpness(scene, blur):
        frame = list(
            render_frames(scene, frames=3, size=(160, 120), noise=False, motion_blur=blur)
        )[2].frame
        gray = to_gray(frame.rgb)
        return np.abs(np.diff(gray, axis=1)).mean()

    assert sharpness("fast-rotation", True) < 0.8 * sharpness("fast-rotation", False)
    assert sharpness("static", True) == pytest.approx(sharpness("static", False), rel=1e-3)


def test_tum_fr1_xyz_renders_from_the_shipped_trajectory_outside_the_source_tree(tmp_path):
    """A pip-installed user has no ../shared: the trajectory (CC BY 4.0) ships with the
    package, with its attribution."""
    import subprocess
    import sys

    code = (
        "from akfs_log.synthetic.scenes import SHIPPED_TRAJECTORIES as t; "
        "print((t / 'ATTRIBUTION.md').is_file(), t.is_relative_to(t.parents[2]))"
    )
    assert subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.split() == ["True", "True"]
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "akfs_log",
            "synth",
            str(tmp_path / "fr1"),
            "--scene",
            "tum-fr1-xyz",
            "--frames",
            "3",
            "--size",
            "32x24",
            "--quiet",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert len((tmp_path / "fr1" / "rgb.txt").read_text().splitlines()) == 3 + 3  # + header
