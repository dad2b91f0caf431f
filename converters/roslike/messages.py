"""One view of the messages every ROS-like log carries, whatever wrote it.

ROS 1 and ROS 2 messages (decoded by rosbags or mcap-ros2-support) and Foxglove protobuf messages
(decoded by mcap-protobuf-support) are mapped to the small records below by schema name, so the
readers share topic detection, image decoding, TF and pairing.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from akfs_log.errors import InputError
from akfs_log.frames import CameraModel, image_limit_text, max_image_bytes

from ..images.encoded import ImageMsg
from ..images.encodings import COLOR_LAYOUTS, DEPTH_LAYOUTS

IMAGE_SCHEMAS = {"sensor_msgs/msg/Image", "foxglove.RawImage"}
COMPRESSED_SCHEMAS = {"sensor_msgs/msg/CompressedImage", "foxglove.CompressedImage"}
VIDEO_SCHEMAS = {  # one access unit a message (:mod:`.video` decodes them)
    "foxglove.CompressedVideo",
    "foxglove_msgs/msg/CompressedVideo",
    "ffmpeg_image_transport_msgs/msg/FFMPEGPacket",
}
CALIBRATION_SCHEMAS = {"sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration"}
TF_SCHEMAS = {"tf2_msgs/msg/TFMessage", "foxglove.FrameTransform", "foxglove.FrameTransforms"}
POSE_SCHEMAS = {
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
    "foxglove.PoseInFrame",
    "foxglove.PosesInFrame",
}
COLOR_ENCODINGS = set(COLOR_LAYOUTS)
DEPTH_ENCODINGS = set(DEPTH_LAYOUTS)


def normalize_schema(name: str) -> str:
    """ROS 1 and ROS 2 spell types differently (``sensor_msgs/Image`` vs
    ``sensor_msgs/msg/Image``)."""
    if "/" in name and "/msg/" not in name:
        package, _, typ = name.partition("/")
        return f"{package}/msg/{typ}"
    return name


def stamp_ns(stamp) -> int:
    """ns of a ROS ``Time`` (sec/nanosec: rosbags decodes ROS 1's secs/nsecs to these names
    too) or a protobuf ``Timestamp`` (seconds/nanos)."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)


@dataclass(frozen=True)
class CalibrationMsg:
    stamp_ns: int
    frame_id: str
    width: int
    height: int
    K: tuple[float, ...]
    D: tuple[float, ...]
    distortion_model: str


DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # OpenCV's models; ROS: equidistant 4, plumb_bob 5,
# rational_polynomial 8


def camera_of(info: CalibrationMsg, where: str = "") -> CameraModel:
    """The pinhole camera (with its distortion, if any) of a camera info (``where``: its file
    and topic, for the errors); distortion coefficients of a count no model has, or that are not
    finite, and intrinsics no camera has (:class:`CameraModel`), are bad input."""
    said = f"{where + ': ' if where else ''}the camera info of frame {info.frame_id!r}"
    if not all(math.isfinite(v) for v in (*info.D, *info.K)):
        raise InputError(f"{said} has a NaN or infinite K or D")
    distorted = any(abs(v) > 0 for v in info.D)
    if distorted and len(info.D) not in DISTORTION_LENGTHS:
        raise InputError(
            f"{said} has {len(info.D)} distortion coefficients "
            f"({info.distortion_model or 'no model'}); plumb_bob has 5 (k1 k2 p1 p2 k3), "
            "equidistant 4, rational_polynomial 8 (OpenCV also takes 12 and 14)"
        )
    distortion = tuple(info.D[:5]) if distorted else None
    K = info.K
    try:
        return CameraModel(info.width, info.height, K[0], K[4], K[2], K[5], distortion)
    except InputError as exc:
        raise InputError(f"{said}: {exc}") from None


@dataclass(frozen=True)
class TransformMsg:
    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # x, y, z, w


@dataclass(frozen=True)
class PoseMsg:
    stamp_ns: int
    frame_id: str  # the frame the pose is expressed in (world-like)
    child_frame_id: str | None  # the body whose pose it is, when the message says
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


R = TypeVar("R")


