"""The annotation channels of ``process`` (a public interface, see docs/OUTPUT.md), in the
encoding of the log they annotate.

* Protobuf (Foxglove-schema, ROS 1 and TUM inputs): messages ``akfs.KeyframeFlag``,
  ``akfs.FrameError``, ``akfs.Threshold`` and (an offline plan's) ``akfs.PlanCost`` are built
  from a FileDescriptorProto here (no generated code, no protoc) and written with
  self-describing FileDescriptorSet schemas like every other protobuf channel; the mask is a
  ``foxglove.CompressedImage``, the keyframe pose a ``foxglove.PoseInFrame``.
* ROS 2 (a ``ros2``-profile MCAP or a rosbag2 input): CDR with ``ros2msg`` schemas, so that the
  output stays one serialization format as rosbag2 requires. The decision messages are
  ``akfs_msgs/msg/KeyframeFlag``, ``FrameError``, ``Threshold``, ``PlanCost`` with the same
  fields (their definitions: :data:`ROS2_DEFINITIONS`); the mask is a
  ``sensor_msgs/msg/CompressedImage``, the keyframe pose a ``geometry_msgs/msg/PoseStamped``.

Both are written through :class:`AnnotationChannels`; :func:`annotation_channels` picks one by
the MCAP profile. :class:`FrameRecord` is what a run keeps of each frame's decision, and
:class:`Annotator` writes the records' messages in log-time order as a copy of the log proceeds.
May import the frame model and the selection's decisions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from ..frames import matrix_quaternion
from ..selection.base import Decision

KEYFRAME_TOPIC = "/akfs/keyframe"
ERROR_TOPIC = "/akfs/error"
THRESHOLD_TOPIC = "/akfs/threshold"
MASK_TOPIC = "/akfs/mask"
CHANGE_TOPIC = "/akfs/change_mask"  # an offline plan's changed region of a dropped frame
POSE_TOPIC = "/akfs/keyframe_pose"
PLAN_TOPIC = "/akfs/plan"
TOPIC_PREFIX = "/akfs/"
METADATA_NAME = "akfs"

_F = descriptor_pb2.FieldDescriptorProto
_FIELDS = {
    "KeyframeFlag": [
        ("frame_index", _F.TYPE_INT64),
        ("timestamp", _F.TYPE_INT64),
        ("is_keyframe", _F.TYPE_BOOL),
        ("reference_keyframe_index", _F.TYPE_INT64),
        ("reason", _F.TYPE_STRING),
        ("rgb_log_time", _F.TYPE_INT64),
        ("depth_log_time", _F.TYPE_INT64),
    ],
    "FrameError": [
        ("frame_index", _F.TYPE_INT64),
        ("timestamp", _F.TYPE_INT64),
        ("error", _F.TYPE_DOUBLE),
        ("photo_error", _F.TYPE_DOUBLE),
        ("ssim_error", _F.TYPE_DOUBLE),
        ("mask_ratio", _F.TYPE_DOUBLE),
    ],
    "Threshold": [
        ("frame_index", _F.TYPE_INT64),
        ("timestamp", _F.TYPE_INT64),
        ("threshold", _F.TYPE_DOUBLE),
        ("adaptive_threshold", _F.TYPE_DOUBLE),
        ("window_mean", _F.TYPE_DOUBLE),
        ("window_std", _F.TYPE_DOUBLE),
        ("refractory", _F.TYPE_DOUBLE),
    ],
    "PlanCost": [
        ("frame_index", _F.TYPE_INT64),
        ("timestamp", _F.TYPE_INT64),
        ("is_keyframe", _F.TYPE_BOOL),
        ("cost", _F.TYPE_DOUBLE),
        ("previous_keyframe_index", _F.TYPE_INT64),
        ("next_keyframe_index", _F.TYPE_INT64),
        ("cost_with", _F.TYPE_DOUBLE),
        ("cost_without", _F.TYPE_DOUBLE),
        ("saving", _F.TYPE_DOUBLE),
        ("price", _F.TYPE_DOUBLE),
        ("change", _F.TYPE_DOUBLE),
    ],
}


def _build():
    proto = descriptor_pb2.FileDescriptorProto(
        name="akfs/annotations.proto", package="akfs", syntax="proto3"
    )
    for name, fields in _FIELDS.items():
        message = proto.message_type.add(name=name)
        for number, (field, kind) in enumerate(fields, start=1):
            message.field.add(name=field, number=number, type=kind, label=_F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"akfs.{name}"))
        for name in _FIELDS
    }


_CLASSES = _build()
KeyframeFlag = _CLASSES["KeyframeFlag"]
FrameError = _CLASSES["FrameError"]
Threshold = _CLASSES["Threshold"]
PlanCost = _CLASSES["PlanCost"]

_ROS2_TYPES = {_F.TYPE_INT64: "int64", _F.TYPE_DOUBLE: "float64", _F.TYPE_BOOL: "bool"}
_ROS2_TYPES[_F.TYPE_STRING] = "string"
ROS2_PACKAGE = "akfs_msgs"
ROS2_DEFINITIONS = {  # ros2msg text of the decision messages, field for field the protobuf ones
    f"{ROS2_PACKAGE}/msg/{name}": "".join(f"{_ROS2_TYPES[k]} {field}\n" for field, k in fields)
    for name, fields in _FIELDS.items()
}
ROS2_MASK, ROS2_POSE = "sensor_msgs/msg/CompressedImage", "geometry_msgs/msg/PoseStamped"


class AnnotationChannels:
    """Writes annotation messages into an MCAP writer (``mcap.writer.Writer`` or the chunk-copy
    writer), registering each schema and channel the first time it is used."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer

    def decision(self, topic: str, name: str, fields: dict[str, Any], log_time: int) -> None:
        """One of the decision messages (``name`` a key of ``_FIELDS``)."""
        raise NotImplementedError

    def mask(
        self, stamp_ns: int, frame_id: str, png: bytes, log_time: int, topic: str = MASK_TOPIC
    ) -> None:
        """A mask PNG on ``topic`` (the valid mask, or an offline plan's changed region)."""
        raise NotImplementedError

    def pose(self, stamp_ns: int, frame_id: str, pose: np.ndarray, log_time: int) -> None:
        """A camera-to-world 4x4 ``pose`` on :data:`POSE_TOPIC`."""
        raise NotImplementedError


