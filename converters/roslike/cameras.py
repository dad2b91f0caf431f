"""RGB-D cameras in a ROS-like log: which colour, depth and camera-info topics belong together,
as the common drivers lay them out (realsense2_camera, Azure Kinect, ZED, OAK-D, usb_cam with a
registered depth), through image_transport's ``compressed`` and ``compressedDepth`` too.

A topic's *stream* is its folder once a transport suffix is dropped (``/camera/color`` for
``/camera/color/image_raw/compressed``); its camera info is ``<stream>/camera_info``. A colour
stream pairs with the depth stream it shares the longest topic prefix with (the camera's
*namespace*); among those, depth aligned to the colour camera (the same header frame_id) comes
first, then raw before compressed. Within a namespace the colour stream named ``color``/``rgb``
wins over others (``infra1`` ...).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from akfs_log.errors import ConfigError, RoleError

from ..images.transports import COLOR_CODECS, is_depth_format, parse_format
from ..images.video import video_format
from ..interface.options import SourceOptions
from ..interface.source import LogReader, TopicInfo
from . import messages as m

if TYPE_CHECKING:
    from akfs_log.frames import CameraModel

    from ..geometry.registration import Registration
    from ..images.encoded import ImageMsg

log = logging.getLogger(__name__)

TRANSPORTS = ("compressed", "compresseddepth", "theora", "zstd", "ffmpeg", "h264", "foxglove")
_COLOR_NAMES = ("color", "colour", "rgb")
IMAGE_TYPES = (  # what an image topic can be, as the errors list them
    "sensor_msgs Image/CompressedImage, foxglove RawImage/CompressedImage/CompressedVideo, "
    "ffmpeg_image_transport FFMPEGPacket"
)


@dataclass(frozen=True)
class ImageTopic:
    """An image topic and what its first message says."""

    topic: str
    schema: str
    count: int | None
    rate: float | None
    encoding: str  # raw encoding, or a compressed image's format string (lower case)
    compressed: bool
    frame_id: str
    width: int  # 0 when the message does not say (compressed)
    height: int

    @property
    def stream(self) -> str:
        """The topic's folder, without a transport suffix: ``/ns/color`` of
        ``/ns/color/image_raw/compressed``."""
        parts = self.topic.rstrip("/").split("/")
        if len(parts) > 2 and parts[-1].lower() in TRANSPORTS:
            parts = parts[:-1]
        return "/".join(parts[:-1]) or "/"

    @property
    def kind(self) -> str | None:
        """``"color"``, ``"depth"`` or None (an image akfs-log does not read as either)."""
        named_depth = "depth" in self.topic.lower()
        if self.schema in m.VIDEO_SCHEMAS:  # colour only: depth is never video-coded here
            return "color" if video_format(self.encoding) and not named_depth else None
        if self.compressed:
            if is_depth_format(self.encoding):
                return "depth"
            try:
                fmt = parse_format(self.encoding)
            except Exception:
                return None
            if (fmt.encoding in m.DEPTH_ENCODINGS and fmt.encoding != "mono16") or named_depth:
                return "depth"  # a 16-bit PNG of depth through the plain compressed transport
            return "color" if fmt.codec in COLOR_CODECS else None
        if named_depth or self.encoding in ("16uc1", "32fc1"):
            return "depth"  # (an unknown encoding of a depth topic is reported when decoded)
        return "color" if self.encoding in m.COLOR_ENCODINGS else None


@dataclass(frozen=True)
class Camera:
    """One RGB-D camera of a log: its colour and depth topics and their calibrations."""

    namespace: str
    color: ImageTopic
    depth: ImageTopic
    color_info: str | None  # the colour camera's CameraInfo topic (None: not in the log)
    depth_info: str | None  # the depth camera's own, when the depth is not aligned
    aligned: bool  # depth registered to the colour camera already

    def describe(self) -> dict[str, object]:
        return {
            "namespace": self.namespace,
            "color": self.color.topic,
            "depth": self.depth.topic,
            "color_info": self.color_info,
            "depth_info": self.depth_info,
            "resolution": [self.color.width, self.color.height] if self.color.width else None,
            "rate_hz": round(self.color.rate, 2) if self.color.rate else None,
            "aligned": self.aligned,
        }


def _common(a: str, b: str) -> list[str]:
    """The topic path components ``a`` and ``b`` share from the start."""
    out = []
    for x, y in zip(a.strip("/").split("/"), b.strip("/").split("/"), strict=False):
        if x != y:
            break
        out.append(x)
    return out


def _color_rank(image: ImageTopic) -> tuple[int, int, str]:
    named = any(n in image.stream.rsplit("/", 1)[-1].lower() for n in _COLOR_NAMES)
    return (0 if named else 1, 1 if image.compressed else 0, image.topic)


def find_cameras(images: list[ImageTopic], calibrations: set[str]) -> list[Camera]:
    """Every RGB-D camera ``images`` hold, by namespace (see the module docstring)."""
    colors = [i for i in images if i.kind == "color"]
    depths = [i for i in images if i.kind == "depth"]
    best: dict[str, Camera] = {}
    for color in sorted(colors, key=_color_rank):
        if not depths:
            break
        shared = max(len(_common(color.topic, d.topic)) for d in depths)
        near = [d for d in depths if len(_common(color.topic, d.topic)) == shared]
        depth = min(near, key=lambda d: (not _same_frame(color, d), d.compressed, d.topic))
        namespace = "/" + "/".join(_common(color.topic, depth.topic))
        if namespace in best:
            continue  # a better colour stream of this camera came first
        aligned = _same_frame(color, depth)
        color_info = _info(color, calibrations, namespace)
        depth_info = None if aligned else _info(depth, calibrations, None)
        best[namespace] = Camera(namespace, color, depth, color_info, depth_info, aligned)
    return sorted(best.values(), key=lambda c: c.namespace)


def _info(image: ImageTopic, calibrations: set[str], namespace: str | None) -> str | None:
    """``<stream>/camera_info`` of ``image``; else (``namespace`` given) the one calibration
    topic under the namespace, or the log's only one."""
    own = _stream_info(image, calibrations)
    if own is not None or namespace is None:
        return own
    under = [c for c in calibrations if c.startswith(namespace.rstrip("/") + "/")]
    if len(under) == 1:
        return under[0]
    return next(iter(calibrations)) if len(calibrations) == 1 else None


