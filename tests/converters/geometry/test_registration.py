"""Depth of its own camera registered into the colour camera end to end, through a log's own TF
(the audit's first two missed bugs: the inverse of the extrinsic, and a colour camera paired
with another camera's depth), and a TF tree that is static only, which is no trajectory."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import roswriters as rw
from helpers import run
from oracle import align_depth, register_depth
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores
from scipy.spatial.transform import Rotation

from akfs_log.frames import CameraModel
from akfs_log.synthetic import Renderer, build_scene

COLOR = CameraModel(64, 48, 60.0, 60.0, 31.5, 23.5)
DEPTH = CameraModel(80, 48, 52.0, 52.0, 40.2, 23.1)
FRAMES = 8


def _transform(rotvec, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


# each camera's optical frames on its link: colour and depth turned and shifted apart
CAMERAS = {
    "front": (
        _transform([0, 0, 0], [0, 0, 0]),
        _transform([0.02, -0.06, 0.01], [0.03, 0.004, -0.002]),
    ),
    "rear": (
        _transform([0, 0.01, 0], [0, 0, 0]),
        _transform([-0.03, 0.05, 0.0], [-0.045, 0.0, 0.003]),
    ),
}


def write_log(path, names=("front",), moving=True):
    """A rosbag2 of ``names`` cameras, each with colour, depth from its own camera (not aligned)
    and both camera infos; /tf_static places the optical frames on the camera's link, /tf moves
    each link in the map (not with ``moving``: a static-only TF tree). Returns the fed depth
    (metres, per camera and frame) and each camera's T_color_depth."""
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    scene = build_scene("slow-pan", FRAMES)
    items, fed = [], {}
    for name in names:
        T_link_color, T_link_depth = CAMERAS[name]
        T_color_depth = np.linalg.inv(T_link_color) @ T_link_depth  # p_color = T p_depth
        color_frame, depth_frame = f"{name}_color_optical_frame", f"{name}_depth_optical_frame"
        colour = Renderer(scene, COLOR, noise=False)
        depth_renderer = Renderer(scene, DEPTH, noise=False)
        fed[name] = {"T": T_color_depth, "depth": []}
        t0 = None
        for item in colour:
            f = item.frame
            ns = f.timestamp_ns
            t0 = ns if t0 is None else t0
            _, metres, _ = depth_renderer.render_view(
                f.pose @ T_color_depth, float(scene.times[f.index])
            )
            mm = np.where(np.isfinite(metres) & (metres > 0.3), np.rint(metres * 1000), 0).astype(
                np.uint16
            )
            fed[name]["depth"].append(mm)
            link = f.pose @ np.linalg.inv(T_link_color)
            if moving:
                items.append(
                    (
                        "/tf",
                        "tf2_msgs/msg/TFMessage",
                        ns,
                        msgs.tf([(ns, "map", f"{name}_link", link)]),
                    )
                )
            elif ns == t0:
                items.append(
                    (
                        "/tf_static",
                        "tf2_msgs/msg/TFMessage",
                        ns - 2000,
                        msgs.tf([(ns, "map", f"{name}_link", link)]),
                    )
                )
            items += [
                (
                    f"/{name}/color/image_raw",
                    "sensor_msgs/msg/Image",
                    ns + 500,
                    msgs.image(ns, color_frame, f.rgb, "rgb8"),
                ),
                (
                    f"/{name}/color/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    ns + 600,
                    msgs.info(ns, color_frame, COLOR),
                ),
                (
                    f"/{name}/depth/image_rect_raw",
                    "sensor_msgs/msg/Image",
                    ns + 700,
                    msgs.image(ns, depth_frame, mm, "16UC1"),
                ),
                (
                    f"/{name}/depth/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    ns + 800,
                    msgs.info(ns, depth_frame, DEPTH),
                ),
            ]
        static = [
            (t0, f"{name}_link", color_frame, T_link_color),
            (t0, f"{name}_link", depth_frame, T_link_depth),
        ]
        items.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 1000, msgs.tf(static)))
    items.sort(key=lambda item: item[2])
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        rw.write_all(writer, msgs, items)
    return fed


def exported_depths(out, tmp_path, name):
    folder = tmp_path / f"tum-{name.strip('/')}"
    result = run("export", out, folder, "--quiet")
    assert result.exit_code == 0, result.output
    rows = [
        line.split()
        for line in (folder / "associations.txt").read_text().splitlines()
        if not line.startswith("#")
    ]
    return [cv2.imread(str(folder / row[3]), cv2.IMREAD_UNCHANGED) / 5000.0 for row in rows]