def _position_quaternion(pose: np.ndarray) -> tuple[list[float], list[float]]:
    q = matrix_quaternion(pose[:3, :3])  # x, y, z, w
    return [float(v) for v in pose[:3, 3]], [float(v) for v in q]


class ProtobufAnnotations(AnnotationChannels):
    def __init__(self, writer: Any) -> None:
        super().__init__(writer)
        from .mcap_frames import ProtobufChannels

        self._channels = ProtobufChannels(writer)

    def decision(self, topic: str, name: str, fields: dict[str, Any], log_time: int) -> None:
        self._channels.write(topic, _CLASSES[name](**fields), log_time)

    def mask(
        self, stamp_ns: int, frame_id: str, png: bytes, log_time: int, topic: str = MASK_TOPIC
    ) -> None:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        from .mcap_frames import timestamp

        msg = CompressedImage(
            timestamp=timestamp(stamp_ns), frame_id=frame_id, data=png, format="png"
        )
        self._channels.write(topic, msg, log_time)

    def pose(self, stamp_ns: int, frame_id: str, pose: np.ndarray, log_time: int) -> None:
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

        from .mcap_frames import timestamp

        msg = PoseInFrame(timestamp=timestamp(stamp_ns), frame_id=frame_id)
        (x, y, z), (qx, qy, qz, qw) = _position_quaternion(pose)
        p = msg.pose
        p.position.x, p.position.y, p.position.z = x, y, z
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
        self._channels.write(POSE_TOPIC, msg, log_time)


