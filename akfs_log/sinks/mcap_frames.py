"""Writes a frame stream as MCAP with Foxglove protobuf schemas (what ``convert`` produces).

Channels (frame ids: ``world`` and ``camera_optical_frame``):

* ``/camera/rgb`` ``foxglove.CompressedImage``: the original PNG/JPEG bytes when the source has
  them, else a lossless PNG.
* ``/camera/depth`` ``foxglove.RawImage`` ``16UC1``: the original 16-bit units; the channel's
  metadata ``depth_scale`` says how many units make a metre (1000 = mm, REP 118; 5000 = TUM).
* ``/camera/calibration`` ``foxglove.CameraCalibration`` with every rgb image.
* ``/tf`` ``foxglove.FrameTransform`` ``world -> camera_optical_frame`` at every rgb stamp.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.writer import register_schema

from .. import __version__
from ..errors import ProcessingError
from ..frames import Frame, matrix_quaternion
from ..progress import NO_PROGRESS, Progress

WORLD_FRAME = "world"
CAMERA_FRAME = "camera_optical_frame"
RGB_TOPIC, DEPTH_TOPIC = "/camera/rgb", "/camera/depth"
CALIBRATION_TOPIC, TF_TOPIC = "/camera/calibration", "/tf"
COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


MCAP_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}  # ours -> the chunk records' names


def compression_of(summary: Any) -> str:
    """The most common chunk compression of an MCAP's summary, in our names (zstd without
    chunks): what ``compression = input`` writes new chunks with."""
    names = {mcap: ours for ours, mcap in MCAP_COMPRESSION.items()}
    counts = Counter(i.compression for i in summary.chunk_indexes) if summary else Counter()
    return names.get(counts.most_common(1)[0][0], "zstd") if counts else "zstd"


def timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


class ProtobufChannels:
    """Registers one protobuf schema per message type and one channel per topic, lazily."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def write(
        self, topic: str, message, log_time: int, metadata: dict[str, str] | None = None
    ) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            name = type(message).DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = register_schema(self.writer, type(message))
            channel = self._channels[topic] = self.writer.register_channel(
                topic, "protobuf", self._schemas[name], metadata or {}
            )
        self.writer.add_message(channel, log_time, message.SerializeToString(), log_time)


def calibration_message(frame: Frame) -> CameraCalibration:
    c = frame.camera
    return CameraCalibration(
        timestamp=timestamp(frame.timestamp_ns),
        frame_id=CAMERA_FRAME,
        width=c.width,
        height=c.height,
        distortion_model="plumb_bob" if c.distortion else "",
        D=list(c.distortion or ()),
        K=[c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1],
        R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
        P=[c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0],
    )


def transform_message(frame: Frame) -> FrameTransform:
    q = matrix_quaternion(frame.pose[:3, :3])
    t = frame.pose[:3, 3]
    msg = FrameTransform(
        timestamp=timestamp(frame.timestamp_ns),
        parent_frame_id=WORLD_FRAME,
        child_frame_id=CAMERA_FRAME,
    )
    msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t)
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
    return msg


def rgb_message(frame: Frame) -> CompressedImage:
    encoded = frame.source.rgb_encoded if frame.source else None
    data, fmt = (encoded.data, encoded.encoding) if encoded else (b"", "")
    if not data or fmt not in ("png", "jpeg", "jpg"):
        ok, buf = cv2.imencode(".png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ProcessingError(f"frame {frame.index}: PNG encoding failed")
        data, fmt = buf.tobytes(), "png"
    return CompressedImage(
        timestamp=timestamp(frame.timestamp_ns),
        frame_id=CAMERA_FRAME,
        data=data,
        format="jpeg" if fmt == "jpg" else fmt,
    )


def depth_units(frame: Frame) -> tuple[np.ndarray, float]:
    """The 16-bit depth to write and its units per metre: the source's own when it has them."""
    units = frame.source.depth_units if frame.source else None
    scale = frame.source.depth_scale if frame.source else None
    if units is not None and scale:
        return np.ascontiguousarray(units, np.uint16), float(scale)
    mm = np.nan_to_num(frame.depth, nan=0.0) * 1000.0
    return np.clip(np.rint(mm), 0, 65535).astype(np.uint16), 1000.0


def depth_message(units: np.ndarray, stamp_ns: int) -> RawImage:
    h, w = units.shape
    return RawImage(
        timestamp=timestamp(stamp_ns),
        frame_id=CAMERA_FRAME,
        width=w,
        height=h,
        encoding="16UC1",
        step=2 * w,
        data=units.astype("<u2").tobytes(),
    )


class FrameMcapWriter:
    """Writes frames into an open binary stream; call :meth:`finish` once at the end."""

    def __init__(self, stream: IO[bytes], compression: str, chunk_size: int) -> None:
        self.writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
        self.writer.start(profile="", library=f"akfs-log {__version__}")
        self.channels = ProtobufChannels(self.writer)
        self._depth_scale: float | None = None

    def write(self, frame: Frame) -> None:
        src = frame.source
        rgb_log = src.rgb_log_time if src and src.rgb_log_time is not None else frame.timestamp_ns
        depth_log = src.depth_log_time if src and src.depth_log_time is not None else rgb_log
        depth_stamp = (src.depth_stamp_ns if src else None) or depth_log
        units, scale = depth_units(frame)
        if self._depth_scale is None:
            self._depth_scale = scale
        elif scale != self._depth_scale:
            raise ProcessingError(
                f"frame {frame.index}: depth scale changed from {self._depth_scale} to {scale}"
            )
        w = self.channels.write
        w(TF_TOPIC, transform_message(frame), rgb_log)
        w(CALIBRATION_TOPIC, calibration_message(frame), rgb_log)
        w(RGB_TOPIC, rgb_message(frame), rgb_log)
        w(
            DEPTH_TOPIC,
            depth_message(units, depth_stamp),
            depth_log,
            {"depth_scale": f"{scale:g}"},
        )

    def finish(self, metadata: dict[str, str] | None = None) -> None:
        if metadata:
            self.writer.add_metadata("akfs-convert", metadata)
        self.writer.finish()


def write_frames(
    frames: Iterable[Frame],
    out: Path,
    compression: str,
    chunk_size: int,
    progress: Progress = NO_PROGRESS,
    metadata: dict[str, str] | None = None,
) -> int:
    """Writes ``frames`` to ``out`` (a path the caller made atomic); returns the frame count."""
    n = 0
    with open(out, "wb") as stream:
        writer = FrameMcapWriter(stream, compression, chunk_size)
        for frame in frames:
            writer.write(frame)
            n += 1
            progress.step()
        writer.finish(metadata)
    return n
