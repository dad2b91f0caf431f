"""RealSense SDK recordings: what librealsense's ``rs2::recorder`` writes (the RealSense Viewer's
Record button, ``rs-record``, pyrealsense2's ``recorder``), read from its own source
(IntelRealSense/librealsense ``src/media/ros/ros_file_format.h``, ``ros_writer.cpp``) and from
files pyrealsense2 2.57 and 2.59 wrote:

* topics ``/device_<d>/sensor_<s>/<Stream>_<i>/...``: the images under ``image/data`` (ROS 1:
  ``sensor_msgs/Image``, Z16 depth as ``mono16``; 2.58+ rosbag2: ``image/data/compressedDepth``
  and ``image/data/compressed`` through image_transport's codecs), the intrinsics as a
  ``CameraInfo`` (``info/camera_info``; 2.58+: ``image/camera_info``);
* the extrinsic of each stream against the device's reference stream on ``tf/<ref>`` (ROS 1: a
  ``geometry_msgs/Transform``; 2.58+: a ``std_msgs/String``
  ``rotation=r0,...,r8;translation=x,y,z``). librealsense's ``rs2_extrinsics`` maps a point of
  the reference into the stream, ``p_stream = M p_ref + t``, with ``M`` stored column-major
  (``ros_file_format.h``: ``quat2rot``), so depth registers into colour with
  ``T_color_depth = E_color E_depth^-1``;
* the depth units (metres per Z16 step: 0.001 on a D4xx, 0.0001 on a D405) as the option
  ``/device_<d>/sensor_<s>/option/Depth_Units/value`` (``Float32``; 2.58+ a ``String``).

The recordings hold no trajectory: their poses come from RGB-D odometry (:mod:`.odometry`).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from akfs_log.errors import InputError, RoleError
from akfs_log.frames import CameraModel, quaternion_matrix

from ..geometry.registration import Registration
from ..images.encoded import ImageMsg
from ..interface.options import SourceOptions
from ..interface.source import LogReader, TopicInfo
from ..roslike.cameras import Camera, Roles, image_topic
from ..roslike.messages import CalibrationMsg, as_image, camera_of

STREAM = re.compile(r"^(/device_(\d+)/sensor_(\d+)/([A-Za-z]+)_(\d+))/(.+)$")
_IMAGES = ("image/data", "image/data/compressed", "image/data/compresseddepth")
_INFOS = ("info/camera_info", "image/camera_info")


@dataclass(frozen=True)
class Stream:
    """One stream of a recording: its topics (None: not recorded)."""

    prefix: str  # /device_0/sensor_1/Color_0
    device: int
    sensor: int
    kind: str  # Depth, Color, Infrared, ...
    image: str
    info: str | None
    extrinsic: str | None


@dataclass(frozen=True)
class Layout:
    """The colour and depth streams of a recording's first device, and its depth-units option."""

    color: Stream
    depth: Stream
    depth_units: str | None


def find_layout(topics: dict[str, TopicInfo]) -> Layout | None:
    """The RealSense layout of a log's topics, or None when it is not a RealSense recording
    (no ``Color`` and ``Depth`` stream with images on one device)."""
    found: dict[str, dict[str, str]] = {}
    for topic in topics:
        match = STREAM.match(topic)
        if match:
            found.setdefault(match.group(1), {})[match.group(6).lower()] = topic
    streams: list[Stream] = []
    for prefix, rest in sorted(found.items()):
        image = next((rest[k] for k in _IMAGES if k in rest), None)
        if image is None:
            continue
        match = STREAM.match(image)
        assert match is not None
        extrinsic = next((t for k, t in sorted(rest.items()) if k.startswith("tf/")), None)
        info = next((rest[k] for k in _INFOS if k in rest), None)
        kind = match.group(4)
        streams.append(
            Stream(prefix, int(match.group(2)), int(match.group(3)), kind, image, info, extrinsic)
        )
    for device in sorted({s.device for s in streams}):
        color = next((s for s in streams if s.device == device and s.kind == "Color"), None)
        depth = next((s for s in streams if s.device == device and s.kind == "Depth"), None)
        if color is not None and depth is not None:
            units = f"/device_{device}/sensor_{depth.sensor}/option/Depth_Units/value"
            return Layout(color, depth, units if units in topics else None)
    return None


def layout_agrees(layout: Layout, options: SourceOptions) -> bool:
    """Whether the role options leave the recording's own roles (unset, or naming the same
    topics: what ``process`` recorded of an earlier run)."""
    own = (
        (options.camera, f"/device_{layout.color.device}"),
        (options.rgb_topic, layout.color.image),
        (options.depth_topic, layout.depth.image),
        (options.camera_info_topic, layout.color.info),
    )
    return all(asked is None or asked.rstrip("/") == topic for asked, topic in own)