def normalize_namespace(text: str) -> str:
    return "/" + text.strip().strip("/")


@dataclass(frozen=True)
class Roles:
    """The topics a source reads, and the cameras it found."""

    cameras: list[Camera]
    rgb: TopicInfo
    depth: TopicInfo
    calibration: TopicInfo | None  # the colour camera's (None: the `intrinsics` option)
    depth_calibration: TopicInfo | None  # the depth camera's own, to register the depth with
    camera_frame: str
    depth_frame: str


class Layout(Protocol):
    """A device's own layout of its topics, read its own way instead of by the drivers' rules
    above (the RealSense SDK's recordings: ``containers/realsense.py``). A container names the
    layouts it may hold (:data:`~akfs_log.converters.FORMATS`); the stream asks each in turn
    (:class:`FindLayout`) and reads the first that recognises the log's topics."""

    name: str  # what the log is, as notes say it ("a RealSense SDK recording")

    def roles(self, reader: LogReader, topics: dict[str, TopicInfo]) -> Roles:
        """The topics to read (its cameras as the layout lays them out)."""

    def topics(self) -> list[str]:
        """What pass 1 reads besides TF, the pose topic and the camera infos."""

    def take(self, topic: str, msg: object, where: str) -> None:
        """One message of :meth:`topics`, kept for :meth:`registration` and
        :meth:`depth_scale`."""

    def registration(
        self, depth_info: m.CalibrationMsg | None, camera: CameraModel, where: str
    ) -> Registration:
        """How its depth registers into the colour camera."""

    def depth_scale(self) -> float | None:
        """Depth steps a metre, if the layout says."""

    def images(self, reader: LogReader, topics: list[str]) -> Iterator[tuple[str, int, ImageMsg]]:
        """``(topic, log time, image)`` of ``topics`` in log order, stamped as the layout
        stamps them."""


class FindLayout(Protocol):
    def __call__(self, topics: dict[str, TopicInfo], options: SourceOptions) -> Layout | None:
        """The layout of a log with these topics, or None: not this layout, or the options
        name other topics than its own."""


