"""The annotation channels of ``process`` (a public interface, see docs/OUTPUT.md).

Protobuf messages ``akfs.KeyframeFlag``, ``akfs.FrameError`` and ``akfs.Threshold`` are built
from a FileDescriptorProto here (no generated code, no protoc), and written with self-describing
FileDescriptorSet schemas like every other protobuf channel.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

KEYFRAME_TOPIC = "/akfs/keyframe"
ERROR_TOPIC = "/akfs/error"
THRESHOLD_TOPIC = "/akfs/threshold"
MASK_TOPIC = "/akfs/mask"
POSE_TOPIC = "/akfs/keyframe_pose"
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
