"""ROS-like logs: files written by third-party writers and the real files in ../shared/data."""

import itertools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import roswriters as rw
from click.testing import CliRunner
from helpers import read_tf
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores
from scipy.spatial.transform import Rotation, Slerp

from akfs_log import Frame
from akfs_log.cli import main
from akfs_log.converters import open_source
from akfs_log.converters.containers.mcap import McapLog
from akfs_log.converters.containers.rosbag import RosbagLog
from akfs_log.synthetic import Renderer, kinect_camera, render_frames
from akfs_log.synthetic.scenes import scene_static


@pytest.fixture(scope="module")
def frames():
    return [r.frame for r in render_frames("walking", frames=8, size=(64, 48), seed=2)]


def assert_same_frames(got, want, depth_tol):
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.rgb, w.rgb)
        assert np.abs(g.depth - w.depth).max() <= depth_tol
        np.testing.assert_allclose(g.pose, w.pose, atol=1e-6)
        assert g.timestamp_ns == w.timestamp_ns
        assert (g.camera.fx, g.camera.fy, g.camera.cx, g.camera.cy) == pytest.approx(
            (w.camera.fx, w.camera.fy, w.camera.cx, w.camera.cy)
        )
        assert g.source.rgb_topic and g.source.depth_topic and g.source.rgb_log_time


@pytest.mark.parametrize(
    "kind, kw, depth_tol",
    [
        ("ros2-mcap", {}, 0.5e-3),  # 16UC1 mm
        ("ros2-sqlite", {"depth_encoding": "32FC1", "rgb_encoding": "bgr8"}, 0.0),
        ("ros1", {"compressed": True}, 0.5e-3),  # PNG CompressedImage
    ],
)
def test_rosbags_written_logs_give_back_the_frames(tmp_path, frames, kind, kw, depth_tol):
    if kind == "ros1":
        path = rw.write_rosbag1(tmp_path / "log.bag", frames, **kw)
    else:
        storage = "mcap" if kind == "ros2-mcap" else "sqlite3"
        path = rw.write_rosbag2(tmp_path / "log", frames, storage=storage, **kw)
    source = open_source(path)
    info = source.describe()
    assert info["roles"]["depth"] == "/camera/aligned_depth_to_color/image_raw"
    assert info["pose_source"] == "TF map -> base_link -> camera_link -> camera_color_optical_frame"
    assert_same_frames(list(source), frames, depth_tol)
    described = json.loads(CliRunner().invoke(main, ["inspect", str(path), "--json"]).output)
    counts = {t["topic"]: t["count"] for t in described["topics"]}
    assert counts["/tf_static"] == 1 and counts["/tf"] == len(frames)
    assert described["process"] == "ready" and described["frames"] == len(frames)
    if kind == "ros2-mcap":  # the same bag's .mcap file read directly by the MCAP converter
        mcap_file = next(path.glob("*.mcap"))
        assert_same_frames(list(open_source(mcap_file)), frames, depth_tol)


@pytest.mark.parametrize("writer", ["rosbags", "mcap-zstd"])
def test_sparse_topics_read_alone_are_the_messages_the_mcap_reader_gives(tmp_path, frames, writer):
    """``messages(..., sparse=True)`` fetches the messages of small topics through the message
    indexes, in place where the chunks are raw (as rosbags writes them), out of each chunk
    decompressed and checked where they are not: the messages mcap's reader gives, in its
    order, decoded alike."""
    from mcap.writer import CompressionType, Writer

    path = next(rw.write_rosbag2(tmp_path / "log", frames, storage="mcap").glob("*.mcap"))
    if writer == "mcap-zstd":  # the same messages in zstd chunks with CRCs: the reader's way
        with open(path, "rb") as f_in, open(tmp_path / "z.mcap", "wb") as f_out:
            out = Writer(f_out, compression=CompressionType.ZSTD, chunk_size=1 << 14)
            out.start("ros2", "test")
            ids = {}
            for schema, ch, msg in make_reader(f_in).iter_messages(log_time_order=False):
                if ch.id not in ids:
                    sid = out.register_schema(schema.name, schema.encoding, schema.data)
                    ids[ch.id] = out.register_channel(ch.topic, ch.message_encoding, sid)
                out.add_message(ids[ch.id], msg.log_time, msg.data, msg.publish_time)
            out.finish()
        path = tmp_path / "z.mcap"
    log = McapLog(path)
    topics = ["/tf", "/tf_static", "/camera/color/camera_info"]
    sparse = list(log.messages(topics, sparse=True))
    whole = list(log.messages(topics))
    assert len(sparse) == len(whole) == 2 * len(frames) + 1
    assert [(t, s, at, repr(m)) for t, s, at, m in sparse] == [
        (t, s, at, repr(m)) for t, s, at, m in whole
    ]


