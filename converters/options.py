"""How to read an input log: one frozen spec for every format (each format takes a subset)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from akfs_log.errors import ConfigError
from akfs_log.fields import option

MAX_TIME_DIFF = 0.02  # s between a colour and a depth stamp (TUM's associate.py)


@dataclass(frozen=True)
class SourceOptions:
    """Options of the converters; ``None`` means the format's own default."""

    rgb_topic: str | None = option(None, "Colour image topic (ROS/MCAP).")
    depth_topic: str | None = option(None, "Depth image topic (ROS/MCAP).")
    camera_info_topic: str | None = option(None, "CameraInfo/CameraCalibration topic (ROS/MCAP).")
    pose_topic: str | None = option(None, "Pose/odometry topic to use instead of TF (ROS/MCAP).")
    world_frame: str | None = option(None, "TF world frame (default: the root).")
    camera_frame: str | None = option(
        None, "TF camera frame (default: the image header's frame_id)."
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

    def __post_init__(self) -> None:
        scale = self.depth_scale
        if scale is not None and not (isinstance(scale, int | float) and 0 < scale < float("inf")):
            raise ConfigError(f"`depth_scale` must be a number > 0, got {scale!r}")
        if not self.max_time_diff > 0:
            raise ConfigError(f"`max_time_diff` must be > 0 s, got {self.max_time_diff!r}")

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
