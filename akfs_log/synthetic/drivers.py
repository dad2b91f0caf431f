"""A rendered scene written as the logs camera drivers record: a ROS 2 MCAP or a ROS 1 bag laid
out as ``realsense2_camera`` (ROS 2 defaults: ``/camera/camera/...``) publishes, through
image_transport's ``compressed`` and ``compressedDepth`` or raw, with depth aligned to the colour
camera or from its own camera; or as ``usb_cam`` publishes a YUYV camera (with a depth image
registered to it). The renderer's truth (the colour view's RGB and depth, the camera poses) is
kept beside the log as a TUM folder ``<OUT>.truth``.

Messages are serialised by rosbags (CDR or ROS 1) and written with its rosbag2 MCAP storage or
its ROS 1 bag writer. Encoders follow image_transport_plugins' publishers:
``"<encoding>; jpeg compressed bgr8"`` colour; ``"<encoding>; compressedDepth png"`` depth with
the 12-byte ConfigHeader, 32FC1 quantised as ``q = A / d + B`` (``depth_max`` 10 m,
``depth_quantization`` 100, the publisher's defaults).

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import shutil
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError, ProcessingError
from ..frames import CameraModel, matrix_quaternion
from ..progress import NO_PROGRESS, Progress
from ..sinks.atomic import atomic_dir, atomic_file
from .scene import Renderer
from .video import LAYOUTS as VIDEO_LAYOUTS
from .video import VideoEncoder, millimetres, register_video_types, write_foxglove_log
from .writer import RenderedFolder

LAYOUTS = {
    "realsense": "realsense2_camera through image_transport: JPEG colour (compressed), aligned "
    "depth as compressedDepth png",
    "realsense-raw": "realsense2_camera raw: rgb8 colour, aligned 16UC1 depth",
    "realsense-unaligned": "realsense2_camera defaults: rgb8 colour, depth/image_rect_raw from "
    "the depth camera (15 mm baseline, its own intrinsics and 16:9 size) with its camera_info",
    "usb-yuyv": "usb_cam: yuv422_yuy2 colour, with a 16UC1 depth registered to it",
    **VIDEO_LAYOUTS,
}
BASELINE = 0.015  # m: the depth camera's optical centre, left of the colour camera's
DEPTH_MAX, DEPTH_QUANTIZATION = 10.0, 100.0  # compressed_depth_image_transport's defaults
OPTICAL = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # REP 103: link -> optical


@dataclass(frozen=True)
class DriverLog:
    """What to write: the layout, the depth encoding of ``compressedDepth`` (16UC1 or 32FC1), the
    JPEG quality, ROS 1 or 2, and the cameras' names (each a realsense namespace)."""

    layout: str = "realsense"
    depth_encoding: str = "16UC1"
    jpeg_quality: int = 90
    ros1: bool = False
    cameras: tuple[str, ...] = ("camera",)

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ConfigError(f"`layout` must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if self.depth_encoding not in ("16UC1", "32FC1"):
            raise ConfigError(
                f"`depth_encoding` must be 16UC1 or 32FC1, got {self.depth_encoding!r}"
            )
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"`jpeg_quality` must be within 1..100, got {self.jpeg_quality}")


def depth_camera_of(color: CameraModel) -> CameraModel:
    """The depth camera of the unaligned layout, shaped as a RealSense D435's 848x480 depth
    stream beside its colour camera: 16:9, a wider view (it covers the colour image) and about
    as many pixels per radian (5 % more), its principal point off the centre."""
    h = round(color.height * 1.125)
    w = round(h * 848 / 480)
    f = 1.05 * color.fy
    return CameraModel(w, h, f, f, (w - 1) / 2.0 + 0.7, (h - 1) / 2.0 - 0.4)


