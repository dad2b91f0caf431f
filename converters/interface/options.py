"""How to read an input log: one frozen spec for every format (each format takes a subset).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from akfs_log.errors import ConfigError, InputError
from akfs_log.fields import option

T = TypeVar("T")
MAX_TIME_DIFF = 0.02  # s between a colour and a depth stamp (TUM's associate.py)
DEPTH_SCALES = "a number of units per metre within 1e-3..1e9"  # float32 stays exact enough


def depth_scale_ok(scale: object) -> bool:
    return isinstance(scale, int | float) and 1e-3 <= scale <= 1e9


def said_depth_scale(metadata: dict[str, str], where: str) -> float | None:
    """The ``depth_scale`` a depth topic's channel metadata says (None: it says none); one
    outside :data:`DEPTH_SCALES` is bad input naming ``where``."""
    if "depth_scale" not in metadata:
        return None
    try:
        scale = float(metadata["depth_scale"])
    except ValueError:
        scale = float("nan")
    if not depth_scale_ok(scale):
        raise InputError(
            f"{where} says depth_scale={metadata['depth_scale']!r} in its channel metadata; it "
            f"must be {DEPTH_SCALES} (pass `depth_scale` to override it)"
        )
    return scale


ABSOLUTE_S = 1e8  # a --from/--to of at least this many seconds (1973) is a stamp, not an offset
_RANGE = (
    "seconds from the first colour image, or an absolute stamp in seconds since the epoch "
    f"(any value >= {ABSOLUTE_S:.0e})"
)


@dataclass(frozen=True)
class SourceOptions:
    """Options of the converters; ``None`` means the format's own default."""

    camera: str | None = option(
        None, "RGB-D camera namespace to read (ROS/MCAP), e.g. /camera/camera; inspect lists them."
    )
    rgb_topic: str | None = option(None, "Colour image topic (ROS/MCAP).")
    depth_topic: str | None = option(None, "Depth image topic (ROS/MCAP).")
    camera_info_topic: str | None = option(None, "CameraInfo/CameraCalibration topic (ROS/MCAP).")
    pose_topic: str | None = option(None, "Pose/odometry topic to use instead of TF (ROS/MCAP).")
    world_frame: str | None = option(None, "TF world frame (default: the root).")
    camera_frame: str | None = option(
        None, "TF camera frame (default: the image header's frame_id)."
    )
    poses: str | None = option(
        None,
        "'odometry': estimate the camera poses by RGB-D odometry (extra [odometry]) instead of "
        "reading them; without it, the log's own (TF, a pose topic, groundtruth.txt), "
        "estimated when it has none.",
        choices=("odometry",),
    )
    registration: str = option(
        "footprint",
        "Depth from its own camera into the colour camera: 'footprint' fills each depth pixel's "
        "footprint as librealsense's rs2::align does (no holes where depth is coarser); "
        "'point' one colour pixel per depth pixel, as depth_image_proc's register node.",
        choices=("footprint", "point"),
    )
    max_time_diff: float = option(MAX_TIME_DIFF, "Max rgb/depth stamp difference in seconds.")
    intrinsics: tuple[float, float, float, float] | None = option(
        None, "fx,fy,cx,cy overriding the log's or the dataset's intrinsics."
    )
    depth_scale: float | None = option(
        None, "Units per metre of 16-bit depth (TUM/Bonn 5000, ROS 16UC1 1000)."
    )
    undistort: bool = option(False, "Undistort TUM/Bonn images with the published coefficients.")
    bonn_correction: bool | None = option(
        None, "Apply the Bonn marker-to-camera pose correction (default: for rgbd_bonn_* folders)."
    )
    allow_truncated: bool = option(
        False, "Use what is readable of a damaged MCAP instead of failing."
    )
    start: float | None = option(None, f"Only frames from here: {_RANGE}.", flag="--from")
    end: float | None = option(None, f"Only frames up to here: {_RANGE}.", flag="--to")

    def __post_init__(self) -> None:
        if self.intrinsics is not None:
            values = tuple(self.intrinsics)
            if len(values) != 4 or not all(
                isinstance(v, int | float) and math.isfinite(v) for v in values
            ):
                given = ",".join(map(str, values))
                raise ConfigError(f"`intrinsics` must be four numbers fx,fy,cx,cy, got {given}")
            if not (values[0] > 0 and values[1] > 0):
                raise ConfigError(
                    f"`intrinsics`: fx and fy must be > 0, got {values[0]}, {values[1]}"
                )
        scale = self.depth_scale
        if scale is not None and not depth_scale_ok(scale):
            raise ConfigError(f"`depth_scale` must be {DEPTH_SCALES}, got {scale!r}")
        if not self.max_time_diff > 0:
            raise ConfigError(f"`max_time_diff` must be > 0 s, got {self.max_time_diff!r}")
        for name in ("start", "end"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < float("inf"):
                raise ConfigError(f"`{name}` must be a time >= 0 s, got {value!r}")
        start, end = self.start, self.end
        if start is None or end is None or (start >= ABSOLUTE_S) != (end >= ABSOLUTE_S):
            return  # an offset and a stamp: only the log can tell their order
        if start > end:
            raise ConfigError(f"`start` ({start:g}) is after `end` ({end:g})")

    def given(self) -> dict[str, Any]:
        """The options set to something other than their default."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if getattr(self, f.name) != f.default
        }

    def check(self, allowed: frozenset[str], kind: str) -> None:
        """A set option that ``kind`` does not take is a :class:`ConfigError`."""
        bad = sorted(set(self.given()) - allowed)
        if bad:
            names = ", ".join(f"`{name}`" for name in bad)
            raise ConfigError(f"{names} does not apply to {kind} input")


class Window:
    """Where a colour stamp lies against ``start``/``end`` (:class:`SourceOptions`): offsets
    count from the first stamp asked about, i.e. the log's first colour image."""

    def __init__(self, start: float | None, end: float | None) -> None:
        self.start, self.end = start, end
        self._first: int | None = None
        self._last: int | None = None

    def check_not_empty(self, frames: int, where: object) -> None:
        """A ConfigError when a range was asked for and no frame fell in it."""
        if frames or (self.start, self.end) == (None, None) or self._first is None:
            return
        span = (self._last - self._first) / 1e9  # type: ignore[operator]
        asked = " ".join(
            f"`{name}` {value:g}" for name, value in (("start", self.start), ("end", self.end))
            if value is not None
        )  # fmt: skip
        raise ConfigError(
            f"{where}: no frame in the time range {asked}; its colour images span 0 to "
            f"{span:.2f} s from the first, stamped {self._first / 1e9:.3f}"
        )

    def _ns(self, value: float | None) -> float | None:
        if value is None:
            return None
        return value * 1e9 if value >= ABSOLUTE_S else self._first + value * 1e9  # type: ignore[operator]

    def frames(
        self,
        items: Iterable[T],
        stamp_ns: Callable[[T], int],
        pose: Callable[[T], tuple[Any, str]],
        skip: Callable[[T, str], None],
        where: object,
    ) -> Iterator[tuple[int, T, Any]]:
        """``(index, item, pose)`` for each item (a colour image and its depth, in time order)
        inside the window that has a pose (``pose(item)``: the pose or None, and why not);
        ``index`` counts the frames of the whole log, those before the window included. An item
        in the window without a pose goes to ``skip(item, reason)``; the first after the window
        ends the iteration; then :meth:`check_not_empty`."""
        index = yielded = 0
        for item in items:
            place = self.place(stamp_ns(item))
            if place > 0:
                break
            found, reason = pose(item)
            if place < 0:  # before the range: counted, so that indices are the whole log's
                index += found is not None
                continue
            if found is None:
                skip(item, reason)
                continue
            yield index, item, found
            index += 1
            yielded += 1
        self.check_not_empty(yielded, where)

    def place(self, stamp_ns: int) -> int:
        """-1 before the window, 0 inside, 1 after it."""
        if self._first is None:
            self._first = stamp_ns
        self._last = stamp_ns
        start, end = self._ns(self.start), self._ns(self.end)
        if start is not None and stamp_ns < start:
            return -1
        return 1 if end is not None and stamp_ns > end else 0
