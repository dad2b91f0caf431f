"""The logic every ROS-like log shares (MCAP with ROS 2 or Foxglove schemas, ROS 1 bags, rosbag2):
topic roles, TF or pose-topic poses, rgb/depth pairing by header stamp. A format module only
supplies a :class:`LogReader`: the topics with their schemas and counts, and decoded messages.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections import Counter, deque
from collections.abc import Callable, Iterator

import numpy as np

from akfs_log.errors import InputError, RoleError
from akfs_log.frames import CameraModel, Frame, SourceRef

from . import messages as m
from .base import (
    FrameSource,
    LogReader,
    dct_reduction,
    decoded_in_order,
    reduced_frame,
    whole_size,
)
from .cameras import choose_roles
from .options import DEPTH_SCALES, SourceOptions, Window, depth_scale_ok
from .registration import Registration, registration_for
from .tf import TfBuffer

log = logging.getLogger(__name__)
Pair = tuple[tuple[int, m.ImageMsg], tuple[int, m.ImageMsg]]  # (log time, image): colour, depth


class RosLikeSource(FrameSource):
    """Frames of a ROS-like log; see the module docstring."""

    def __init__(self, reader: LogReader, options: SourceOptions) -> None:
        self.reader = reader
        self.options = options
        self.format_name = reader.format_name
        # earlier annotations of akfs-log (a re-processed file) are not inputs
        self._topics = {t.topic: t for t in reader.topics() if not t.topic.startswith("/akfs/")}
        self._reset_skips()
        self._roles()
        self._load_poses_and_calibration()

    # --- topic roles -------------------------------------------------------------------------
    def _roles(self) -> None:
        roles = choose_roles(self.reader, self._topics, self.options)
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
        self.tf = TfBuffer()
        poses: list[m.PoseMsg] = []
        self._calibration_msg: m.CalibrationMsg | None = None
        depth_calibration: m.CalibrationMsg | None = None
        for topic, schema, log_time, msg in self.reader.messages(wanted, sparse=True):
            where = f"{self.reader.path} {topic} at log time {log_time}"
            if schema in m.TF_SCHEMAS and topic != o.pose_topic:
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
        in_tf = bool(self.camera_frame) and self.camera_frame in self.tf.frames
        moving_tf = in_tf and not self.tf.is_static_chain(
            self.tf.root_of(self.camera_frame), self.camera_frame
        )
        if o.pose_topic:
            self._pose_source_from_topic(poses)
        elif len(pose_topics) == 1 and not moving_tf:
            # the camera hangs off a static TF tree only: the one pose topic moves it
            self.options = dataclasses.replace(o, pose_topic=pose_topics[0].topic)
            self._load_poses_and_calibration()
            return
        elif in_tf:
            self.world_frame = (o.world_frame or self.tf.root_of(self.camera_frame)).lstrip("/")
            self.tf.chain(self.world_frame, self.camera_frame)  # raises when not connected
            self.pose_source = (
                f"TF {' -> '.join(self.tf.chain(self.world_frame, self.camera_frame))}"
            )
        else:
            hint = (
                f"pose topics: {', '.join(t.topic for t in pose_topics)}; pass `pose_topic`"
                if pose_topics
                else "no pose topic either"
            )
            raise RoleError(
                f"{self.reader.path}: the camera frame {self.camera_frame!r} is not in "
                f"the TF tree ({hint}); pass `camera_frame` or `pose_topic`"
            )
        if not self.camera_frame.endswith("optical_frame"):
            log.warning(
                "camera frame %r is not an optical frame (REP 103: z forward, x right, "
                "y down); poses are taken as given",
                self.camera_frame,
            )
        self.camera = self._camera_model()
        self.registration = self._registration(depth_calibration)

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
        dist = tuple(c.D[:5]) if any(abs(v) > 0 for v in c.D) else None
        return CameraModel(c.width, c.height, c.K[0], c.K[4], c.K[2], c.K[5], dist)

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
        try:
            return self.tf.span(self.world_frame, self.camera_frame)
        except InputError:
            return None

    def _depth_scale(self) -> float | None:
        if self.options.depth_scale:
            return self.options.depth_scale
        meta = dict(self.depth.metadata)
        if "depth_scale" not in meta:
            return None
        try:
            scale = float(meta["depth_scale"])
        except ValueError:
            scale = float("nan")
        if not depth_scale_ok(scale):
            raise InputError(
                f"{self.reader.path}: {self.depth.topic} says depth_scale="
                f"{meta['depth_scale']!r} in its channel metadata; it must be "
                f"{DEPTH_SCALES} (pass `depth_scale` to override it)"
            )
        return scale

    def pairs(self) -> Iterator[Pair]:
        """``((rgb log time, rgb), (depth log time, depth))`` pairs by header stamp: nearest within
        ``max_time_diff``, each message used once. Bounded memory: a pending message is decided
        as soon as no later message can match it better."""
        max_diff = round(self.options.max_time_diff * 1e9)
        rgb_pending: deque = deque()
        depth_pending: deque = deque()
        last_depth: int | None = None
        last_rgb: int | None = None
        topics = [self.rgb.topic, self.depth.topic]
        self._stamps = {topic: [0, 0, 0] for topic in topics}  # first, last, count
        for topic, schema, log_time, msg in self.reader.messages(topics):
            img = m.as_image(schema, msg, f"{self.reader.path} {topic} at log time {log_time}")
            seen = self._stamps[topic]
            seen[0], seen[1], seen[2] = (
                seen[0] if seen[2] else img.stamp_ns,
                img.stamp_ns,
                seen[2] + 1,
            )
            previous = last_rgb if topic == self.rgb.topic else last_depth
            if previous is not None and img.stamp_ns <= previous:
                kind = "duplicate" if img.stamp_ns == previous else "earlier"
                raise InputError(
                    f"{self.reader.path} {topic} at log time {log_time}: header stamp "
                    f"{img.stamp_ns} is {kind} than the previous image's ({previous})"
                )
            if topic == self.rgb.topic:
                last_rgb = img.stamp_ns
                rgb_pending.append((log_time, img))
            else:
                last_depth = img.stamp_ns
                depth_pending.append((log_time, img))
            yield from self._match(rgb_pending, depth_pending, max_diff, last_depth, final=False)
        yield from self._match(rgb_pending, depth_pending, max_diff, last_depth, final=True)

    def _match(self, rgb_pending, depth_pending, max_diff, last_depth, final):
        while rgb_pending:
            _, rgb = rgb_pending[0]
            if not final and (last_depth is None or last_depth <= rgb.stamp_ns + max_diff):
                return  # a better depth may still come
            while depth_pending and depth_pending[0][1].stamp_ns < rgb.stamp_ns - max_diff:
                depth_pending.popleft()
                self._skip("depth without rgb")
            best = None
            for k, (_, d) in enumerate(depth_pending):
                diff = abs(d.stamp_ns - rgb.stamp_ns)
                if diff <= max_diff and (best is None or diff < best[0]):
                    best = (diff, k)
                if d.stamp_ns > rgb.stamp_ns + max_diff:
                    break
            rgb_item = rgb_pending.popleft()
            if best is None:
                self._skip("rgb without depth", self.rgb.topic, rgb_item[0], rgb.stamp_ns)
                continue
            depth_item = depth_pending[best[1]]
            del depth_pending[best[1]]
            yield rgb_item, depth_item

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
        return {
            topic: (count - 1) * 1e9 / (last - first)
            for topic, (first, last, count) in getattr(self, "_stamps", {}).items()
            if count > 1 and last > first
        }

    def _windowed(self) -> Iterator[tuple[int, Pair, np.ndarray]]:
        """``(index, pair, pose)`` of each colour and depth pair in the range with a pose; those
        in it without one are skipped (:class:`~.options.Window`)."""

        def stamp_of(pair: Pair) -> int:
            return pair[0][1].stamp_ns

        def pose_of(pair: Pair) -> tuple[np.ndarray | None, str]:
            found = self.tf.lookup(self.world_frame, self.camera_frame, stamp_of(pair))
            return found, "no pose at image stamp"

        def skip(pair: Pair, reason: str) -> None:
            self._skip(reason, self.rgb.topic, pair[0][0], stamp_of(pair))

        window = Window(self.options.start, self.options.end)
        return window.frames(self.pairs(), stamp_of, pose_of, skip, self.reader.path)

    def __iter__(self) -> Iterator[Frame]:
        """Messages are read and paired here, the images decoded on both cores, in order."""
        return decoded_in_order(self._frame_jobs())

    def _frame_jobs(self) -> Iterator[Callable[[], Frame]]:
        self._reset_skips()
        scale = self._depth_scale()
        for index, ((rgb_log, rgb), (depth_log, depth)), pose in self._windowed():
            yield functools.partial(self._frame, index, pose, scale, rgb_log, rgb, depth_log, depth)

    def _frame(
        self,
        index: int,
        pose: np.ndarray,
        scale: float | None,
        rgb_log: int,
        rgb: m.ImageMsg,
        depth_log: int,
        depth: m.ImageMsg,
    ) -> Frame:
        """One frame's images decoded and checked (on a decoding thread)."""
        where_rgb = f"{self.reader.path} {self.rgb.topic} at log time {rgb_log}"
        where_depth = f"{self.reader.path} {self.depth.topic} at log time {depth_log}"
        reduce = self._reduction(rgb)
        color = m.decode_color(rgb, where_rgb, reduce)
        metres, units = m.decode_depth_units(depth, where_depth, scale)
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
                units = np.trunc(metres.astype(np.float64) * factor + 0.5).astype(np.uint16)
                units[metres == 0] = 0
                metres = units.astype(np.float32) / np.float32(factor)
        full = whole_size(color.shape[:2], reduce, self.camera)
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
            rgb_encoded=m.standard_image(rgb),
            depth_units=units,
            depth_scale=scale or (1000.0 if depth.encoding != "32fc1" else None),
        )
        if self.reduced_width is not None:
            return self._reduced(index, rgb.stamp_ns, color, metres, pose, camera, source)
        return Frame(index, rgb.stamp_ns, color, metres, pose, camera, source)

    def _registration_text(self) -> str:
        r = self.registration
        if r is None:
            return "none: the depth is aligned to the colour camera"
        d, baseline = r.depth_camera, float(np.linalg.norm(r.T_color_depth[:3, 3]))
        info = self.depth_calibration.topic if self.depth_calibration else "?"
        return (
            f"{d.width}x{d.height} depth of {self.depth_frame} ({info}) registered into the "
            f"colour camera, baseline {baseline:.4f} m"
        )

    def _reduction(self, rgb: m.ImageMsg) -> int:
        """The DCT reduction a JPEG colour image is decoded at (:func:`.base.dct_reduction`)."""
        camera = self.camera
        if self.reduced_width is None or camera is None or not rgb.compressed:
            return 1
        return dct_reduction(rgb.encoding, camera.width, self.reduced_width)

    def _reduced(self, index, stamp, color, metres, pose, camera, source) -> Frame:
        assert self.reduced_width is not None
        return reduced_frame(index, stamp, color, metres, pose, camera, source, self.reduced_width)

    def describe(self) -> dict:
        topics = [
            {
                "topic": t.topic,
                "schema": t.schema,
                "count": t.count,
                "rate_hz": round(t.rate, 2) if t.rate else None,
            }
            for t in self._topics.values()
        ]
        starts = [t.start_ns for t in self._topics.values() if t.start_ns is not None]
        ends = [t.end_ns for t in self._topics.values() if t.end_ns is not None]
        cam = self.camera
        return {
            "format": self.format_name,
            "path": str(self.reader.path),
            "topics": topics,
            "roles": {
                "rgb": self.rgb.topic,
                "depth": self.depth.topic,
                "camera_info": self.calibration.topic if self.calibration else None,
                "pose": self.options.pose_topic or "TF",
            },
            "cameras": [c.describe() for c in self.cameras],
            "depth_registration": self._registration_text(),
            "resolution": [cam.width, cam.height] if cam else None,
            "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy] if cam else None,
            "intrinsics_source": self.intrinsics_source,
            "pose_source": self.pose_source,
            "world_frame": self.world_frame,
            "camera_frame": self.camera_frame,
            "time_range_ns": [min(starts), max(ends)] if starts and ends else None,
        }


def add_transforms(
    tf: TfBuffer, topic: str, schema: str, msg, where: str, static_only: bool = False
) -> None:
    """Adds a TF message's transforms (``/tf_static`` topics are static)."""
    static = topic.endswith("tf_static")
    if static_only and not static:
        return
    for t in m.as_transforms(schema, msg, where):
        tf.add(t.parent, t.child, t.stamp_ns, t.translation, t.rotation, static=static, where=where)