class Ros2Annotations(AnnotationChannels):
    """CDR messages serialised with rosbags' typestore (ROS 2 Humble types plus
    :data:`ROS2_DEFINITIONS`); each schema is the type's ros2msg text with its dependencies, as
    rosbag2's MCAP storage writes it."""

    def __init__(self, writer: Any) -> None:
        super().__init__(writer)
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self._store = get_typestore(Stores.ROS2_HUMBLE)
        for name, text in ROS2_DEFINITIONS.items():
            self._store.register(get_types_from_msg(text, name))
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def _write(self, topic: str, typename: str, msg: Any, log_time: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            if typename not in self._schemas:
                text, _ = self._store.generate_msgdef(typename, ros_version=2)
                self._schemas[typename] = self.writer.register_schema(
                    typename, "ros2msg", text.encode()
                )
            channel = self._channels[topic] = self.writer.register_channel(
                topic, "cdr", self._schemas[typename], {}
            )
        data = bytes(self._store.serialize_cdr(msg, typename))
        self.writer.add_message(channel, log_time, data, log_time)

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self._store.types
        stamp = t["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def decision(self, topic: str, name: str, fields: dict[str, Any], log_time: int) -> None:
        typename = f"{ROS2_PACKAGE}/msg/{name}"
        self._write(topic, typename, self._store.types[typename](**fields), log_time)

    def mask(
        self, stamp_ns: int, frame_id: str, png: bytes, log_time: int, topic: str = MASK_TOPIC
    ) -> None:
        msg = self._store.types[ROS2_MASK](
            header=self._header(stamp_ns, frame_id),
            format="png",
            data=np.frombuffer(png, np.uint8),
        )
        self._write(topic, ROS2_MASK, msg, log_time)

    def pose(self, stamp_ns: int, frame_id: str, pose: np.ndarray, log_time: int) -> None:
        t = self._store.types
        (x, y, z), (qx, qy, qz, qw) = _position_quaternion(pose)
        msg = t[ROS2_POSE](
            header=self._header(stamp_ns, frame_id),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )
        self._write(POSE_TOPIC, ROS2_POSE, msg, log_time)


def annotation_channels(writer: Any, profile: str) -> AnnotationChannels:
    """CDR annotations for a ``ros2``-profile MCAP, protobuf for any other."""
    return Ros2Annotations(writer) if profile == "ros2" else ProtobufAnnotations(writer)


NO_INDEX = -1  # a frame index or reference keyframe index that is none


@dataclass
class FrameRecord:
    """What the copy needs of one frame (or of one colour message skipped before selection): its
    log times and topics, its decision, its keyframe pose and where its mask PNG is spooled."""

    frame_index: int
    stamp_ns: int
    rgb_topic: str | None
    rgb_log: int
    depth_topic: str | None
    depth_log: int | None
    decision: Decision | None  # None: skipped before selection
    reason: str
    pose: np.ndarray | None = None  # keyframes only
    mask_at: tuple[int, int] | None = None  # (offset, length) in the mask spool
    # an offline plan's cost of the frame, once settled, and the keyframe after it (dropped frames);
    # the fraction of it in its changed region, and where that region's mask PNG is spooled
    plan_cost: float | None = None
    next_keyframe: int = NO_INDEX
    change: float = 0.0
    change_at: tuple[int, int] | None = None

    def settle(self, cost: float, next_keyframe: int | None, change: float = 0.0) -> None:
        self.plan_cost = cost
        self.next_keyframe = NO_INDEX if next_keyframe is None else next_keyframe
        self.change = change


def write_record(
    channels: AnnotationChannels, record: FrameRecord, spool, camera_frame: str, world_frame: str
) -> None:
    """Writes the annotation messages of one record at its colour log time."""
    d, at = record.decision, record.rgb_log
    ref = (
        NO_INDEX if d is None or d.reference_keyframe_index is None else d.reference_keyframe_index
    )
    flag = {
        "frame_index": record.frame_index,
        "timestamp": record.stamp_ns,
        "is_keyframe": bool(d and d.is_keyframe),
        "reference_keyframe_index": ref,
        "reason": record.reason,
        "rgb_log_time": record.rgb_log,
        "depth_log_time": record.depth_log or 0,
    }
    channels.decision(KEYFRAME_TOPIC, "KeyframeFlag", flag, at)
    if d is None:
        return
    error = {
        "frame_index": d.frame_index,
        "timestamp": d.timestamp_ns,
        "error": d.error,
        "photo_error": d.photo_error,
        "ssim_error": d.ssim_error,
        "mask_ratio": d.mask_ratio,
    }
    channels.decision(ERROR_TOPIC, "FrameError", error, at)
    threshold = {
        "frame_index": d.frame_index,
        "timestamp": d.timestamp_ns,
        "threshold": d.threshold,
        "adaptive_threshold": d.adaptive_threshold,
        "window_mean": d.window_mean,
        "window_std": d.window_std,
        "refractory": d.refractory,
    }
    channels.decision(THRESHOLD_TOPIC, "Threshold", threshold, at)
    for topic, place in ((MASK_TOPIC, record.mask_at), (CHANGE_TOPIC, record.change_at)):
        if place is not None:
            offset, length = place
            spool.seek(offset)
            channels.mask(d.timestamp_ns, camera_frame, spool.read(length), at, topic)
    if d.is_keyframe and record.pose is not None:
        channels.pose(d.timestamp_ns, world_frame, record.pose, at)
    if record.plan_cost is not None:
        channels.decision(PLAN_TOPIC, "PlanCost", _plan_fields(record, d), at)


def _plan_fields(record: FrameRecord, d: Decision) -> dict[str, Any]:
    """An offline plan's message of one frame: its cost, the keyframes around it, and for a
    keyframe what keeping it saved (NaN for a dropped frame; inf where the keyframe is required)."""
    nan = float("nan")
    s = d.saving
    previous = d.reference_keyframe_index if s is None else s.previous
    after = record.next_keyframe if s is None else s.next
    return {
        "frame_index": d.frame_index,
        "timestamp": d.timestamp_ns,
        "is_keyframe": d.is_keyframe,
        "cost": record.plan_cost,
        "previous_keyframe_index": NO_INDEX if previous is None else previous,
        "next_keyframe_index": NO_INDEX if after is None else after,
        "cost_with": nan if s is None else s.cost_with,
        "cost_without": nan if s is None else s.cost_without,
        "saving": nan if s is None else s.saving,
        "price": nan if s is None else s.price,
        "change": record.change,
    }


class Annotator:
    """Writes the annotation messages of ``records`` (sorted by colour log time) in order, as
    far as the copy has got: what interleaves the annotations with a log's own messages."""

    def __init__(
        self,
        writer,
        profile: str,
        records: list[FrameRecord],
        spool,
        camera_frame: str,
        world_frame: str,
    ) -> None:
        self._channels = annotation_channels(writer, profile)
        self._records = iter(records)
        self._next = next(self._records, None)
        self._spool, self._frames = spool, (camera_frame, world_frame)

    def until(self, log_time: int | None) -> None:
        """Every record not yet written whose colour log time is <= ``log_time`` (None: all)."""
        while self._next is not None and (log_time is None or self._next.rgb_log <= log_time):
            write_record(self._channels, self._next, self._spool, *self._frames)
            self._next = next(self._records, None)
