"""What ``inspect`` prints of a ROS-like log (:meth:`.roslike.RosLikeSource.describe`): its
topics, the roles and cameras chosen, the intrinsics, the depth registration and the poses.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

RosLikeSource = Any  # a .roslike.RosLikeSource (not imported: it imports this module)


def registration_text(source: RosLikeSource) -> str:
    """How the depth is registered into the colour camera, in words."""
    r = source.registration
    if r is None:
        return "none: the depth is aligned to the colour camera"
    d, baseline = r.depth_camera, float(np.linalg.norm(r.T_color_depth[:3, 3]))
    info = source.depth_calibration.topic if source.depth_calibration else "?"
    return (
        f"{d.width}x{d.height} depth of {source.depth_frame} ({info}) registered into the "
        f"colour camera, baseline {baseline:.4f} m, "
        + ("each pixel's footprint (as rs2::align)" if r.footprint else "a point a pixel")
    )


def describe(source: RosLikeSource) -> dict:
    """What ``inspect`` reports of ``source`` (its ``--json`` form)."""
    topics = [
        {
            "topic": t.topic,
            "schema": t.schema,
            "count": t.count,
            "rate_hz": round(t.rate, 2) if t.rate else None,
        }
        for t in source._topics.values()
    ]
    starts = [t.start_ns for t in source._topics.values() if t.start_ns is not None]
    ends = [t.end_ns for t in source._topics.values() if t.end_ns is not None]
    cam = source.camera
    return {
        "format": source.format_name,
        "path": str(source.reader.path),
        "topics": topics,
        "roles": {
            "rgb": source.rgb.topic,
            "depth": source.depth.topic,
            "camera_info": source.calibration.topic if source.calibration else None,
            "pose": "odometry" if source.estimated else source.options.pose_topic or "TF",
        },
        "cameras": [c.describe() for c in source.cameras],
        "depth_registration": registration_text(source),
        "resolution": [cam.width, cam.height] if cam else None,
        "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy] if cam else None,
        "intrinsics_source": source.intrinsics_source,
        "pose_source": source.pose_source,
        "world_frame": source.world_frame,
        "camera_frame": source.camera_frame,
        "time_range_ns": [min(starts), max(ends)] if starts and ends else None,
    }
