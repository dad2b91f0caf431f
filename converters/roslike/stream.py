"""The logic every ROS-like log shares (MCAP with ROS 2 or Foxglove schemas, ROS 1 bags, rosbag2):
topic roles, TF or pose-topic poses, rgb/depth pairing by header stamp. A format module only
supplies a :class:`LogReader`: the topics with their schemas and counts, and decoded messages.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections import Counter
from collections.abc import Callable, Iterator

import numpy as np

from akfs_log.errors import InputError, RoleError
from akfs_log.frames import CameraModel, Frame, SourceRef

from ..geometry.odometry import PLACEHOLDER, stream_key, with_estimated_poses
from ..geometry.registration import Registration
from ..images import decode
from ..images.encoded import ImageMsg
from ..images.video import decoded_stream
from ..interface.options import SourceOptions, Window, said_depth_scale
from ..interface.source import (
    FrameSource,
    LogReader,
    dct_reduction,
    decoded_in_order,
    reduced_frame,
    whole_size,
)
from . import messages as m
from .cameras import FindLayout, Layout, choose_roles
from .described import describe
from .pairing import Pair, pair_images, rates
from .tf import TfBuffer, add_transforms, registration_for

log = logging.getLogger(__name__)


class RosLikeSource(FrameSource):
    """Frames of a ROS-like log; see the module docstring."""

    def __init__(
        self, reader: LogReader, options: SourceOptions, layouts: tuple[FindLayout, ...] = ()
    ) -> None:
        self.reader = reader
        self.options = options
        self.layouts = layouts  # the devices' own layouts the log may be in (cameras.Layout)
        self.format_name = reader.format_name
        # earlier annotations of akfs-log (a re-processed file) are not inputs
        self._topics = {t.topic: t for t in reader.topics() if not t.topic.startswith("/akfs/")}
        self._reset_skips()
        self._roles()
        self._load_poses_and_calibration()

    # --- topic roles -------------------------------------------------------------------------
    def _roles(self) -> None:
        o = self.options
        found = (find(self._topics, o) for find in self.layouts)
        self.layout: Layout | None = next((f for f in found if f is not None), None)
        if self.layout is not None:  # (a RealSense SDK recording, say)
            roles = self.layout.roles(self.reader, self._topics)
        else:
            roles = choose_roles(self.reader, self._topics, o)
        self.cameras, self.rgb, self.depth = roles.cameras, roles.rgb, roles.depth
        self.calibration, self.depth_calibration = roles.calibration, roles.depth_calibration
        self.camera_frame, self.depth_frame = roles.camera_frame, roles.depth_frame

    # --- poses and calibration (pass 1) ------------------------------------------------------
    def _load_poses_and_calibration(self) -> None:
        o = self.options
        tf_topics = [t.topic for t in self._topics.values() if t.schema in m.TF_SCHEMAS]
        pose_topics = [t for t in self._topics.values() if t.schema in m.POSE_SCHEMAS]
        wanted = list(tf_topics)
        if o.pose_topic:
            wanted.append(o.pose_topic)
        if self.calibration is not None:
            wanted.append(self.calibration.topic)
        if self.depth_calibration is not None:
            wanted.append(self.depth_calibration.topic)
        layout = self.layout
        own = set(layout.topics()) if layout is not None else set()
        wanted += layout.topics() if layout is not None else []
        self.tf = TfBuffer()
        poses: list[m.PoseMsg] = []
        self._calibration_msg: m.CalibrationMsg | None = None
        depth_calibration: m.CalibrationMsg | None = None
        for topic, schema, log_time, msg in self.reader.messages(wanted, sparse=True):
            where = f"{self.reader.path} {topic} at log time {log_time}"
            if topic in own:
                assert layout is not None
                layout.take(topic, msg, where)
            elif schema in m.TF_SCHEMAS and topic != o.pose_topic:
                # with a pose topic, only the static TF is used (the pose replaces the dynamic TF)
                add_transforms(self.tf, topic, schema, msg, where, static_only=bool(o.pose_topic))
            elif topic == o.pose_topic:
                poses.append(m.as_pose(schema, msg, where))
            elif (
                self._calibration_msg is None
                and self.calibration
                and topic == self.calibration.topic
            ):
                self._calibration_msg = m.as_calibration(schema, msg, where)
            elif (
                depth_calibration is None
                and self.depth_calibration
                and topic == self.depth_calibration.topic
            ):
                depth_calibration = m.as_calibration(schema, msg, where)
        self.tf.check_loops(self.reader.path)
        in_tf = bool(self.camera_frame) and self.camera_frame in self.tf.frames
        moving_tf = in_tf and not self.tf.is_static_chain(
            self.tf.root_of(self.camera_frame), self.camera_frame
        )
        self.estimated = False
        if o.poses == "odometry":
            self._estimate("asked for (`poses` odometry)")
        elif o.pose_topic:
            self._pose_source_from_topic(poses)
        elif len(pose_topics) == 1 and not moving_tf:
            # the camera hangs off a static TF tree only: the one pose topic moves it
            self.options = dataclasses.replace(o, pose_topic=pose_topics[0].topic)
            self._load_poses_and_calibration()
            return
        elif moving_tf:
            self.world_frame = (o.world_frame or self.tf.root_of(self.camera_frame)).lstrip("/")
            self.tf.chain(self.world_frame, self.camera_frame)  # raises when not connected
            self.pose_source = (
                f"TF {' -> '.join(self.tf.chain(self.world_frame, self.camera_frame))}"
            )
        elif pose_topics or self.tf.moves:  # a trajectory the camera is not connected to
            found = (
                f"pose topics: {', '.join(t.topic for t in pose_topics)}"
                if pose_topics
                else "the TF moves other frames"
            )
            raise RoleError(
                f"{self.reader.path}: the camera frame {self.camera_frame!r} is not in the "
                f"moving TF tree ({found}); pass `camera_frame` or `pose_topic`, or `poses` "
                "odometry to estimate the poses"
            )
        elif in_tf:  # a static TF tree is no trajectory
            root = self.tf.root_of(self.camera_frame)
            chain = " -> ".join(self.tf.chain(root, self.camera_frame))
            self._estimate(f"the TF {chain} is static: no trajectory")
        elif self.layout is not None:
            self._estimate(f"{self.layout.name} holds no trajectory")
        else:
            self._estimate(f"the camera frame {self.camera_frame!r} is in no TF or pose topic")
        if not (self.estimated or self.layout or self._optical()):
            log.warning(
                "camera frame %r is not an optical frame (REP 103: z forward, x right, "
                "y down); poses are taken as given",
                self.camera_frame,
            )
        self.camera = self._camera_model()
        self._color_size: tuple[int, ...] | None = None  # the first colour image's (h, w)
        if layout is not None:
            assert self.camera is not None, "a layout's roles come with the camera info"
            where = f"{self.reader.path}: {self.depth.topic}"
            self.registration: Registration | None = layout.registration(
                depth_calibration, self.camera, where
            )
        else:
            self.registration = self._registration(depth_calibration)
        if self.registration is not None:
            self.registration.footprint = o.registration != "point"

    def _optical(self) -> bool:
        """Whether the camera frame is an optical one: named so (REP 103), or the frame of a
        Foxglove CameraCalibration, which that schema defines as the optical frame."""
        c, info = self._calibration_msg, self.calibration
        foxglove = info is not None and info.schema == "foxglove.CameraCalibration"
        own = c is not None and c.frame_id.lstrip("/") == self.camera_frame
        return self.camera_frame.endswith("optical_frame") or (foxglove and own)

    def _estimate(self, why: str) -> None:
        """Poses from RGB-D odometry (:mod:`.odometry`), the first camera the world."""
        self.estimated = True
        self.world_frame = "odometry"
        self.pose_source = f"estimated by RGB-D odometry ({why})"
        if self.options.poses != "odometry":
            log.info("%s: %s; the poses are estimated by RGB-D odometry", self.reader.path, why)

    def _pose_source_from_topic(self, poses: list[m.PoseMsg]) -> None:
        o = self.options
        if not poses:
            raise InputError(f"{self.reader.path}: pose topic {o.pose_topic} has no messages")
        world = poses[0].frame_id.lstrip("/") or "world"
        body = (poses[0].child_frame_id or self.camera_frame or "camera").lstrip("/")
        for p in poses:
            self.tf.add(
                world,
                body,
                p.stamp_ns,
                p.translation,
                p.rotation,
                where=f"{self.reader.path} {o.pose_topic}",
            )
        self.world_frame = (o.world_frame or world).lstrip("/")
        if body != self.camera_frame and self.camera_frame:
            try:
                self.tf.chain(body, self.camera_frame)
            except InputError:
                raise InputError(
                    f"{self.reader.path}: {o.pose_topic} gives the pose of {body!r}, and no static "
                    f"TF connects it to the camera frame {self.camera_frame!r}"
                ) from None
            self.pose_source = (
                f"{o.pose_topic} ({world} -> {body}) + static TF "
                f"{' -> '.join(self.tf.chain(body, self.camera_frame))}"
            )
        else:
            self.camera_frame = body
            self.pose_source = f"{o.pose_topic} ({world} -> {body})"

    def _camera_model(self) -> CameraModel | None:
        o = self.options
        if o.intrinsics is not None:
            self.intrinsics_source = "the intrinsics option"
            return None  # the size comes with the first image
        c, topic = self._calibration_msg, self.calibration.topic if self.calibration else "?"
        if c is None:
            raise InputError(f"{self.reader.path}: camera-info topic {topic} has no messages")
        self.intrinsics_source = topic
        return m.camera_of(c, f"{self.reader.path} {topic}")

    def _registration(self, c: m.CalibrationMsg | None) -> Registration | None:
        """How depth from its own camera is registered into the colour camera (None: the
        depth is aligned already)."""
        if self.depth_calibration is None:
            return None
        if self.camera is None:
            raise RoleError(
                f"{self.reader.path}: {self.depth.topic} is not registered to the colour camera; "
                "registering it needs the colour camera's info, not `intrinsics`"
            )
        color = self._calibration_msg.frame_id if self._calibration_msg else ""
        where = f"{self.reader.path}: {self.depth.topic}"
        return registration_for(
            c, self.depth_calibration.topic, self.depth_frame, self.camera,
            color or self.camera_frame, self.tf, where,
        )  # fmt: skip

    # --- the frame stream (pass 2) -----------------------------------------------------------
    def length(self) -> int | None:
        return min(self.rgb.count or 0, self.depth.count or 0) or None

    def pose_span(self) -> tuple[int, int] | None:
        if self.estimated:
            return None
        try:
            return self.tf.span(self.world_frame, self.camera_frame)
        except InputError:
            return None

    def _depth_scale(self) -> float | None:
        if self.options.depth_scale:
            return self.options.depth_scale
        own = self.layout.depth_scale() if self.layout is not None else None
        if own is not None:  # (a RealSense recording's Depth_Units option)
            return own
        return said_depth_scale(
            dict(self.depth.metadata), f"{self.reader.path}: {self.depth.topic}"
        )

    def pairs(self) -> Iterator[Pair]:
        """``((rgb log time, rgb), (depth log time, depth))`` pairs by header stamp
        (:func:`.pairing.pair_images`); each topic's stamps counted for its rate."""
        topics = [self.rgb.topic, self.depth.topic]
        self._stamps = {topic: [0, 0, 0] for topic in topics}  # first, last, count
        images = self._images(topics)
        if self.rgb.schema in m.VIDEO_SCHEMAS:  # decoded here, in order (a chain of frames)
            wanted = self._wanted()
            images = decoded_stream(
                images, self.rgb.topic, self.reader.path, self._skip,
                None if wanted is None else wanted.__contains__,
            )  # fmt: skip
        max_diff = round(self.options.max_time_diff * 1e9)
        return pair_images(
            images, self.rgb.topic, max_diff, self._skip, self.reader.path, self._stamps
        )

    def _images(self, topics: list[str]) -> Iterator[tuple[str, int, ImageMsg]]:
        """``(topic, log time, image)`` of ``topics`` in log order."""
        if self.layout is not None:
            yield from self.layout.images(self.reader, topics)
            return
        for topic, schema, log_time, msg in self.reader.messages(topics):
            where = f"{self.reader.path} {topic} at log time {log_time}"
            yield topic, log_time, m.as_image(schema, msg, where)

    def preview(self) -> tuple[int, Counter]:
        """What ``process`` would yield and skip, in the range asked for (an empty one is a
        ConfigError, as for ``process``); the first frame is decoded and checked as ``process``
        checks every frame (sizes, registration, calibration), the others are only counted."""
        self._reset_skips()
        n, scale = 0, self._depth_scale()
        for index, ((rgb_log, rgb), (depth_log, depth)), pose in self._windowed():
            if n == 0:
                self._frame(index, pose, scale, rgb_log, rgb, depth_log, depth)
            n += 1
        return n, Counter(self._skipped)

    def stamp_rates(self) -> dict[str, float]:
        """The rate of the colour and depth topics by their header stamps, over what the last
        pass read (log times bunch where a recorder buffers: they tell the rate badly)."""
        return rates(getattr(self, "_stamps", {}))

    def _windowed(self) -> Iterator[tuple[int, Pair, np.ndarray]]:
        """``(index, pair, pose)`` of each colour and depth pair in the range with a pose; those
        in it without one are skipped (:class:`~.options.Window`)."""

        def stamp_of(pair: Pair) -> int:
            return pair[0][1].stamp_ns

        def pose_of(pair: Pair) -> tuple[np.ndarray | None, str]:
            if self.estimated:  # (a placeholder: the odometry puts the pose in)
                return PLACEHOLDER, ""
            found = self.tf.lookup(self.world_frame, self.camera_frame, stamp_of(pair))
            return found, "no pose at image stamp"

        def skip(pair: Pair, reason: str) -> None:
            self._skip(reason, self.rgb.topic, pair[0][0], stamp_of(pair))

        window = Window(self.options.start, self.options.end)
        return window.frames(self.pairs(), stamp_of, pose_of, skip, self.reader.path)

    def __iter__(self) -> Iterator[Frame]:
        """Messages are read and paired here, the images decoded on both cores, in order."""
        frames = decoded_in_order(self._frame_jobs())
        if not self.estimated:
            return frames
        o = self.options
        key = stream_key(
            self.reader.path, self.rgb.topic, self.depth.topic, self._depth_scale(), o.start,
            o.end, o.max_time_diff, o.intrinsics, self.reduced_width,
        )  # fmt: skip
        return with_estimated_poses(frames, key)

    def _wanted(self) -> frozenset[int] | None:
        """The colour log times of the frames to decode (None: all; the odometry needs all)."""
        return None if self.estimated else self.wanted_rgb_log_times

    def _frame_jobs(self) -> Iterator[Callable[[], Frame]]:
        self._reset_skips()
        scale = self._depth_scale()
        wanted = self._wanted()
        for index, ((rgb_log, rgb), (depth_log, depth)), pose in self._windowed():
            if wanted is not None and rgb_log not in wanted:
                continue
            yield functools.partial(self._frame, index, pose, scale, rgb_log, rgb, depth_log, depth)

    def _frame(
        self,
        index: int,
        pose: np.ndarray,
        scale: float | None,
        rgb_log: int,
        rgb: ImageMsg,
        depth_log: int,
        depth: ImageMsg,
    ) -> Frame:
        """One frame's images decoded and checked (on a decoding thread)."""
        where_rgb = f"{self.reader.path} {self.rgb.topic} at log time {rgb_log}"
        where_depth = f"{self.reader.path} {self.depth.topic} at log time {depth_log}"
        reduce = self._reduction(rgb)
        color = decode.decode_color(rgb, where_rgb, reduce)
        metres, units = decode.decode_depth_units(depth, where_depth, scale)
        if self.registration is not None:  # depth of its own camera, into the colour camera's
            shape = (self.registration.depth_camera.height, self.registration.depth_camera.width)
            if metres.shape != shape:
                raise InputError(
                    f"{where_depth}: depth is {metres.shape[1]}x{metres.shape[0]} but its camera "
                    f"info says {shape[1]}x{shape[0]}"
                )
            metres = self.registration.register(metres)
            if units is not None:  # as depth_image_proc writes 16-bit depth: (m * scale + 0.5)
                factor = scale or 1000.0
                steps = np.trunc(metres.astype(np.float64) * factor + 0.5)
                # a point farther from the colour camera than 16 bits hold at this scale (6.55 m
                # at a D405's 0.1 mm) is no depth there, not a wrapped-around near one
                steps[(metres == 0) | (steps > 65535)] = 0
                units = steps.astype(np.uint16)
                metres = units.astype(np.float32) / np.float32(factor)
        full = whole_size(color.shape[:2], reduce, self.camera)
        if self._color_size is None:
            self._color_size = full  # (decoding threads that race here agree)
        first = self._color_size
        if full != first:  # a video's next GOP at another resolution, a driver reconfigured
            raise InputError(
                f"{where_rgb}: the colour images change size here, from {first[1]}x{first[0]} "
                f"to {full[1]}x{full[0]}; akfs-log reads one image size a camera: process the "
                "log up to this time and from it apart (`start`, `end`)"
            )
        if metres.shape != full:
            raise InputError(
                f"{where_depth}: depth is {metres.shape[1]}x{metres.shape[0]} but colour is "
                f"{full[1]}x{full[0]}; depth must be registered to the colour "
                "camera: use the aligned-depth topic (e.g. "
                ".../aligned_depth_to_color/image_raw) with `depth_topic`"
            )
        camera = self.camera
        if camera is None:  # the intrinsics option (threads that race here agree)
            assert self.options.intrinsics is not None
            fx, fy, cx, cy = self.options.intrinsics
            camera = self.camera = CameraModel(color.shape[1], color.shape[0], fx, fy, cx, cy)
        if (camera.height, camera.width) != full:
            raise InputError(
                f"{where_rgb}: image is {full[1]}x{full[0]} but the calibration says "
                f"{camera.width}x{camera.height}"
            )
        source = SourceRef(
            rgb_log,
            depth_log,
            self.rgb.topic,
            self.depth.topic,
            depth_stamp_ns=depth.stamp_ns,
            rgb_encoded=decode.standard_image(rgb),
            depth_units=units,
            depth_scale=scale or (1000.0 if depth.encoding != "32fc1" else None),
        )
        if self.reduced_width is not None:
            return self._reduced(index, rgb.stamp_ns, color, metres, pose, camera, source)
        return Frame(index, rgb.stamp_ns, color, metres, pose, camera, source)

    def _reduction(self, rgb: ImageMsg) -> int:
        """The DCT reduction a JPEG colour image is decoded at (:func:`.base.dct_reduction`)."""
        camera = self.camera
        if self.reduced_width is None or camera is None or not rgb.compressed:
            return 1
        return dct_reduction(rgb.encoding, camera.width, self.reduced_width)

    def _reduced(self, index, stamp, color, metres, pose, camera, source) -> Frame:
        assert self.reduced_width is not None
        return reduced_frame(index, stamp, color, metres, pose, camera, source, self.reduced_width)

    def describe(self) -> dict:
        return describe(self) | self.reader.described()