def test_foxglove_protobuf_mcap_gives_back_the_frames(tmp_path, frames):
    path = rw.write_foxglove_mcap(tmp_path / "fox.mcap", frames)
    source = open_source(path)
    assert source.describe()["roles"] == {
        "rgb": "/cam/color",
        "depth": "/cam/depth",
        "camera_info": "/cam/calibration",
        "pose": "TF",
    }
    assert_same_frames(list(source), frames, 0.0)


def test_a_foxglove_calibrations_frame_is_optical_by_its_definition(tmp_path, frames):
    """The Foxglove SDK names its frames "camera_optical"; CameraCalibration defines its
    frame_id as the optical frame, so no REP 103 warning for it (there was one)."""
    path = rw.write_foxglove_mcap(tmp_path / "fox.mcap", frames, frame="camera_optical")
    result = CliRunner().invoke(main, ["process", str(path), str(tmp_path / "o.mcap"), "--quiet"])
    assert result.exit_code == 0, result.output
    assert "REP 103" not in result.output and "warning" not in result.output, result.output


def test_a_topic_named_for_a_role_it_cannot_fill_is_said_to_be_what_it_is(tmp_path, frames):
    """--rgb-topic naming the depth topic, or the calibration: the error says what the topic
    is and why it cannot be colour, not "pass --rgb-topic" again."""
    path = rw.write_foxglove_mcap(tmp_path / "fox.mcap", frames)
    for flag, topic, said in (
        ("--rgb-topic", "/cam/calibration", "is a foxglove.CameraCalibration topic, not an image"),
        ("--rgb-topic", "/cam/depth", "holds depth images (32fc1), not colour"),
        ("--depth-topic", "/cam/color", "holds colour images (png), not depth"),
    ):
        result = CliRunner().invoke(
            main, ["process", str(path), str(tmp_path / "o.mcap"), flag, topic]
        )
        assert result.exit_code == 2, result.output
        assert said in result.output and f"pass {flag}" not in result.output, result.output


def test_pose_topic_of_a_body_is_composed_with_static_tf(tmp_path, frames):
    """Odometry of base_link plus /tf_static base_link -> camera gives the camera pose."""
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    t = msgs.ts.types
    items = [m for m in rw.robot_messages(frames, msgs) if m[0] != "/tf"]
    chain = rw.T_BASE_LINK @ rw.T_LINK_OPTICAL
    for f in frames:
        base = f.pose @ np.linalg.inv(chain)
        q = Rotation.from_matrix(base[:3, :3]).as_quat()
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=base[0, 3], y=base[1, 3], z=base[2, 3]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        cov = t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        )
        odom = t["nav_msgs/msg/Odometry"](
            header=msgs.header(f.timestamp_ns, "odom"),
            child_frame_id="base_link",
            pose=cov,
            twist=twist,
        )
        items.append(("/odom", "nav_msgs/msg/Odometry", f.timestamp_ns, odom))
    items.sort(key=lambda m: m[2])
    with Ros2Writer(tmp_path / "odom", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, items)
    source = open_source(tmp_path / "odom", pose_topic="/odom")
    assert "static TF base_link -> camera_link -> camera_color_optical_frame" in source.pose_source
    assert_same_frames(list(source), frames, 0.5e-3)
    # /odom is the only pose-like topic and the camera is not in the dynamic TF: detected alone
    assert open_source(tmp_path / "odom").describe()["roles"]["pose"] == "/odom"


# --- the real TF data in ../shared/data/ros ------------------------------------------------------


