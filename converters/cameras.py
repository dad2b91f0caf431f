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

from dataclasses import dataclass

from . import messages as m
from .transports import COLOR_CODECS, is_depth_format, parse_format

TRANSPORTS = ("compressed", "compresseddepth", "theora", "zstd", "ffmpeg", "h264")
_COLOR_NAMES = ("color", "colour", "rgb")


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


def _aligned(color: ImageTopic, depth: ImageTopic) -> bool:
    if color.frame_id and depth.frame_id:
        return color.frame_id.lstrip("/") == depth.frame_id.lstrip("/")
    return True  # no frame ids to tell: taken as registered, as before (the sizes are checked)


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
        depth = min(near, key=lambda d: (not _aligned(color, d), d.compressed, d.topic))
        namespace = "/" + "/".join(_common(color.topic, depth.topic))
        if namespace in best:
            continue  # a better colour stream of this camera came first
        aligned = _aligned(color, depth)
        color_info = _info(color, calibrations, namespace)
        depth_info = None if aligned else _info(depth, calibrations, None)
        best[namespace] = Camera(namespace, color, depth, color_info, depth_info, aligned)
    return sorted(best.values(), key=lambda c: c.namespace)


def _info(image: ImageTopic, calibrations: set[str], namespace: str | None) -> str | None:
    """``<stream>/camera_info`` of ``image``; else (``namespace`` given) the one calibration
    topic under the namespace, or the log's only one."""
    own = image.stream.rstrip("/") + "/camera_info"
    if own in calibrations:
        return own
    if namespace is None:
        return None
    under = [c for c in calibrations if c.startswith(namespace.rstrip("/") + "/")]
    if len(under) == 1:
        return under[0]
    return next(iter(calibrations)) if len(calibrations) == 1 else None


def normalize_namespace(text: str) -> str:
    return "/" + text.strip().strip("/")