def compressed_depth(depth_m: np.ndarray, encoding: str) -> bytes:
    """``data`` of a ``compressedDepth png`` message (ConfigHeader + PNG)."""
    a = b = 0.0
    if encoding == "32FC1":
        z0, dmax = np.float32(DEPTH_QUANTIZATION), np.float32(DEPTH_MAX)
        qa = np.float32(z0 * (z0 + np.float32(1)))
        qb = np.float32(np.float32(1) - qa / dmax)
        d = np.where(depth_m > 0, depth_m, np.nan).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(d < dmax, qa / d + qb, 0)
        image = np.trunc(np.nan_to_num(q, nan=0.0)).astype(np.uint16)
        a, b = float(qa), float(qb)
    else:
        image = millimetres(depth_m)
        image[image > np.uint16(DEPTH_MAX * 1000)] = 0
    ok, png = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ProcessingError("PNG encoding of a depth image failed")
    return struct.pack("<iff", 0, a, b) + png.tobytes()


class _Messages:
    """Builds the messages with a rosbags typestore (ROS 2 Humble or ROS 1 Noetic)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:
            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        register_video_types(self.ts)
        self.t = self.ts.types
        self.encoders: dict[str, VideoEncoder] = {}  # a video layout's, by camera

    def header(self, ns: int, frame: str):
        stamp = self.t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def image(self, ns: int, frame: str, array: np.ndarray, encoding: str, step: int):
        h, w = array.shape[:2]
        data = np.frombuffer(np.ascontiguousarray(array).tobytes(), np.uint8)
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(ns, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=data,
        )

    def compressed(self, ns: int, frame: str, fmt: str, data: bytes):
        return self.t["sensor_msgs/msg/CompressedImage"](
            header=self.header(ns, frame), format=fmt, data=np.frombuffer(data, np.uint8)
        )

    def info(self, ns: int, frame: str, c: CameraModel):
        k = np.array([c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1], np.float64)
        p = np.array([c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0], np.float64)
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        fields = {
            "header": self.header(ns, frame),
            "height": c.height,
            "width": c.width,
            "distortion_model": "plumb_bob",
            "binning_x": 0,
            "binning_y": 0,
            "roi": roi,
        }
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = (np.zeros(5), k, np.eye(3).ravel(), p)
        fields.update(dict(zip(names, values, strict=True)))
        return self.t["sensor_msgs/msg/CameraInfo"](**fields)

    def tf(self, items: list[tuple[int, str, str, np.ndarray]]):
        t = self.t
        out = []
        for ns, parent, child, T in items:
            q = matrix_quaternion(T[:3, :3])
            tr = t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            out.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=self.header(ns, parent), child_frame_id=child, transform=tr
                )
            )
        return t["tf2_msgs/msg/TFMessage"](transforms=out)

    def serialize(self, msg) -> bytes:
        serialize = self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr
        return bytes(serialize(msg, msg.__msgtype__))


def _link_from(optical_offset_x: float) -> np.ndarray:
    """``T_link_optical`` of a sensor whose optical centre is ``optical_offset_x`` to the right
    (optical x) of the colour camera's, which sits on the link's origin."""
    T = np.eye(4)
    T[:3, :3] = OPTICAL
    T[:3, 3] = OPTICAL @ np.array([optical_offset_x, 0.0, 0.0])
    return T


def _messages(
    renderer: Renderer,
    spec: DriverLog,
    msgs: _Messages,
    truth: RenderedFolder,
    progress: Progress,
) -> Iterator[tuple[str, str, int, object]]:
    """``(topic, msgtype, log_time, message)`` of the whole log, in time order per frame."""
    color_cam = renderer.camera
    unaligned = spec.layout == "realsense-unaligned"
    depth_cam = depth_camera_of(color_cam) if unaligned else color_cam
    depth_renderer = (
        Renderer(renderer.scene, depth_cam, 1 + int(renderer.rng.integers(1 << 30)), renderer.noise)
        if unaligned
        else None
    )
    T_link_color, T_link_depth = _link_from(0.0), _link_from(-BASELINE)
    T_color_depth = np.linalg.inv(T_link_color) @ T_link_depth
    names = spec.cameras
    first = True
    for item in renderer:
        f = item.frame
        ns = f.timestamp_ns
        dns = round(item.depth_time * 1e9)
        truth.add(item)
        if first:
            static = []
            for name in names:
                static += [
                    (ns, f"{name}_link", f"{name}_color_optical_frame", T_link_color),
                    (ns, f"{name}_link", f"{name}_depth_optical_frame", T_link_depth),
                ]
            yield "/tf_static", "tf2_msgs/msg/TFMessage", ns - 1000, msgs.tf(static)
            first = False
        links = [(ns, "map", f"{n}_link", f.pose @ np.linalg.inv(T_link_color)) for n in names]
        yield "/tf", "tf2_msgs/msg/TFMessage", ns, msgs.tf(links)
        depth_m = f.depth
        if depth_renderer is not None:
            pose = f.pose @ T_color_depth
            t = float(renderer.scene.times[f.index])
            view = depth_renderer.render_view(pose, t)
            depth_m = depth_renderer.finish(f.index, t, pose, *view).frame.depth
        for name in names:
            yield from _camera(spec, msgs, name, f, ns, dns, depth_m, color_cam, depth_cam)
        progress.step()


def _camera(spec, msgs, name, f, ns, dns, depth_m, color_cam, depth_cam):
    color_frame = f"{name}_color_optical_frame"
    base = f"/{name}/{name}" if spec.layout != "usb-yuyv" else f"/{name}"
    if spec.layout == "usb-yuyv":
        yuyv = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2YUV_YUY2)
        image = msgs.image(ns, color_frame, yuyv, "yuv422_yuy2", 2 * f.rgb.shape[1])
        yield f"{base}/image_raw", "sensor_msgs/msg/Image", ns + 500, image
        yield (
            f"{base}/camera_info",
            "sensor_msgs/msg/CameraInfo",
            ns + 600,
            msgs.info(ns, color_frame, color_cam),
        )
        depth = msgs.image(dns, color_frame, millimetres(depth_m), "16UC1", 2 * f.rgb.shape[1])
        yield f"{base}/depth/image_raw", "sensor_msgs/msg/Image", dns + 500, depth
        return
    color_info = msgs.info(ns, color_frame, color_cam)
    yield f"{base}/color/camera_info", "sensor_msgs/msg/CameraInfo", ns + 600, color_info
    if spec.layout in ("ros2-h264", "ros2-ffmpeg"):
        yield _video(spec, msgs, name, f, ns, color_frame, base)
        depth = msgs.image(dns, color_frame, millimetres(depth_m), "16UC1", 2 * f.rgb.shape[1])
        yield f"{base}/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", dns + 500, depth
        topic = f"{base}/aligned_depth_to_color/camera_info"
        yield topic, "sensor_msgs/msg/CameraInfo", dns + 600, msgs.info(dns, color_frame, color_cam)
        return
    if spec.layout == "realsense":
        bgr = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
        if not ok:
            raise ProcessingError("JPEG encoding of a colour image failed")
        color = msgs.compressed(ns, color_frame, "rgb8; jpeg compressed bgr8", jpeg.tobytes())
        topic = f"{base}/color/image_raw/compressed"
        yield topic, "sensor_msgs/msg/CompressedImage", ns + 500, color
        fmt = f"{spec.depth_encoding}; compressedDepth png"
        depth = msgs.compressed(
            dns, color_frame, fmt, compressed_depth(depth_m, spec.depth_encoding)
        )
        topic = f"{base}/aligned_depth_to_color/image_raw/compressedDepth"
        yield topic, "sensor_msgs/msg/CompressedImage", dns + 500, depth
        topic = f"{base}/aligned_depth_to_color/camera_info"
        yield topic, "sensor_msgs/msg/CameraInfo", dns + 600, msgs.info(dns, color_frame, color_cam)
        return
    image = msgs.image(ns, color_frame, f.rgb, "rgb8", 3 * f.rgb.shape[1])
    yield f"{base}/color/image_raw", "sensor_msgs/msg/Image", ns + 500, image
    mm = millimetres(depth_m)
    if spec.layout == "realsense-raw":
        depth = msgs.image(dns, color_frame, mm, "16UC1", 2 * mm.shape[1])
        yield f"{base}/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", dns + 500, depth
        topic = f"{base}/aligned_depth_to_color/camera_info"
        yield topic, "sensor_msgs/msg/CameraInfo", dns + 600, msgs.info(dns, color_frame, color_cam)
        return
    depth_frame = f"{name}_depth_optical_frame"
    depth = msgs.image(dns, depth_frame, mm, "16UC1", 2 * mm.shape[1])
    yield f"{base}/depth/image_rect_raw", "sensor_msgs/msg/Image", dns + 500, depth
    info = msgs.info(dns, depth_frame, depth_cam)
    yield f"{base}/depth/camera_info", "sensor_msgs/msg/CameraInfo", dns + 600, info


def _video(spec, msgs, name, f, ns, color_frame, base):
    """One frame's H.264 access unit as foxglove_compressed_video_transport publishes it
    (``<base>/foxglove``), or as ffmpeg_image_transport does (``<base>/ffmpeg``)."""
    h, w = f.rgb.shape[:2]
    encoder = msgs.encoders.setdefault(name, VideoEncoder("h264", w, h))
    ((data, key, _),) = encoder.encode(f.rgb)  # zero latency: this frame's access unit
    payload = np.frombuffer(data, np.uint8)
    topic = f"{base}/color/image_raw"
    if spec.layout == "ros2-h264":
        stamp = msgs.header(ns, color_frame).stamp
        msg = msgs.t["foxglove_msgs/msg/CompressedVideo"](
            timestamp=stamp, frame_id=color_frame, data=payload, format="h264"
        )
        return f"{topic}/foxglove", "foxglove_msgs/msg/CompressedVideo", ns + 500, msg
    msg = msgs.t["ffmpeg_image_transport_msgs/msg/FFMPEGPacket"](
        header=msgs.header(ns, color_frame), width=w, height=h, encoding="libx264",
        pts=f.index, flags=1 if key else 0, is_bigendian=False, data=payload,
    )  # fmt: skip
    return f"{topic}/ffmpeg", "ffmpeg_image_transport_msgs/msg/FFMPEGPacket", ns + 500, msg


def write_driver_log(
    renderer: Renderer,
    out: Path,
    spec: DriverLog,
    seed: int,
    force: bool = False,
    progress: Progress = NO_PROGRESS,
) -> Path:
    """Writes ``out`` (a ROS 2 ``.mcap``, or with ``spec.ros1`` a ROS 1 ``.bag``) and the truth
    folder ``<out>.truth`` beside it; both appear whole or not at all."""
    out = Path(out)
    truth_dir = out.with_name(out.name + ".truth")
    msgs = _Messages(spec.ros1)
    with (
        atomic_file(out, force) as tmp,
        atomic_dir(truth_dir, force, f"akfs-log synth {renderer.scene.name}") as tmp_truth,
    ):
        truth = RenderedFolder(renderer, tmp_truth, seed)
        items = _messages(renderer, spec, msgs, truth, progress)
        if spec.layout.startswith("foxglove-"):
            if spec.ros1:
                raise ConfigError(f"the {spec.layout} layout is an MCAP: OUT must end in .mcap")
            write_foxglove_log(renderer, tmp, spec.layout.split("-")[1], truth, progress)
        elif spec.ros1:
            _write_bag(tmp, msgs, items)
        else:
            _write_mcap(tmp, msgs, items)
        truth.finish()
    return out


def _sorted(items) -> Iterator[tuple[str, str, int, object]]:
    """The messages of each frame in log-time order (frames arrive in order)."""
    batch: list = []
    for item in items:
        if item[0] == "/tf" and batch:
            yield from sorted(batch, key=lambda i: i[2])
            batch = []
        batch.append(item)
    yield from sorted(batch, key=lambda i: i[2])


def _write_all(writer, msgs: _Messages, items) -> None:
    connections: dict[str, object] = {}
    for topic, msgtype, log_time, msg in _sorted(items):
        if topic not in connections:
            connections[topic] = writer.add_connection(topic, msgtype, typestore=msgs.ts)
        writer.write(connections[topic], log_time, msgs.serialize(msg))


def _write_bag(path: Path, msgs: _Messages, items) -> None:
    from rosbags.rosbag1 import Writer

    path.unlink()  # the writer makes the file itself
    with Writer(path) as writer:
        _write_all(writer, msgs, items)


def _write_mcap(path: Path, msgs: _Messages, items) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    with tempfile.TemporaryDirectory(dir=path.parent, prefix=f".{path.name}.") as folder:
        bag = Path(folder) / "bag"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            _write_all(writer, msgs, items)
        shutil.move(str(next(bag.glob("*.mcap"))), path)