def _converter(convert: Callable[[str, object], R]) -> Callable[..., R]:
    """``convert(schema, msg)`` as ``convert(schema, msg, where=None)``: a message that lacks a
    field its schema's name promises (a schema whose definition is empty or another type's) is
    refused as bad input, naming the field, and every refusal starts with ``where`` (the file,
    topic and log time) where given."""

    @functools.wraps(convert)
    def checked(schema: str, msg, where: str | None = None) -> R:
        head = f"{where}: " if where else ""
        try:
            return convert(schema, msg)
        except InputError as exc:
            raise InputError(f"{head}{exc}") from None
        except (AttributeError, TypeError) as exc:
            name = getattr(exc, "name", None)
            what = f"no field {name!r}" if name else f"a field of the wrong type ({exc})"
            raise InputError(
                f"{head}a {schema} message has {what}: its schema does not define a {schema}"
            ) from None

    return checked


def _header(msg) -> tuple[int, str]:
    return stamp_ns(msg.header.stamp), msg.header.frame_id


def _xyz(v) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


def _xyzw(q) -> tuple[float, float, float, float]:
    return float(q.x), float(q.y), float(q.z), float(q.w)


def _raw(stamp: int, frame: str, msg, endian: str | None) -> ImageMsg:
    """A raw image's fields, named alike by ``sensor_msgs/Image`` and ``foxglove.RawImage``
    (``endian``: the field that says big-endian, if the schema has one), read in this order."""
    return ImageMsg(
        stamp, frame, msg.encoding.lower(), False, int(msg.width), int(msg.height),
        int(msg.step), bool(getattr(msg, endian)) if endian else False, bytes(msg.data),
    )  # fmt: skip


@_converter
def as_image(schema: str, msg) -> ImageMsg:
    if schema == "sensor_msgs/msg/Image":
        return _raw(*_header(msg), msg, "is_bigendian")
    if schema == "foxglove.RawImage":
        return _raw(stamp_ns(msg.timestamp), msg.frame_id, msg, None)
    if schema == "sensor_msgs/msg/CompressedImage":
        stamp, frame = _header(msg)
        return ImageMsg(stamp, frame, msg.format.lower(), True, 0, 0, 0, False, bytes(msg.data))
    if schema == "foxglove.CompressedImage":
        return ImageMsg(
            stamp_ns(msg.timestamp), msg.frame_id, msg.format.lower(), True, 0, 0, 0, False,
            bytes(msg.data),
        )  # fmt: skip
    if schema in ("foxglove.CompressedVideo", "foxglove_msgs/msg/CompressedVideo"):
        return ImageMsg(
            stamp_ns(msg.timestamp), msg.frame_id, msg.format.lower(), True, 0, 0, 0, False,
            bytes(msg.data), video=True,
        )  # fmt: skip
    if schema == "ffmpeg_image_transport_msgs/msg/FFMPEGPacket":
        stamp, frame = _header(msg)
        return ImageMsg(
            stamp, frame, msg.encoding.lower(), True, int(msg.width), int(msg.height), 0, False,
            bytes(msg.data), video=True,
        )  # fmt: skip
    raise InputError(f"not an image schema: {schema}")


@_converter
def as_calibration(schema: str, msg) -> CalibrationMsg:
    if schema == "sensor_msgs/msg/CameraInfo":
        stamp, frame = _header(msg)
        k = getattr(msg, "k", None)
        k = k if k is not None else msg.K
        d = getattr(msg, "d", None)
        d = d if d is not None else msg.D
        return CalibrationMsg(
            stamp,
            frame,
            int(msg.width),
            int(msg.height),
            tuple(float(v) for v in k),
            tuple(float(v) for v in d),
            msg.distortion_model,
        )
    return CalibrationMsg(
        stamp_ns(msg.timestamp),
        msg.frame_id,
        int(msg.width),
        int(msg.height),
        tuple(float(v) for v in msg.K),
        tuple(float(v) for v in msg.D),
        msg.distortion_model,
    )


