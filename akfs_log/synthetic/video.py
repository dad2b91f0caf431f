"""A rendered scene written as video-coded logs: colour as H.264 or H.265 video (PyAV:
FFmpeg's libx264 / libx265, no B-frames, a keyframe every ``keyint`` frames with its parameter
sets, one access unit a message), 16-bit depth aligned to it.

* ``foxglove-h264`` / ``foxglove-h265``: an MCAP written by the Foxglove SDK itself
  (``foxglove.CompressedVideo``, ``RawImage`` 16UC1 depth, ``CameraCalibration``,
  ``FrameTransforms``; protobuf), as a robot logging with that SDK records;
* ``ros2-h264`` (``foxglove_msgs/msg/CompressedVideo``, as foxglove_compressed_video_transport
  publishes) and ``ros2-ffmpeg`` (``ffmpeg_image_transport_msgs/msg/FFMPEGPacket``, as
  ffmpeg_image_transport publishes): a rosbag2 MCAP laid out as realsense2_camera's aligned
  depth, written with rosbags (see :mod:`.drivers`).

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..frames import matrix_quaternion

LAYOUTS = {
    "foxglove-h264": "Foxglove SDK: foxglove.CompressedVideo H.264 colour, RawImage 16UC1 depth",
    "foxglove-h265": "Foxglove SDK: foxglove.CompressedVideo H.265 colour, RawImage 16UC1 depth",
    "ros2-h264": "rosbag2: foxglove_msgs/msg/CompressedVideo H.264 colour, aligned 16UC1 depth",
    "ros2-ffmpeg": "rosbag2: ffmpeg_image_transport FFMPEGPacket H.264 colour, aligned 16UC1 depth",
}
KEYINT = 15  # frames from one keyframe to the next
ENCODERS = {"h264": "libx264", "h265": "libx265"}

FOXGLOVE_COMPRESSED_VIDEO = """builtin_interfaces/Time timestamp
string frame_id
uint8[] data
string format
"""
FFMPEG_PACKET = """std_msgs/Header header
int32 width
int32 height
string encoding
uint64 pts
uint8 flags
bool is_bigendian
uint8[] data
"""


class VideoEncoder:
    """Frames in, access units out: one a frame, at once (``bframes`` > 0: in decoding order,
    held back by the encoder, as a B-frame stream is; for the tests)."""

    def __init__(
        self, codec: str, width: int, height: int, keyint: int = KEYINT, crf: int = 18,
        bframes: int = 0,
    ):  # fmt: skip
        import av

        if width % 2 or height % 2:
            raise ConfigError(f"video layouts need an even width and height, got {width}x{height}")
        self.codec = codec
        ctx: Any = av.CodecContext.create(ENCODERS[codec], "w")
        ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
        self._ctx = ctx
        self._ctx.time_base = Fraction(1, 30)
        if codec == "h264":
            self._ctx.options = {"bf": str(bframes), "g": str(keyint), "preset": "veryfast",
                                 "crf": str(crf)}  # fmt: skip
            extra = {"x264-params": "b-adapt=0"} if bframes else {"tune": "zerolatency"}
            self._ctx.options = {**self._ctx.options, **extra}  # b-adapt 0: always B-frames
        else:
            params = f"bframes=0:keyint={keyint}:min-keyint={keyint}:log-level=none"
            self._ctx.options = {"preset": "ultrafast", "crf": str(crf), "x265-params": params}
        self._pts = 0

    def encode(self, rgb: np.ndarray) -> list[tuple[bytes, bool, int]]:
        """``(access unit, keyframe, frame number)`` of what ``rgb`` completes (itself, without
        B-frames)."""
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self._pts
        self._pts += 1
        return [(bytes(p), bool(p.is_keyframe), int(p.pts)) for p in self._ctx.encode(frame)]

    def flush(self) -> list[tuple[bytes, bool, int]]:
        return [(bytes(p), bool(p.is_keyframe), int(p.pts)) for p in self._ctx.encode(None)]


def millimetres(depth_m: np.ndarray) -> np.ndarray:
    """16-bit depth in mm (0: none) of metres, as the drivers publish it."""
    return np.clip(np.rint(depth_m.astype(np.float64) * 1000.0), 0, 65535).astype(np.uint16)


def _stamp(ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(sec=ns // 10**9, nsec=ns % 10**9)


def write_foxglove_log(renderer, path: Path, codec: str, truth, progress, bframes: int = 0) -> None:
    """The Foxglove SDK layout into ``path`` (a new file); ``truth`` gets every rendered frame.
    Each access unit is logged when the encoder gives it, stamped with its own frame's time."""
    try:
        import foxglove
    except ImportError:
        raise ConfigError(
            "the foxglove-* layouts are written by the Foxglove SDK, which is not installed; "
            "pip install 'akfs-log[video-synth]'"
        ) from None
    from foxglove.channels import (
        CameraCalibrationChannel,
        CompressedVideoChannel,
        FrameTransformsChannel,
        RawImageChannel,
    )
    from foxglove.messages import (
        CameraCalibration,
        CompressedVideo,
        FrameTransform,
        FrameTransforms,
        Quaternion,
        RawImage,
        Vector3,
    )

    cam = renderer.camera
    ctx = foxglove.Context()  # channels of this file alone, not the SDK's global context
    encoder = VideoEncoder(codec, cam.width, cam.height, bframes=bframes)
    frame_id = "camera_optical"  # a CameraCalibration's frame: the optical frame by definition
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx) as writer:
        video = CompressedVideoChannel("/cam/color/video", context=ctx)
        depth = RawImageChannel("/cam/depth/image", context=ctx)
        calibration = CameraCalibrationChannel("/cam/color/calibration", context=ctx)
        tf = FrameTransformsChannel("/tf", context=ctx)
        k = [cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1]
        p = [cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0]
        stamps: dict[int, int] = {}  # frame number -> stamp, until its access unit is out
        for item in renderer:
            f = item.frame
            ns = f.timestamp_ns
            truth.add(item)
            q = matrix_quaternion(f.pose[:3, :3])
            t = f.pose[:3, 3]
            transform = FrameTransform(
                timestamp=_stamp(ns), parent_frame_id="world", child_frame_id=frame_id,
                translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            )  # fmt: skip
            tf.log(FrameTransforms(transforms=[transform]), log_time=ns)
            calibration.log(
                CameraCalibration(
                    timestamp=_stamp(ns), frame_id=frame_id, width=cam.width, height=cam.height,
                    distortion_model="plumb_bob", D=[0.0] * 5, K=k,
                    R=[1.0, 0, 0, 0, 1, 0, 0, 0, 1], P=p,
                ),
                log_time=ns + 100,
            )  # fmt: skip
            stamps[f.index] = ns
            for data, _, number in encoder.encode(f.rgb):
                at = stamps.pop(number)
                video.log(
                    CompressedVideo(timestamp=_stamp(at), frame_id=frame_id, data=data,
                                    format=codec),
                    log_time=ns + 500,  # when the encoder gave it
                )  # fmt: skip
            dns = round(item.depth_time * 1e9)
            mm = millimetres(f.depth)
            depth.log(
                RawImage(
                    timestamp=_stamp(dns), frame_id=frame_id, width=cam.width,
                    height=cam.height, encoding="16UC1", step=2 * cam.width, data=mm.tobytes(),
                ),
                log_time=dns + 500,
            )  # fmt: skip
            progress.step()
        for data, _, number in encoder.flush():
            at = stamps.pop(number)
            video.log(
                CompressedVideo(timestamp=_stamp(at), frame_id=frame_id, data=data, format=codec),
                log_time=ns + 600 + number,
            )
        writer.close()


def register_video_types(ts) -> None:
    """``foxglove_msgs/msg/CompressedVideo`` and ``FFMPEGPacket`` in a rosbags typestore."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    types.update(get_types_from_msg(FOXGLOVE_COMPRESSED_VIDEO, "foxglove_msgs/msg/CompressedVideo"))
    types.update(get_types_from_msg(FFMPEG_PACKET, "ffmpeg_image_transport_msgs/msg/FFMPEGPacket"))
    ts.register(types)
