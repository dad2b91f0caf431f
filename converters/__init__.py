"""Format converters: each module turns one input format into the common Frame stream.

:func:`open_source` picks the converter from what the path is.
"""

from __future__ import annotations

from pathlib import Path

from akfs_log.errors import InputError

from .base import FrameSource

TUM_OPTIONS = {"intrinsics", "depth_scale", "max_time_diff", "undistort", "bonn_correction"}
ROS_OPTIONS = {"rgb_topic", "depth_topic", "camera_info_topic", "pose_topic", "world_frame",
               "camera_frame", "max_time_diff", "depth_scale", "intrinsics"}


def detect_format(path: Path) -> str:
    if path.is_dir():
        if (path / "rgb.txt").is_file() or (path / "associations.txt").is_file():
            return "tum"
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        raise InputError(f"{path}: a folder, but neither a TUM dataset (rgb.txt) nor a rosbag2 "
                         "bag (metadata.yaml)")
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.suffix == ".mcap":
        return "mcap"
    if path.suffix == ".bag":
        return "rosbag1"
    with open(path, "rb") as f:
        head = f.read(13)
    if head.startswith(b"\x89MCAP0\r\n"):
        return "mcap"
    if head.startswith(b"#ROSBAG V2.0"):
        return "rosbag1"
    raise InputError(f"{path}: unknown input format (expected a TUM folder, .mcap, .bag or a "
                     "rosbag2 folder)")


def open_source(path: str | Path, allow_truncated: bool = False, **options) -> FrameSource:
    """The :class:`FrameSource` for ``path`` (TUM/Bonn folder, MCAP, ROS 1 bag, rosbag2 folder).

    ``options`` are the converter options (``None`` = not given); one that does not apply to the
    detected format is a :class:`~akfs_log.errors.ConfigError`.
    """
    from .roslike import check_options

    path = Path(path)
    kind = detect_format(path)
    if kind == "tum":
        from .tum import TumSource

        if allow_truncated:
            check_options({"allow_truncated": True}, set(), "TUM folder")
        return TumSource(path, **check_options(options, TUM_OPTIONS, "TUM folder"))
    ros = check_options(options, ROS_OPTIONS, kind)
    if kind == "mcap":
        from .mcap import McapSource

        return McapSource(path, allow_truncated=allow_truncated, **ros)
    from .rosbag import RosbagSource

    if allow_truncated:
        check_options({"allow_truncated": True}, set(), kind)
    return RosbagSource(path, **ros)


__all__ = ["FrameSource", "detect_format", "open_source"]