IMAGE_BEARING = IMAGE_SCHEMAS | COMPRESSED_SCHEMAS | VIDEO_SCHEMAS
_MESSAGE_HEADROOM = 1 << 16  # bytes of an image message beside its image: header, strings


def check_image_message(size: int, where: object) -> None:
    """Refuses an image message of ``size`` serialised bytes that could not hold an image
    within the image limit, before it is deserialised (each copy of 128 MiB of legal rows
    took as much again: 1.3 GB, then a MemoryError said as damage)."""
    if size > max_image_bytes() + _MESSAGE_HEADROOM:
        raise InputError(
            f"{where}: an image message of {size / 2**20:.0f} MiB, more than an image may "
            f"take (the image limit: {image_limit_text()}); refusing to read it"
        )


MAX_TRANSFORMS = 10_000  # in one TF message at most (robots publish tens; a whole tree, hundreds)


def check_transform_count(data: bytes, encoding: str, where: object) -> None:
    """Refuses a ``tf2_msgs/TFMessage`` whose serialised array declares more than
    :data:`MAX_TRANSFORMS` transforms, before it is deserialised into Python objects (250,000
    in one message took 600 MB and more). ``encoding``: ``cdr`` (its 4-byte encapsulation, then
    the array's uint32 length) or ``ros1`` (the length first)."""
    at = 4 if encoding == "cdr" else 0
    if len(data) < at + 4:
        return  # too short to say: the deserialiser reports it
    little = encoding != "cdr" or data[1] in (1, 3)  # CDR_LE, PL_CDR_LE
    count = int.from_bytes(data[at : at + 4], "little" if little else "big")
    if count > MAX_TRANSFORMS:
        raise InputError(
            f"{where}: a TF message declares {count} transforms (at most {MAX_TRANSFORMS} in "
            "one: robots publish tens); refusing to read it"
        )


@_converter
def as_transforms(schema: str, msg) -> list[TransformMsg]:
    if schema == "tf2_msgs/msg/TFMessage":
        return [
            TransformMsg(
                stamp_ns(t.header.stamp),
                t.header.frame_id,
                t.child_frame_id,
                _xyz(t.transform.translation),
                _xyzw(t.transform.rotation),
            )
            for t in msg.transforms
        ]
    items = msg.transforms if schema == "foxglove.FrameTransforms" else [msg]
    return [
        TransformMsg(
            stamp_ns(t.timestamp),
            t.parent_frame_id,
            t.child_frame_id,
            _xyz(t.translation),
            _xyzw(t.rotation),
        )
        for t in items
    ]


@_converter
def as_pose(schema: str, msg) -> PoseMsg:
    if schema == "geometry_msgs/msg/PoseStamped":
        stamp, frame = _header(msg)
        return PoseMsg(stamp, frame, None, _xyz(msg.pose.position), _xyzw(msg.pose.orientation))
    if schema == "geometry_msgs/msg/PoseWithCovarianceStamped":
        stamp, frame = _header(msg)
        p = msg.pose.pose
        return PoseMsg(stamp, frame, None, _xyz(p.position), _xyzw(p.orientation))
    if schema == "nav_msgs/msg/Odometry":
        stamp, frame = _header(msg)
        p = msg.pose.pose
        return PoseMsg(stamp, frame, msg.child_frame_id, _xyz(p.position), _xyzw(p.orientation))
    if schema == "geometry_msgs/msg/TransformStamped":
        stamp, frame = _header(msg)
        t = msg.transform
        return PoseMsg(stamp, frame, msg.child_frame_id, _xyz(t.translation), _xyzw(t.rotation))
    if schema == "foxglove.PoseInFrame":
        return PoseMsg(
            stamp_ns(msg.timestamp),
            msg.frame_id,
            None,
            _xyz(msg.pose.position),
            _xyzw(msg.pose.orientation),
        )
    if schema == "foxglove.PosesInFrame":
        if not msg.poses:
            raise InputError("foxglove.PosesInFrame message without poses")
        p = msg.poses[0]
        return PoseMsg(
            stamp_ns(msg.timestamp), msg.frame_id, None, _xyz(p.position), _xyzw(p.orientation)
        )
    raise InputError(f"not a pose schema: {schema}")
