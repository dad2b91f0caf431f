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
        # (alike akfs_log/synthetic/drivers.py's on purpose: the tests' writer stays apart from
        # the product's, so that the readers are judged against a writer they do not share)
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
        quats: dict[int, np.ndarray] = {}  # by the matrix: a burst of 30k shares one (1.5 s)
        for ns, parent, child, T in items:
            if id(T) not in quats:
                quats[id(T)] = quat(T)
            q = quats[id(T)]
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


def write_foxglove_mcap(path: Path, frames, frame: str = "cam_optical_frame") -> Path:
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
            tf = FrameTransform(timestamp=ts(ns), parent_frame_id="world", child_frame_id=frame)
            tf.translation.x, tf.translation.y, tf.translation.z = fr.pose[:3, 3]
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = q
            writer.write_message("/tf", tf, ns, ns)
            ok, buf = cv2.imencode(".png", cv2.cvtColor(fr.rgb, cv2.COLOR_RGB2BGR))
            assert ok
            writer.write_message(
                "/cam/color",
                CompressedImage(timestamp=ts(ns), frame_id=frame, data=buf.tobytes(), format="png"),
                ns,
                ns,
            )
            h, w = fr.depth.shape
            writer.write_message(
                "/cam/depth",
                RawImage(
                    timestamp=ts(ns + 2_000_000),
                    frame_id=frame,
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
                    frame_id=frame,
                    width=c.width,
                    height=c.height,
                    K=[c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1],
                ),
                ns,
                ns,
            )
        writer.finish()
    return path


