"""Writes synthetic RGB-D frames as real robot logs with third-party writers (rosbags for ROS 1
bags and rosbag2 sqlite3/mcap, mcap-protobuf-support for Foxglove MCAP), for the reader tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

CAMERA = "camera_color_optical_frame"
# static chain base_link -> camera_link -> camera_color_optical_frame (REP 103 optical rotation)
T_BASE_LINK = np.eye(4)
T_BASE_LINK[:3, 3] = (0.2, 0.0, 0.4)
T_LINK_OPTICAL = np.eye(4)
T_LINK_OPTICAL[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)


def quat(T):
    return Rotation.from_matrix(T[:3, :3]).as_quat()


class _Msgs:
    """Builds messages of one typestore (ROS 1 noetic or ROS 2 humble)."""

    def __init__(self, store: Stores):
        self.ts = get_typestore(store)
        self.ros1 = store == Stores.ROS1_NOETIC
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # not in rosbags' noetic store
            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        t = self.ts.types
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.Image, self.Info = t["sensor_msgs/msg/Image"], t["sensor_msgs/msg/CameraInfo"]
        self.Compressed = t["sensor_msgs/msg/CompressedImage"]
        self.TF, self.TS = t["tf2_msgs/msg/TFMessage"], t["geometry_msgs/msg/TransformStamped"]
        self.Tr, self.V3 = t["geometry_msgs/msg/Transform"], t["geometry_msgs/msg/Vector3"]
        self.Q = t["geometry_msgs/msg/Quaternion"]
        self.ROI = t["sensor_msgs/msg/RegionOfInterest"]

    def header(self, ns, frame):
        stamp = self.Time(sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return self.Header(seq=0, stamp=stamp, frame_id=frame)
        return self.Header(stamp=stamp, frame_id=frame)

    def image(self, ns, frame, array, encoding):
        h, w = array.shape[:2]
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return self.Image(
            header=self.header(ns, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.size // h,
            data=data,
        )

    def compressed(self, ns, frame, bgr, fmt="png"):
        ok, buf = cv2.imencode("." + fmt, bgr)
        assert ok
        return self.Compressed(header=self.header(ns, frame), format=fmt, data=buf.reshape(-1))

    def info(self, ns, frame, cam):
        k = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], float)
        p = np.array([cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], float)
        roi = self.ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        fields = {
            "header": self.header(ns, frame),
            "height": cam.height,
            "width": cam.width,
            "distortion_model": "plumb_bob",
            "binning_x": 0,
            "binning_y": 0,
            "roi": roi,
        }
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = (np.zeros(5), k, np.eye(3).ravel(), p)
        return self.Info(**fields, **dict(zip(names, values, strict=True)))

    def tf(self, items):
        transforms = []
        for ns, parent, child, T in items:
            q = quat(T)
            tr = self.Tr(
                translation=self.V3(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=self.Q(x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            transforms.append(
                self.TS(header=self.header(ns, parent), child_frame_id=child, transform=tr)
            )
        return self.TF(transforms=transforms)

    def serialize(self, msg):
        return (self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr)(
            msg, msg.__msgtype__
        )


def robot_messages(
    frames,
    msgs: _Msgs,
    depth_encoding="16UC1",
    rgb_encoding="rgb8",
    compressed=False,
    depth_offset_ns=3_000_000,
    tf_after_s=0,
    depth_per_metre=1000,
    info_topic="/camera/color/camera_info",
):
    """(topic, msgtype, log_time, message) of a camera on a robot: colour, aligned depth, camera
    info, /tf (map -> base_link at every image and between, and once a second for ``tf_after_s``
    seconds after the last: a robot that records on once its camera stops) and /tf_static."""
    out = []
    t0 = frames[0].timestamp_ns
    static = [
        (t0, "base_link", "camera_link", T_BASE_LINK),
        (t0, "camera_link", CAMERA, T_LINK_OPTICAL),
    ]
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 1000, msgs.tf(static)))
    chain = T_BASE_LINK @ T_LINK_OPTICAL
    for f in frames:
        ns = f.timestamp_ns
        base = f.pose @ np.linalg.inv(chain)
        out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, msgs.tf([(ns, "map", "base_link", base)])))
        if compressed:
            out.append(
                (
                    "/camera/color/image_raw/compressed",
                    "sensor_msgs/msg/CompressedImage",
                    ns + 500,
                    msgs.compressed(ns, CAMERA, cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)),
                )
            )
        else:
            rgb = f.rgb if rgb_encoding == "rgb8" else cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)
            out.append(
                (
                    "/camera/color/image_raw",
                    "sensor_msgs/msg/Image",
                    ns + 500,
                    msgs.image(ns, CAMERA, rgb, rgb_encoding),
                )
            )
        dns = ns + depth_offset_ns
        if depth_encoding == "16UC1":
            mm = np.rint(f.depth * depth_per_metre).astype(np.uint16)
            depth = msgs.image(dns, CAMERA, mm, "16UC1")
        else:
            depth = msgs.image(dns, CAMERA, f.depth.astype(np.float32), "32FC1")
        out.append(
            ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", dns + 500, depth)
        )
        out.append(
            (
                info_topic,
                "sensor_msgs/msg/CameraInfo",
                ns + 600,
                msgs.info(ns, CAMERA, f.camera),
            )
        )
    last = frames[-1]
    for k in range(1, int(tf_after_s) + 1):
        ns = last.timestamp_ns + k * 1_000_000_000
        base = last.pose @ np.linalg.inv(chain)
        out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, msgs.tf([(ns, "map", "base_link", base)])))
    return sorted(out, key=lambda item: item[2])


def write_all(writer, msgs: _Msgs, items) -> None:
    """Writes ``(topic, msgtype, log_time, message)`` items with a rosbags writer."""
    conns = {}
    for topic, msgtype, log_time, msg in items:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=msgs.ts)
        writer.write(conns[topic], log_time, msg if isinstance(msg, bytes) else msgs.serialize(msg))


def write_rosbag2(path: Path, frames, storage: str = "mcap", **kw) -> Path:
    """A rosbag2 as Jazzy's recorder writes it (metadata version 9, definitions stored);
    ``storage="humble"`` rewrites an sqlite3 one into what Humble's writes (below)."""
    msgs = _Msgs(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Ros2Writer(path, version=9, storage_plugin=plugin) as writer:
        write_all(writer, msgs, robot_messages(frames, msgs, **kw))
    if storage == "humble":
        _as_humble(path)
    return path


def _as_humble(path: Path) -> None:
    """Humble's rosbag2_storage_default_plugins: sqlite3 schema version 3 (``topics`` without
    ``type_description_hash``, no ``message_definitions`` table) and metadata.yaml version 5
    without type hashes: the bag holds no message definition at all."""
    import sqlite3

    from ruamel.yaml import YAML

    (db,) = path.glob("*.db3")
    conn = sqlite3.connect(db)
    conn.executescript(
        """
        DROP TABLE message_definitions;
        CREATE TABLE topics3(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
          serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
        INSERT INTO topics3 SELECT id, name, type, serialization_format, offered_qos_profiles
          FROM topics;
        DROP TABLE topics;
        ALTER TABLE topics3 RENAME TO topics;
        UPDATE schema SET schema_version = 3, ros_distro = 'humble';
        """
    )
    conn.commit()
    conn.close()
    yaml = YAML(typ="safe")
    meta_path = path / "metadata.yaml"
    meta = yaml.load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = 5
    info.pop("ros_distro", None)
    info.pop("custom_data", None)
    for topic in info["topics_with_message_count"]:
        topic["topic_metadata"].pop("type_description_hash", None)
    with open(meta_path, "w") as f:
        yaml.dump(meta, f)


def write_rosbag1(path: Path, frames, **kw) -> Path:
    msgs = _Msgs(Stores.ROS1_NOETIC)
    with Ros1Writer(path) as writer:
        write_all(writer, msgs, robot_messages(frames, msgs, **kw))
    return path


def write_foxglove_mcap(path: Path, frames) -> Path:
    """A Foxglove-schema MCAP written by mcap-protobuf-support's own Writer."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    def ts(ns):
        return Timestamp(seconds=ns // 10**9, nanos=ns % 10**9)

    with open(path, "wb") as f:
        writer = Writer(f)
        for fr in frames:
            ns = fr.timestamp_ns
            q = quat(fr.pose)
            tf = FrameTransform(
                timestamp=ts(ns), parent_frame_id="world", child_frame_id="cam_optical_frame"
            )
            tf.translation.x, tf.translation.y, tf.translation.z = fr.pose[:3, 3]
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = q
            writer.write_message("/tf", tf, ns, ns)
            ok, buf = cv2.imencode(".png", cv2.cvtColor(fr.rgb, cv2.COLOR_RGB2BGR))
            assert ok
            writer.write_message(
                "/cam/color",
                CompressedImage(
                    timestamp=ts(ns), frame_id="cam_optical_frame", data=buf.tobytes(), format="png"
                ),
                ns,
                ns,
            )
            h, w = fr.depth.shape
            writer.write_message(
                "/cam/depth",
                RawImage(
                    timestamp=ts(ns + 2_000_000),
                    frame_id="cam_optical_frame",
                    width=w,
                    height=h,
                    encoding="32FC1",
                    step=4 * w,
                    data=fr.depth.astype("<f4").tobytes(),
                ),
                ns + 2_000_000,
                ns,
            )
            c = fr.camera
            writer.write_message(
                "/cam/calibration",
                CameraCalibration(
                    timestamp=ts(ns),
                    frame_id="cam_optical_frame",
                    width=c.width,
                    height=c.height,
                    K=[c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1],
                ),
                ns,
                ns,
            )
        writer.finish()
    return path