def _fields(text: str) -> dict[str, str]:
    """The ``key=value;key=value`` fields of a 2.58+ String message (extrinsics, metadata)."""
    return dict(part.split("=", 1) for part in text.split(";") if "=" in part)


def extrinsic_matrix(msg: object, where: str) -> np.ndarray:
    """The 4x4 ``E`` of a stream's ``tf/<ref>`` message: ``p_stream = E p_reference``."""
    if hasattr(msg, "rotation") and hasattr(msg, "translation"):  # geometry_msgs/Transform
        q, t = msg.rotation, msg.translation
        quat = np.array([q.x, q.y, q.z, q.w], np.float64)
        norm = float(np.linalg.norm(quat))
        if not (math.isfinite(norm) and abs(norm - 1) < 1e-3):
            raise InputError(f"{where}: the extrinsic's quaternion is not a unit quaternion")
        rotation = quaternion_matrix(quat / norm)
        translation = np.array([t.x, t.y, t.z], np.float64)
    else:  # std_msgs/String, 2.58+
        fields = _fields(str(getattr(msg, "data", "")))
        try:
            r = [float(v) for v in fields["rotation"].split(",")]
            translation = np.array([float(v) for v in fields["translation"].split(",")])
        except (KeyError, ValueError):
            raise InputError(
                f"{where}: not an extrinsic (expected rotation=9 numbers;translation=3 numbers)"
            ) from None
        if len(r) != 9 or translation.shape != (3,):
            raise InputError(f"{where}: an extrinsic needs 9 rotation and 3 translation values")
        rotation = np.array(r, np.float64).reshape(3, 3).T  # column-major, as rs2_extrinsics
    if not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
        raise InputError(f"{where}: the extrinsic is not finite")
    if np.abs(rotation @ rotation.T - np.eye(3)).max() > 1e-3 or np.linalg.det(rotation) < 0:
        raise InputError(f"{where}: the extrinsic's rotation is not a rotation")
    if np.abs(translation).max() > 10:
        raise InputError(f"{where}: an extrinsic of {np.abs(translation).max():g} m between "
                         "two streams of one camera is not a camera's")  # fmt: skip
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, translation
    return matrix


def depth_units(msg: object, where: str) -> float:
    """Metres per step of Z16 depth, from the Depth_Units option's message."""
    value = getattr(msg, "data", None)
    try:
        units = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{where}: depth units {value!r} are not a number") from None
    if not (math.isfinite(units) and 1e-9 <= units <= 1.0):
        raise InputError(f"{where}: depth units of {units!r} m are not a depth camera's")
    return units


def metadata_topics(layout: Layout, images: list[str]) -> dict[str, str]:
    """``{metadata topic: image topic}`` of those ``images`` whose frames' timestamps are in a
    2.58+ metadata String (``<stream>/image/metadata``): there the image's header stamp is the
    recorder's clock, the frame's own (device) timestamp only in its metadata."""
    out = {}
    for stream in (layout.color, layout.depth):
        compressed = stream.image.lower().endswith(("/compressed", "/compresseddepth"))
        if stream.image in images and compressed:
            out[f"{stream.prefix}/image/metadata"] = stream.image
    return out


def metadata_stamp(msg: object, where: str) -> int | None:
    """The frame timestamp (ns) of a 2.58+ metadata String
    (``Frame number=0;...;timestamp=1000.000000;...``, milliseconds), None without one."""
    text = getattr(msg, "data", None)
    if not isinstance(text, str):
        return None
    fields = _fields(text)
    try:
        ms = float(fields["timestamp"])
    except (KeyError, ValueError):
        return None
    if not (math.isfinite(ms) and 0 <= ms < 1e15):
        raise InputError(f"{where}: frame timestamp {fields['timestamp']!r} ms is not a time")
    return round(ms * 1e6)


def stamped_images(
    reader: LogReader, topics: list[str], layout: Layout
) -> Iterator[tuple[str, int, ImageMsg]]:
    """``(topic, log time, image)`` of ``topics`` in log order; a 2.58+ recording's images
    stamped with their frames' own (device) timestamps, from the metadata the recorder writes
    beside each at the same log time (2.57's: as they are)."""
    meta = metadata_topics(layout, topics)
    held: dict[str, tuple[int, ImageMsg]] = {}  # an image waiting for its metadata
    said: dict[str, tuple[int, int | None]] = {}  # metadata waiting for its image
    for topic, schema, log_time, msg in reader.messages([*topics, *meta]):
        where = f"{reader.path} {topic} at log time {log_time}"
        if topic in meta:
            image = meta[topic]
            stamp = metadata_stamp(msg, where)
            waiting = held.pop(image, None)
            if waiting is not None and waiting[0] == log_time:
                yield image, log_time, restamped(waiting[1], stamp)
            else:
                if waiting is not None:
                    yield image, *waiting
                said[image] = (log_time, stamp)
            continue
        img = as_image(schema, msg, where)
        if topic not in meta.values():
            yield topic, log_time, img
            continue
        known = said.pop(topic, None)
        if known is not None and known[0] == log_time:
            yield topic, log_time, restamped(img, known[1])
            continue
        if topic in held:  # its metadata never came: its own stamp
            yield topic, *held.pop(topic)
        held[topic] = (log_time, img)
    for topic, (log_time, img) in held.items():
        yield topic, log_time, img


