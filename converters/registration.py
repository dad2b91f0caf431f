"""Depth registered into the colour camera, as depth_image_proc's ``register`` node does it
(ros-perception/image_pipeline, ``depth_image_proc/src/register.cpp``, without
``fill_upsampling_holes``): every valid depth pixel is back-projected with the depth camera's
intrinsics (its distortion undone first, where it has one), moved into the colour camera's optical
frame by ``T_color_depth`` (usually from ``/tf_static``), and projected into the colour image,
rounded as the node rounds (``int(x + 0.5)``); where several land on one pixel the nearest wins
(a z-buffer), and pixels nothing lands on stay invalid (0). Points behind the colour camera are
dropped (the node does not check; they cannot be seen).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import CameraModel

from .messages import CalibrationMsg, camera_of
from .tf import TfBuffer


@dataclass
class Registration:
    """Registers depth images of ``depth_camera`` into ``color_camera``; ``T_color_depth`` maps
    depth-camera coordinates into the colour camera's (both optical frames)."""

    depth_camera: CameraModel
    color_camera: CameraModel
    T_color_depth: np.ndarray
    _rays: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Per depth pixel, the normalised image coordinates (x/z, y/z) of its ray."""
        if self._rays is None:
            c = self.depth_camera
            u, v = np.meshgrid(np.arange(c.width, dtype=np.float64), np.arange(c.height))
            if c.distortion is not None and any(c.distortion):
                import cv2

                K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1]], np.float64)
                points = (
                    np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2).astype(np.float64)
                )
                undone = cv2.undistortPoints(points, K, np.array(c.distortion, np.float64))
                xn = undone[:, 0, 0].reshape(u.shape)
                yn = undone[:, 0, 1].reshape(u.shape)
            else:
                xn, yn = (u - c.cx) / c.fx, (v - c.cy) / c.fy
            self._rays = (xn, yn)
        return self._rays

    def register(self, depth: np.ndarray) -> np.ndarray:
        """The colour camera's HxW float32 depth in metres (0 where nothing lands) of ``depth``
        (the depth camera's HxW metres, 0 or non-finite invalid)."""
        xn, yn = self.rays()
        z = depth.astype(np.float64)
        valid = np.isfinite(z) & (z > 0)
        z = z[valid]
        points = np.stack([xn[valid] * z, yn[valid] * z, z])
        R, t = self.T_color_depth[:3, :3], self.T_color_depth[:3, 3:4]
        x, y, zc = R @ points + t
        c = self.color_camera
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / zc
            u = np.trunc(c.fx * x * inv + c.cx + 0.5)  # C++ int(): toward zero, as the node
            v = np.trunc(c.fy * y * inv + c.cy + 0.5)
        keep = (zc > 0) & (u >= 0) & (u < c.width) & (v >= 0) & (v < c.height)
        index = v[keep].astype(np.int64) * c.width + u[keep].astype(np.int64)
        out = np.full(c.width * c.height, np.inf)
        np.minimum.at(out, index, zc[keep])  # the nearest surface wins
        out[~np.isfinite(out)] = 0.0
        return out.reshape(c.height, c.width).astype(np.float32)


def registration_for(
    info: CalibrationMsg | None,
    topic: str,
    depth_frame: str,
    color_camera: CameraModel,
    color_frame: str,
    tf: TfBuffer,
    where: str,
) -> Registration:
    """The registration of a depth camera whose first camera info (of ``topic``) is ``info``,
    into ``color_camera`` (optical frame ``color_frame``), with the transform between the two
    frames from ``tf``; an InputError naming both frames where the TF has none."""
    if info is None:
        raise InputError(f"{where}: its camera-info topic {topic} has no messages")
    depth_frame = (info.frame_id or depth_frame).lstrip("/")
    color_frame = color_frame.lstrip("/")
    T = None
    if depth_frame in tf.frames and color_frame in tf.frames:
        try:
            T = tf.lookup(color_frame, depth_frame, info.stamp_ns)
        except InputError:
            T = None
    if T is None:
        raise InputError(
            f"{where} is in frame {depth_frame!r}, not the colour camera's {color_frame!r}, and "
            "the TF has no transform between the two (usually on /tf_static) to register it with"
        )
    return Registration(camera_of(info), color_camera, T)
