"""``--keyframes-only`` of a video-coded colour topic: the kept frames re-encoded as images.

A video stream cannot simply lose frames: a P-frame decodes only from the frames before it. So
the kept colour is decoded (from the keyframe before each kept frame: :mod:`akfs_log.converters
.video`) and written as a lossless PNG ``CompressedImage`` on the same topic, at the video
message's log time, with its stamp and frame id: every kept frame decodes alone, with any image
reader, to exactly the input's decode (docs/OUTPUT.md says why PNG and what it costs).

May import converters and the frame model; never click or rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np

from ..converters.containers.mcap import decoder_factories, decoder_of
from ..converters.images.encoded import ImageMsg
from ..converters.images.video import VideoFrames
from ..converters.roslike import messages as m
from ..errors import ProcessingError
from .mcap_frames import ProtobufChannels, timestamp

ROS_FORMAT = "rgb8; png compressed bgr8"  # image_transport's compressed format string
PNG_LEVEL = 3  # zlib level (lossless at any): near the smallest for a fraction of 9's time


class KeptVideo:
    """The video messages of ``topic`` in (:meth:`add`, in log order), the PNG messages of the
    frames whose colour log times are in ``keep`` out, on a channel of the same topic in the
    input's message encoding (protobuf: ``foxglove.CompressedImage``; cdr and ros1:
    ``sensor_msgs/CompressedImage``)."""

    def __init__(self, writer: Any, topic: str, keep: set[int], where: object) -> None:
        self.writer, self.topic, self.keep = writer, topic, keep
        self._frames = VideoFrames(topic, where, _ignore, keep.__contains__)
        self._factories = decoder_factories(where)
        self._decoders: dict[int, Any] = {}
        self._channel: int | None = None
        self._encoding = ""
        self._protobuf: ProtobufChannels | None = None
        self._store: Any = None
        self.written = 0

    def add(self, schema: Any, channel: Any, message: Any) -> None:
        decode = self._decoders.get(channel.id)
        if decode is None:
            decode = self._decoders[channel.id] = decoder_of(self._factories, channel, schema)
            self._encoding = channel.message_encoding
        image = m.as_image(m.normalize_schema(schema.name), decode(message.data))
        self._frames.add(message.log_time, image)
        self._write(self._frames.ready())

    def finish(self) -> None:
        self._frames.finish()
        self._write(self._frames.ready(final=True))

    def _write(self, done: Iterator[tuple[str, int, ImageMsg]]) -> None:
        for _, log_time, image in done:
            if image.pixels is None or log_time not in self.keep:
                continue
            bgr = cv2.cvtColor(image.pixels, cv2.COLOR_RGB2BGR)
            ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
            if not ok:
                raise ProcessingError("PNG encoding of a kept video frame failed")
            self._message(image, png.tobytes(), log_time)
            self.written += 1

    def _message(self, image: ImageMsg, png: bytes, log_time: int) -> None:
        if self._encoding == "protobuf":
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

            if self._protobuf is None:
                self._protobuf = ProtobufChannels(self.writer)
            msg = CompressedImage(
                timestamp=timestamp(image.stamp_ns), frame_id=image.frame_id, data=png,
                format="png",
            )  # fmt: skip
            self._protobuf.write(self.topic, msg, log_time)
            return
        ros1 = self._encoding == "ros1"
        store, typename = self._ros_store(ros1)
        t = store.types
        stamp = t["builtin_interfaces/msg/Time"](
            sec=image.stamp_ns // 1_000_000_000, nanosec=image.stamp_ns % 1_000_000_000
        )
        header = (
            t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=image.frame_id)
            if ros1
            else t["std_msgs/msg/Header"](stamp=stamp, frame_id=image.frame_id)
        )
        msg = t[typename](header=header, format=ROS_FORMAT, data=np.frombuffer(png, np.uint8))
        data = store.serialize_ros1(msg, typename) if ros1 else store.serialize_cdr(msg, typename)
        assert self._channel is not None
        self.writer.add_message(self._channel, log_time, bytes(data), log_time)

    def _ros_store(self, ros1: bool) -> tuple[Any, str]:
        typename = "sensor_msgs/msg/CompressedImage"
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore

            self._store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
            text, _ = self._store.generate_msgdef(typename, ros_version=1 if ros1 else 2)
            name = "sensor_msgs/CompressedImage" if ros1 else typename
            schema = self.writer.register_schema(
                name, "ros1msg" if ros1 else "ros2msg", text.encode()
            )
            self._channel = self.writer.register_channel(
                self.topic, "ros1" if ros1 else "cdr", schema, {}
            )
        return self._store, typename


def _ignore(*_: object) -> None:
    """Frames pass 1 skipped are not kept: nothing to count again."""