def restamped(image: ImageMsg, stamp: int | None) -> ImageMsg:
    return image if stamp is None else dataclasses.replace(image, stamp_ns=stamp)


def units_scale(units: float) -> float:
    """Steps per metre of depth ``units`` m per step, as the readers take ``depth_scale``: the
    float32 the option is stored in rounded back to the decimal the SDK set (1e-4, 2.5e-4)."""
    return float(f"{1.0 / units:.6g}")


def realsense_roles(reader: LogReader, topics: dict[str, TopicInfo], layout: Layout) -> Roles:
    """The roles of a recording: its colour stream and the depth stream of the same device,
    registered into colour through the two streams' extrinsics (never taken as aligned: the
    recorder writes the sensors' own streams)."""
    color = image_topic(reader, topics[layout.color.image])
    depth = image_topic(reader, topics[layout.depth.image])
    for stream in (layout.color, layout.depth):
        if stream.info is None:
            raise RoleError(f"{reader.path}: {stream.prefix} has no camera info (intrinsics)")
    assert layout.color.info is not None and layout.depth.info is not None
    camera = Camera(
        f"/device_{layout.color.device}", color, depth, layout.color.info, layout.depth.info, False
    )
    return Roles(
        [camera],
        topics[color.topic],
        topics[depth.topic],
        topics[layout.color.info],
        topics[layout.depth.info],
        layout.color.prefix.lstrip("/"),
        layout.depth.prefix.lstrip("/"),
    )


def realsense_registration(
    depth_info: CalibrationMsg | None,
    color_camera: CameraModel,
    extrinsics: dict[str, np.ndarray],
    layout: Layout,
    where: str,
) -> Registration:
    """The depth stream registered into the colour camera with the recorded extrinsics."""
    missing = [s.prefix for s in (layout.color, layout.depth) if s.extrinsic not in extrinsics]
    if missing or depth_info is None:
        what = f"no extrinsic for {', '.join(missing)}" if missing else "no depth camera info"
        raise InputError(f"{where}: {what}: the depth cannot be registered into the colour camera")
    assert layout.color.extrinsic is not None and layout.depth.extrinsic is not None
    T_color_depth = extrinsics[layout.color.extrinsic] @ np.linalg.inv(
        extrinsics[layout.depth.extrinsic]
    )
    return Registration(camera_of(depth_info, where), color_camera, T_color_depth)


class Recording:
    """A RealSense SDK recording as the ROS-like stream reads it (a
    :class:`~akfs_log.converters.roslike.cameras.Layout`): its own roles, the extrinsics and
    depth units pass 1 collects, the depth registered with those, frames stamped by their
    metadata."""

    name = "a RealSense SDK recording"

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.extrinsics: dict[str, np.ndarray] = {}
        self.units: float | None = None

    @classmethod
    def find(cls, topics: dict[str, TopicInfo], options: SourceOptions) -> Recording | None:
        """The recording of a log with these topics; None when it is none, or when the options
        name other topics (it is read as any log then)."""
        layout = find_layout(topics)
        return cls(layout) if layout is not None and layout_agrees(layout, options) else None

    def roles(self, reader: LogReader, topics: dict[str, TopicInfo]) -> Roles:
        return realsense_roles(reader, topics, self.layout)

    def topics(self) -> list[str]:
        layout = self.layout
        extras = (layout.color.extrinsic, layout.depth.extrinsic, layout.depth_units)
        return [t for t in extras if t is not None]

    def take(self, topic: str, msg: object, where: str) -> None:
        if topic in (self.layout.color.extrinsic, self.layout.depth.extrinsic):
            self.extrinsics.setdefault(topic, extrinsic_matrix(msg, where))
        elif topic == self.layout.depth_units:
            self.units = self.units or depth_units(msg, where)

    def registration(
        self, depth_info: CalibrationMsg | None, camera: CameraModel, where: str
    ) -> Registration:
        return realsense_registration(depth_info, camera, self.extrinsics, self.layout, where)

    def depth_scale(self) -> float | None:
        return None if self.units is None else units_scale(self.units)

    def images(self, reader: LogReader, topics: list[str]) -> Iterator[tuple[str, int, ImageMsg]]:
        return stamped_images(reader, topics, self.layout)


LAYOUT = Recording.find  # the registry's hook (converters/__init__.py: ``layouts``)