@pytest.mark.parametrize(
    "registration, oracle", [("footprint", align_depth), ("point", register_depth)]
)
def test_depth_is_registered_through_the_logs_own_tf_as_the_oracle_registers_it(
    tmp_path, registration, oracle
):
    """The colour and depth optical frames are turned (about 3.6 degrees) and shifted (3 cm)
    apart on /tf_static; the depth comes out as the oracle (align.cpp's footprint, the default;
    register.cpp's point per pixel with ``--registration point``) registers the fed depth with
    the transform from the colour frame to the depth frame. With the inverse (the audit's
    injected bug) the depth lands elsewhere and this fails."""
    log = tmp_path / "log"
    fed = write_log(log)["front"]
    out = tmp_path / "out.mcap"
    result = run(
        "process", log, out, "--strategy", "uniform", "--keyframes", str(FRAMES), "--quiet",
        "--registration", registration,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    got = exported_depths(out, tmp_path, "front")
    assert len(got) == FRAMES
    for depth, mm in zip(got, fed["depth"], strict=True):
        metres = mm.astype(np.float32) / np.float32(1000.0)
        expected = oracle(metres, DEPTH, COLOR, fed["T"])
        assert (expected > 0).mean() > 0.5
        np.testing.assert_array_equal(depth > 0, expected > 0)
        assert np.abs(depth - expected)[expected > 0].max() <= 1e-3
        wrong = oracle(metres, DEPTH, COLOR, np.linalg.inv(fed["T"]))
        assert (np.abs(wrong - expected) > 1e-3).mean() > 0.01  # the test can tell


@pytest.mark.parametrize("camera", ["/front", "/rear"])
def test_each_of_two_unaligned_cameras_is_read_with_its_own_depth(tmp_path, camera):
    """Two cameras, each with depth from its own camera: each colour camera is paired with its
    own depth topic and registered with its own depth camera info and extrinsic."""
    log = tmp_path / "log"
    fed = write_log(log, ("front", "rear"))[camera.strip("/")]
    info = run("inspect", log, "--camera", camera, "--json")
    assert info.exit_code == 0, info.output
    roles = json.loads(info.stdout)["roles"]
    assert roles["rgb"] == f"{camera}/color/image_raw"
    assert roles["depth"] == f"{camera}/depth/image_rect_raw"
    assert f"({camera}/depth/camera_info)" in json.loads(info.stdout)["depth_registration"]
    out = tmp_path / "out.mcap"
    args = ("--strategy", "uniform", "--keyframes", str(FRAMES), "--quiet", "--camera", camera)
    assert run("process", log, out, *args).exit_code == 0
    for depth, mm in zip(exported_depths(out, tmp_path, camera), fed["depth"], strict=True):
        expected = align_depth(mm.astype(np.float32) / np.float32(1000.0), DEPTH, COLOR, fed["T"])
        np.testing.assert_array_equal(depth > 0, expected > 0)


def test_a_static_only_tf_tree_is_no_trajectory_and_the_poses_are_estimated(tmp_path):
    """The map -> link transform on /tf_static only: the camera never moves by the log, which
    is no trajectory; the poses are estimated, and inspect and the summary say so (before: the
    static transform taken as the trajectory, every pose the same, no word)."""
    pytest.importorskip("open3d")
    log = tmp_path / "log"
    write_log(log, moving=False)
    info = run("inspect", log, "--json")
    assert info.exit_code == 0, info.output
    source = json.loads(info.stdout)["pose_source"]
    assert source.startswith("estimated by RGB-D odometry") and "is static" in source
    assert "map -> front_link -> front_color_optical_frame" in source
    result = run("process", log, tmp_path / "o.mcap", "--quiet")
    assert result.exit_code == 0, result.output
    assert "poses" in result.output and "estimated by RGB-D odometry" in result.output


@pytest.mark.parametrize("scene", ["slow-pan", "walking", "static"])
def test_lower_resolution_depth_covers_the_colour_image_with_its_footprint(scene):
    """256x192 depth of its own camera (15 mm to the left, turned 1 degree) into 320x240 colour,
    noise-free: the footprint covers >= 95 % of the colour pixels that see a surface, the
    median error is <= 1 cm and the result equals align.cpp's loop; one colour pixel per depth
    pixel (``registration`` point) cannot cover more than (256 * 192) / (320 * 240) = 64 %."""
    from akfs_log.converters.geometry.registration import Registration
    from akfs_log.synthetic import kinect_camera

    color_cam = kinect_camera(320, 240)
    depth_cam = kinect_camera(256, 192)
    T = np.eye(4)  # depth -> colour
    T[:3, :3] = Rotation.from_rotvec([0.0, np.radians(1.0), 0.0]).as_matrix()
    T[:3, 3] = (-0.015, 0.0, 0.0)
    renderer = Renderer(build_scene(scene, 12), color_cam, noise=False)
    depth_renderer = Renderer(renderer.scene, depth_cam, noise=False)
    for item in list(renderer)[::4]:
        f = item.frame
        t = float(renderer.scene.times[f.index])
        pose = f.pose @ T  # the depth camera in the world: world <- colour <- depth
        view = depth_renderer.render_view(pose, t)
        depth = depth_renderer.finish(f.index, t, pose, *view).frame.depth
        footprint = Registration(depth_cam, color_cam, T).register(depth)
        points = Registration(depth_cam, color_cam, T, footprint=False).register(depth)
        seen = f.depth > 0
        covered = seen & (footprint > 0)
        coverage = covered.sum() / seen.sum()
        error = np.abs(footprint - f.depth)[covered]
        assert coverage >= 0.95, coverage
        assert float(np.median(error)) <= 0.01, np.median(error)
        assert (seen & (points > 0)).sum() / seen.sum() <= 0.64
        np.testing.assert_array_equal(footprint, align_depth(depth, depth_cam, color_cam, T))


def test_the_vectorised_align_oracle_is_the_loop():
    """tests/oracle.py's align_depth_fast (for 848x480 recordings) against its loop."""
    from oracle import align_depth_fast

    rng = np.random.default_rng(4)
    depth_cam = CameraModel(50, 40, 44.0, 45.0, 24.3, 19.8)
    color_cam = CameraModel(64, 48, 60.0, 61.0, 31.7, 23.2)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.02, -0.04, 0.01]).as_matrix()
    T[:3, 3] = (0.035, 0.002, -0.001)
    depth = rng.uniform(0.3, 4.0, (40, 50)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.15] = 0
    expected = align_depth(depth, depth_cam, color_cam, T)
    assert (expected > 0).mean() > 0.8
    np.testing.assert_array_equal(align_depth_fast(depth, depth_cam, color_cam, T), expected)