def image_topic(reader: LogReader, info: TopicInfo) -> ImageTopic:
    """An image topic as its first message describes it."""
    msg = reader.first(info.topic)
    img = m.as_image(info.schema, msg, f"{reader.path} {info.topic}") if msg is not None else None
    return ImageTopic(
        info.topic,
        info.schema,
        info.count,
        info.rate,
        img.encoding if img else "",
        info.schema in m.COMPRESSED_SCHEMAS | m.VIDEO_SCHEMAS,
        img.frame_id.lstrip("/") if img else "",
        img.width if img else 0,
        img.height if img else 0,
    )


def choose_roles(reader: LogReader, topics: dict[str, TopicInfo], options: SourceOptions) -> Roles:
    """The colour, depth and camera-info topics of ``reader``'s log: those the options name,
    else those of the camera ``camera`` names, else of the first camera found (a note names the
    others). A :class:`RoleError` says what is missing or ambiguous."""
    return _Chooser(reader, topics, options).roles()


class _Chooser:
    def __init__(self, reader: LogReader, topics: dict[str, TopicInfo], options: SourceOptions):
        self.reader, self._topics, self.options = reader, topics, options

    def _image_topics(self) -> list[ImageTopic]:
        return [
            image_topic(self.reader, info)
            for info in self._topics.values()
            if info.schema in m.IMAGE_SCHEMAS | m.COMPRESSED_SCHEMAS | m.VIDEO_SCHEMAS
        ]

    def roles(self) -> Roles:
        o = self.options
        for flag, topic in (
            ("`rgb_topic`", o.rgb_topic),
            ("`depth_topic`", o.depth_topic),
            ("`camera_info_topic`", o.camera_info_topic),
            ("`pose_topic`", o.pose_topic),
        ):
            if topic is not None and topic not in self._topics:
                raise RoleError(
                    f"{self.reader.path}: {flag} {topic} is not in the log; topics: "
                    f"{', '.join(sorted(self._topics))}"
                )
        images = self._image_topics()
        if not images:
            listed = ", ".join(f"{t.topic} [{t.schema}]" for t in self._topics.values())
            raise RoleError(
                f"{self.reader.path}: no image topics ({IMAGE_TYPES}); it has: {listed}"
            )
        calibrations = {t.topic for t in self._topics.values() if t.schema in m.CALIBRATION_SCHEMAS}
        cameras = self.cameras = find_cameras(images, calibrations)
        camera = self._camera_in_use()
        by_topic = {i.topic: i for i in images}
        self._asked_images_fit(by_topic)
        colors = [i for i in images if i.kind == "color"]
        depths = [i for i in images if i.kind == "depth"]
        rgb = by_topic.get(o.rgb_topic or "") or (camera.color if camera else _only(colors))
        depth = by_topic.get(o.depth_topic or "") or (camera.depth if camera else _only(depths))
        for role, flag, found, kind in (
            ("rgb", "`rgb_topic`", rgb, "color"),
            ("depth", "`depth_topic`", depth, "depth"),
        ):
            if found is None:
                shown = [i for i in images if i.kind == kind] or images
                what = "several" if any(i.kind == kind for i in shown) else "no"
                raise RoleError(
                    f"{self.reader.path}: {what} {role} image topics found: {_table(shown)}; "
                    f"pass {flag}"
                )
        assert rgb is not None and depth is not None
        calibration = self._color_calibration(rgb, camera, calibrations)
        aligned = _same_frame(rgb, depth)
        info = None if aligned else _stream_info(depth, calibrations)
        if not aligned and info is None:
            if rgb.width and depth.width and (rgb.width, rgb.height) != (depth.width, depth.height):
                raise RoleError(
                    f"{self.reader.path}: {depth.topic} (frame {depth.frame_id!r}) is not "
                    f"registered to the colour camera ({rgb.frame_id!r}) and has no camera info "
                    f"({depth.stream.rstrip('/')}/camera_info) to register it with; pass an "
                    "aligned depth topic (e.g. .../aligned_depth_to_color/image_raw) as "
                    "`depth_topic`"
                )
            log.warning(
                "%s (frame %r) has no camera info of its own: taken as registered to the colour "
                "camera (%r)",
                depth.topic,
                depth.frame_id,
                rgb.frame_id,
            )
        return Roles(
            cameras,
            self._topics[rgb.topic],
            self._topics[depth.topic],
            calibration,
            self._topics[info] if info else None,
            (o.camera_frame or rgb.frame_id).lstrip("/"),
            depth.frame_id,
        )

    def _asked_images_fit(self, by_topic: dict[str, ImageTopic]) -> None:
        """A topic the options name for colour or depth that cannot be that: what it is, and
        why (not "pass `rgb_topic`" again for the flag just passed)."""
        o = self.options
        for flag, topic, kind in (
            ("`rgb_topic`", o.rgb_topic, "color"),
            ("`depth_topic`", o.depth_topic, "depth"),
        ):
            if topic is None:
                continue
            image = by_topic.get(topic)
            if image is None:
                schema = self._topics[topic].schema
                raise RoleError(
                    f"{self.reader.path}: {flag} {topic} is a {schema} topic, not an image "
                    f"({IMAGE_TYPES})"
                )
            if image.kind is not None and image.kind != kind:
                held = "colour" if image.kind == "color" else "depth"
                wanted = "colour" if kind == "color" else "depth"
                raise RoleError(
                    f"{self.reader.path}: {flag} {topic} holds {held} images "
                    f"({image.encoding or '?'}), not {wanted}"
                )

    def _camera_in_use(self) -> Camera | None:
        """The camera ``camera`` names, or the first found (a note names the others)."""
        o, cameras = self.options, self.cameras
        if o.camera is not None:
            wanted = normalize_namespace(o.camera)
            for camera in cameras:
                if camera.namespace == wanted:
                    return camera
            found = ", ".join(c.namespace for c in cameras) or "none"
            raise ConfigError(  # the option is wrong, not the log
                f"{self.reader.path}: no RGB-D camera {wanted} in the log; cameras: {found}"
            )
        if not cameras:
            return None
        if len(cameras) > 1 and not (o.rgb_topic or o.depth_topic):
            others = ", ".join(c.namespace for c in cameras[1:])
            log.info(
                "%s holds %d RGB-D cameras: using %s (%s); the others: %s (choose with `camera`)",
                self.reader.path.name,
                len(cameras),
                cameras[0].namespace,
                cameras[0].color.topic,
                others,
            )
        return cameras[0]

    def _color_calibration(
        self, rgb: ImageTopic, camera: Camera | None, calibrations: set[str]
    ) -> TopicInfo | None:
        o = self.options
        if o.camera_info_topic:
            return self._topics[o.camera_info_topic]
        if o.intrinsics is not None:
            return None
        if camera is not None and camera.color == rgb and camera.color_info:
            return self._topics[camera.color_info]
        own = _stream_info(rgb, calibrations)
        if own:
            return self._topics[own]
        if len(calibrations) == 1:
            return self._topics[next(iter(calibrations))]
        if calibrations:
            cals = [(self._topics[c], "") for c in sorted(calibrations)]
            raise RoleError(
                f"{self.reader.path}: several camera-info topics: {_table(cals)}; "
                "pass `camera_info_topic`"
            )
        raise RoleError(
            f"{self.reader.path}: no CameraInfo/CameraCalibration topic; pass "
            "`intrinsics` fx,fy,cx,cy"
        )


def _table(candidates: list) -> str:
    """Image topics (``ImageTopic``) or ``(TopicInfo, encoding)`` pairs as an error lists them."""
    rows = [(c, c.encoding) if isinstance(c, ImageTopic) else c for c in candidates]
    return "; ".join(f"{t.topic} [{t.schema}, {enc or '?'}, {t.count} msgs]" for t, enc in rows)


def _stream_info(image: ImageTopic, calibrations: set[str]) -> str | None:
    own = image.stream.rstrip("/") + "/camera_info"
    return own if own in calibrations else None


def _only(images: list[ImageTopic]) -> ImageTopic | None:
    return images[0] if len(images) == 1 else None


def _same_frame(color: ImageTopic, depth: ImageTopic) -> bool:
    """Whether the depth is registered to the colour camera: the same header frame_id (read
    without a leading "/"); without frame ids to tell, taken as registered (the sizes are
    checked when the images are decoded)."""
    return not (color.frame_id and depth.frame_id) or color.frame_id == depth.frame_id