def write_realsense(
    path: Path, color, depth, units, color_k, depth_k, rotation, translation
) -> Path:
    """A RealSense SDK recording written the way librealsense's recorder lays it out
    (src/media/ros/ros_file_format.h, ros_writer.cpp; and the files pyrealsense2 2.57 and 2.59
    wrote): ``.bag`` the ROS 1 generation (raw Image with 4 bytes after each, Transform
    extrinsics, Float32 options), ``.db3`` the rosbag2 one of 2.58+ (sqlite3 without
    metadata.yaml; image_transport's png and compressedDepth codecs, String info, extrinsics
    and options). Arguments as tests/realsense_recorder.py takes them."""
    import shutil
    import struct

    from transport_oracle import compressed_depth

    ros1 = Path(path).suffix == ".bag"
    msgs = _Msgs(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ts = msgs.ts
    if ros1:
        ts.register(
            get_types_from_msg(
                "uint32 fps\nstring encoding\nbool is_recommended", "realsense_msgs/msg/StreamInfo"
            )
        )
    t = ts.types
    Float32, String, UInt32 = (
        t["std_msgs/msg/Float32"],
        t["std_msgs/msg/String"],
        t["std_msgs/msg/UInt32"],
    )
    items = [("/file_version", "std_msgs/msg/UInt32", 0, UInt32(data=4))]
    E_depth = np.eye(4)
    E_color = np.eye(4)
    E_color[:3, :3], E_color[:3, 3] = rotation, translation
    streams = (
        ("/device_0/sensor_0/Depth_0", depth, depth_k, "mono16", "Z16", E_depth),
        ("/device_0/sensor_1/Color_0", color, color_k, "rgb8", "RGB8", E_color),
    )
    for prefix, images, k, encoding, rs_encoding, E in streams:
        h, w = images.shape[1:3]
        cam = type("K", (), dict(zip(("fx", "fy", "cx", "cy"), k, strict=True), width=w, height=h))
        if ros1:
            info = msgs.info(0, "", cam)
            info.distortion_model = "None"
            items += [
                (f"{prefix}/info", "realsense_msgs/msg/StreamInfo", 1,
                 t["realsense_msgs/msg/StreamInfo"](
                     fps=30, encoding=encoding, is_recommended=False)),
                (f"{prefix}/info/camera_info", "sensor_msgs/msg/CameraInfo", 1, info),
            ]  # fmt: skip
            q = quat(E)
            transform = msgs.Tr(
                translation=msgs.V3(x=E[0, 3], y=E[1, 3], z=E[2, 3]),
                rotation=msgs.Q(x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            items.append((f"{prefix}/tf/1", "geometry_msgs/msg/Transform", 1, transform))
        else:
            fx, fy, cx, cy = k
            text = f"width={w};height={h};fx={fx:g};ppx={cx:g};fy={fy:g};ppy={cy:g};model=None"
            rotation_text = ",".join(f"{v:.6f}" for v in E[:3, :3].T.ravel())  # column-major
            translation_text = ",".join(f"{v:.6f}" for v in E[:3, 3])
            items += [
                (f"{prefix}/info", "std_msgs/msg/String", 0,
                 String(data=f"encoding={rs_encoding};fps=30")),
                (f"{prefix}/camera_info", "std_msgs/msg/String", 0, String(data=text)),
                (f"{prefix}/tf/ref_1", "std_msgs/msg/String", 0,
                 String(data=f"rotation={rotation_text};translation={translation_text}")),
            ]  # fmt: skip
    option = "/device_0/sensor_0/option/Depth_Units/value"
    items.append(
        (option, "std_msgs/msg/Float32", 1, Float32(data=units))
        if ros1
        else (option, "std_msgs/msg/String", 0, String(data=f"{units:.6f}"))
    )
    for number in range(len(color)):
        device_ms = 1000.0 + number * 1000.0 / 30  # the device clock
        device_ns = round(device_ms * 1e6)
        for prefix, images, k, encoding, _, _ in streams:
            # the recorder's clock, which 2.58+ stamps the headers with: it writes as frames
            # come, here each colour frame nearer the next depth frame than its own
            log_ns = 1_000_000 + number * 33_000_000 + (25_000_000 if encoding == "rgb8" else 0)
            image = images[number]
            h, w = image.shape[:2]
            cam = type(
                "K", (), dict(zip(("fx", "fy", "cx", "cy"), k, strict=True), width=w, height=h)
            )
            if ros1:
                raw = bytes(msgs.serialize(msgs.image(device_ns, "1", image, encoding)))
                extra = struct.pack("<f", units if encoding == "mono16" else 0.0)
                items.append((f"{prefix}/image/data", "sensor_msgs/msg/Image", log_ns, raw + extra))
                continue
            frame = prefix.rsplit("/", 1)[1].split("_")[0]  # Depth, Color
            header = msgs.header(log_ns, frame)
            if encoding == "mono16":
                fmt, data = compressed_depth(image, "16UC1", depth_max=65.535)
                topic = f"{prefix}/image/data/compressedDepth"
            else:
                ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
                assert ok
                fmt, data, topic = (
                    "rgb8; png compressed bgr8",
                    buf.tobytes(),
                    f"{prefix}/image/data/compressed",
                )
            message = msgs.Compressed(header=header, format=fmt, data=np.frombuffer(data, np.uint8))
            items.append((topic, "sensor_msgs/msg/CompressedImage", log_ns, message))
            metadata = (
                f"Frame number={number};timestamp_domain=Hardware Clock;system_time=0.000000;"
                f"timestamp={device_ms:.6f};"
            )
            items.append((f"{prefix}/image/metadata", "std_msgs/msg/String", log_ns,
                          String(data=metadata)))  # fmt: skip
            items.append(
                (f"{prefix}/image/camera_info", "sensor_msgs/msg/CameraInfo", log_ns,
                 msgs.info(log_ns, frame, cam))
            )  # fmt: skip
    items.sort(key=lambda item: item[2])  # (stable: a metadata String after its image)
    if ros1:
        with Ros1Writer(path) as writer:
            write_all(writer, msgs, items)
        return path
    folder = Path(path).with_suffix(".bagdir")
    with Ros2Writer(folder, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        write_all(writer, msgs, items)
    (db,) = folder.glob("*.db3")
    shutil.move(db, path)  # the storage file alone, as 2.58+ records it
    shutil.rmtree(folder)
    return path