def raw_transforms(path):
    """Every transform of a ROS 2 MCAP, read with the mcap libraries only (no project code)."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/tf", "/tf_static"]):
            for t in msg.transforms:
                s = t.header.stamp.sec * 10**9 + t.header.stamp.nanosec
                tr, q = t.transform.translation, t.transform.rotation
                out.append(
                    (
                        channel.topic,
                        t.header.frame_id,
                        t.child_frame_id,
                        s,
                        (tr.x, tr.y, tr.z),
                        (q.x, q.y, q.z, q.w),
                    )
                )
    return out


def by_hand(transforms, chain, stamp):
    """Composes the edges of ``chain`` (parent, child), taking each dynamic edge's sample nearest
    to ``stamp`` (and the static value otherwise)."""
    T = np.eye(4)
    for parent, child in chain:
        rows = [r for r in transforms if r[1] == parent and r[2] == child]
        row = min(rows, key=lambda r: abs(r[3] - stamp)) if rows[0][0] == "/tf" else rows[-1]
        E = np.eye(4)
        E[:3, :3] = Rotation.from_quat(row[5]).as_matrix()
        E[:3, 3] = row[4]
        T = T @ E
    return T


def test_nav2_tf_resolves_map_to_the_camera_optical_frame(shared_data):
    path = shared_data / "ros" / "nav2_turtlebot.mcap"
    tf = read_tf(McapLog(path))
    camera = "oakd_rgb_camera_optical_frame"
    assert tf.chain("map", camera) == [
        "map",
        "odom",
        "base_link",
        "shell_link",
        "oakd_camera_bracket",
        "oakd_link",
        "oakd_rgb_camera_frame",
        camera,
    ]
    transforms = raw_transforms(path)
    edges = list(itertools.pairwise(tf.chain("map", camera)))
    odom_stamps = sorted({r[3] for r in transforms if r[2] == "base_link"})
    amcl = sorted({r[3] for r in transforms if r[2] == "odom"})
    inside = [s for s in odom_stamps if amcl[0] < s < amcl[-1]]
    assert len(inside) > 1000
    # before AMCL's first map -> odom there is no answer, as in tf2 (no extrapolation)
    assert tf.lookup("map", camera, amcl[0] - 2 * 10**9) is None
    for stamp in inside[::100]:
        got = tf.lookup("map", camera, stamp)
        want = by_hand(transforms, edges, stamp)
        # map -> odom is interpolated by the buffer and nearest-sampled here (~10 Hz AMCL)
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=0.02)
        assert Rotation.from_matrix(got[:3, :3] @ want[:3, :3].T).magnitude() < 0.01
        # the REP 103 optical frame looks along the robot's x axis: z_cam = x_base
        base = tf.lookup("map", "base_link", stamp)
        assert got[:3, 2] @ base[:3, 0] > 0.99


def test_ros1_and_ros2_tf_example_bags_agree(shared_data):
    tf1 = read_tf(RosbagLog(shared_data / "ros" / "tf_example.bag"))
    tf2 = read_tf(RosbagLog(shared_data / "ros" / "tf_example"))
    assert tf1.chain("odom", "base_link") == ["odom", "base_footprint", "base_link"]
    stamps = tf1._edges["base_footprint"].stamps
    for stamp in [*stamps[::40], (stamps[10] + stamps[11]) // 2]:
        a = tf1.lookup("odom", "base_link", stamp)
        b = tf2.lookup("odom", "base_link", stamp)
        assert a is not None
        np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("kind", ["rosbag2-mcap", "mcap", "rosbag2-sqlite3", "ros1"])
def test_each_topic_rate_is_over_its_own_span(tmp_path, kind):
    """A 30 Hz camera in a log whose /tf runs on for 30 s: inspect gives 30 Hz (not 0.97 Hz, the
    images over the whole log's span)."""
    frames = [r.frame for r in render_frames("walking", frames=30, size=(32, 24), seed=1)]
    if kind == "ros1":
        path = rw.write_rosbag1(tmp_path / "log.bag", frames, tf_after_s=30)
    else:
        storage = "sqlite3" if kind == "rosbag2-sqlite3" else "mcap"
        path = rw.write_rosbag2(tmp_path / "log", frames, storage, tf_after_s=30)
        if kind == "mcap":
            path = next(path.glob("*.mcap"))
    result = CliRunner().invoke(main, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    topics = {t["topic"]: t for t in json.loads(result.output)["topics"]}
    span = (frames[-1].timestamp_ns - frames[0].timestamp_ns) / 1e9  # the images' own
    image = topics["/camera/color/image_raw"]
    assert image["count"] == 30
    assert image["rate_hz"] == pytest.approx(29 / span, rel=1e-9)
    assert image["rate_hz"] == pytest.approx(30.0, rel=1e-3)
    tf_span = span + 30  # /tf: from the first frame to 30 s after the last
    assert topics["/tf"]["rate_hz"] == pytest.approx((30 + 30 - 1) / tf_span, rel=1e-6)
    rows = CliRunner().invoke(main, ["inspect", str(path)]).output
    assert "30.00 Hz" in rows


def test_image_rates_are_by_their_stamps_not_by_when_they_were_logged(tmp_path):
    """A recorder that logs late (log times spread to twice the stamps' span, as a buffering
    RealSense recorder's bunch): the camera is 30 Hz by its stamps, and inspect says so; a topic
    without stamps read (/tf) keeps its log-time rate."""
    frames = [r.frame for r in render_frames("walking", frames=30, size=(32, 24), seed=1)]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    t0 = frames[0].timestamp_ns
    items = [(t, ty, t0 + 2 * (log - t0), m) for t, ty, log, m in rw.robot_messages(frames, msgs)]
    path = tmp_path / "late"
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        rw.write_all(writer, msgs, items)
    result = CliRunner().invoke(main, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    topics = {t["topic"]: t for t in info["topics"]}
    span = (frames[-1].timestamp_ns - t0) / 1e9
    assert topics["/camera/color/image_raw"]["rate_hz"] == pytest.approx(29 / span, abs=0.01)
    assert topics["/camera/aligned_depth_to_color/image_raw"]["rate_hz"] == pytest.approx(
        29 / span, abs=0.01
    )
    assert info["cameras"][0]["rate_hz"] == pytest.approx(29 / span, abs=0.01)
    assert topics["/tf"]["rate_hz"] < 20  # by log time: about half


def test_inspect_runs_the_checks_process_runs_before_it_says_ready(tmp_path, frames):
    """Depth of another size than colour and no depth camera info to register it with: process
    refuses at the first frame, and inspect now says the same instead of "ready"."""
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    items = []
    for topic, ty, log, msg in rw.robot_messages(frames, msgs):
        if topic == "/camera/aligned_depth_to_color/image_raw":
            mm = np.frombuffer(msg.data.tobytes(), np.uint16).reshape(msg.height, msg.width)
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            msg = msgs.image(ns, msg.header.frame_id, mm[::2, ::2], "16UC1")
        items.append((topic, ty, log, msg))
    path = tmp_path / "unaligned"
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        rw.write_all(writer, msgs, items)
    inspected = CliRunner().invoke(main, ["inspect", str(path)])
    processed = CliRunner().invoke(main, ["process", str(path), str(tmp_path / "o.mcap")])
    assert processed.exit_code == 2 and "depth is 32x24 but colour is 64x48" in processed.output
    assert inspected.exit_code == 2 and "ready" not in inspected.output
    assert "depth is 32x24 but colour is 64x48" in inspected.output


def test_nav2_has_no_image_topics_and_inspect_says_so(shared_data):
    """inspect describes a log process cannot use: every topic with its type, count and rate,
    the duration, and what is missing; no dict reprs, no None."""
    result = CliRunner().invoke(main, ["inspect", str(shared_data / "ros" / "nav2_turtlebot.mcap")])
    assert result.exit_code == 0, result.output
    out = result.output
    assert "cannot run" in out and "no image topics" in out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.strip()}
    assert rows["/odom"][:2] == ["nav_msgs/msg/Odometry", "2639"]
    assert rows["/tf"][:2] == ["tf2_msgs/msg/TFMessage", "5422"]
    assert rows["/tf_static"][:3] == ["tf2_msgs/msg/TFMessage", "1", "-"]
    assert rows["duration"] == ["1", "min", "37", "s"]
    assert rows["start"][0].startswith("20") and rows["start"][0].endswith("Z")
    assert "None" not in out and "{" not in out and "Traceback" not in out
    data = json.loads(
        CliRunner()
        .invoke(main, ["inspect", str(shared_data / "ros" / "nav2_turtlebot.mcap"), "--json"])
        .output
    )
    assert [t["topic"] for t in data["topics"]] == ["/odom", "/tf", "/tf_static", "/amcl_pose"]


def test_realistic_robot_log_real_tf_with_rendered_camera(tmp_path, shared_data):
    """The real /tf and /tf_static of nav2_turtlebot.mcap next to frames rendered along its camera
    optical frame: the converter must recover the rendering poses."""
    src = shared_data / "ros" / "nav2_turtlebot.mcap"
    transforms = raw_transforms(src)
    camera = "oakd_rgb_camera_optical_frame"
    chain = [
        ("map", "odom"),
        ("odom", "base_link"),
        ("base_link", "shell_link"),
        ("shell_link", "oakd_camera_bracket"),
        ("oakd_camera_bracket", "oakd_link"),
        ("oakd_link", "oakd_rgb_camera_frame"),
        ("oakd_rgb_camera_frame", camera),
    ]
    odom = sorted({r[3] for r in transforms if r[2] == "base_link"})
    amcl = sorted({r[3] for r in transforms if r[2] == "odom"})
    stamps = [s for s in odom if amcl[0] < s < amcl[-1]][200 : 200 + 6 * 30 : 30]

    def interpolated(parent, child, stamp):  # independent of the project's TF buffer
        rows = sorted(
            (r for r in transforms if r[1] == parent and r[2] == child), key=lambda r: r[3]
        )
        if rows[0][0] == "/tf_static":
            row = rows[-1]
            E = np.eye(4)
            E[:3, :3], E[:3, 3] = Rotation.from_quat(row[5]).as_matrix(), row[4]
            return E
        t = np.array([r[3] for r in rows], float)
        E = np.eye(4)
        E[:3, :3] = Slerp(t, Rotation.from_quat([r[5] for r in rows]))([stamp]).as_matrix()[0]
        E[:3, 3] = [np.interp(stamp, t, [r[4][i] for r in rows]) for i in range(3)]
        return E

    poses = []
    for s in stamps:
        T = np.eye(4)
        for parent, child in chain:
            T = T @ interpolated(parent, child, s)
        poses.append(T)
    scene = scene_static(1)
    scene.world_from_room = np.eye(4)
    scene.world_from_room[:2, 3] = poses[0][:2, 3]
    renderer = Renderer(scene, kinect_camera(64, 48), noise=False)
    frames = []
    for i, (s, pose) in enumerate(zip(stamps, poses, strict=True)):
        rgb, depth, _ = renderer.render_view(pose, 0.0)
        frames.append(
            Frame(
                i,
                s,
                np.clip(rgb, 0, 255).astype(np.uint8),
                np.where(depth < 7, depth, 0).astype(np.float32),
                pose,
                renderer.camera,
            )
        )
    # the new log: raw CDR bytes of the real TF, plus images and camera info, by rosbags
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    camera_items = [m for m in rw.robot_messages(frames, msgs) if not m[0].startswith("/tf")]
    items = list(camera_items)
    with open(src, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/tf", "/tf_static"]):
            items.append((channel.topic, "tf2_msgs/msg/TFMessage", message.log_time, message.data))
    items.sort(key=lambda m: m[2])
    path = tmp_path / "robot"
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, items)  # the real TF as raw CDR bytes, the rest as messages
    source = open_source(path, camera_frame=camera)
    assert source.describe()["world_frame"] == "map"
    got = list(source)
    assert len(got) == len(frames)
    for g, w in zip(got, frames, strict=True):
        np.testing.assert_allclose(g.pose, w.pose, atol=1e-6)


# --- convert, and what Rerun makes of it ---------------------------------------------------------


@pytest.fixture(scope="module")
def rerun_cli(tmp_path_factory):
    beside = Path(sys.executable).parent / "rerun"  # the venv's, even when it is not on PATH
    exe = str(beside) if beside.exists() else shutil.which("rerun") or ""
    if not Path(exe).exists():
        pytest.fail("the rerun CLI (rerun-sdk) is not installed")
    env = dict(
        os.environ,
        XDG_CONFIG_HOME=str(tmp_path_factory.mktemp("rerun-config")),
        XDG_DATA_HOME=str(tmp_path_factory.mktemp("rerun-data")),
    )
    subprocess.run([exe, "analytics", "disable"], env=env, check=True, capture_output=True)
    return exe, env


@pytest.mark.parametrize("kind", ["tum", "ros2-mcap", "foxglove", "ros1", "rosbag2-sqlite"])
def test_convert_output_reads_back_and_rerun_accepts_it(tmp_path, frames, rerun_cli, kind):
    if kind == "tum":
        result = CliRunner().invoke(
            main,
            [
                "synth",
                str(tmp_path / "in"),
                "--frames",
                "8",
                "--size",
                "64x48",
                "--seed",
                "2",
                "--quiet",
            ],
        )
        assert result.exit_code == 0
        inp = tmp_path / "in"
    elif kind == "ros2-mcap":
        inp = next(rw.write_rosbag2(tmp_path / "in", frames).glob("*.mcap"))
    elif kind == "foxglove":
        inp = rw.write_foxglove_mcap(tmp_path / "in.mcap", frames)
    elif kind == "ros1":
        inp = rw.write_rosbag1(tmp_path / "in.bag", frames)
    else:
        inp = rw.write_rosbag2(tmp_path / "in", frames, storage="sqlite3")
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(main, ["convert", str(inp), str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    original = list(open_source(inp))
    back = list(open_source(out))
    scale = 5000.0 if kind == "tum" else 1000.0
    assert_same_frames(back, original, 0.5 / scale + 1e-7)
    exe, env = rerun_cli
    rrd = tmp_path / "x.rrd"
    run = subprocess.run(
        [exe, "mcap", "convert", str(out), "-o", str(rrd)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert rrd.stat().st_size > 0
    for entity in ("/camera/rgb", "/camera/depth", "/camera/calibration", "/tf"):
        assert entity in run.stderr + run.stdout
