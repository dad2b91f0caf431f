"""Depth registered into the colour camera, by default as librealsense's ``rs2::align`` does it
(IntelRealSense/librealsense, ``src/proc/align.cpp``: :meth:`Registration.footprint`), or as
depth_image_proc's ``register`` node does it (``registration`` "point", below).

The footprint (align.cpp ``align_images`` / ``align_z_to_other``): the two corners of each valid
depth pixel, (x - 0.5, y - 0.5) and (x + 0.5, y + 0.5), are back-projected at its depth, moved
into the colour camera and projected, each rounded as ``int(p + 0.5)``; a pixel whose rectangle
starts left of or above the image, or ends at or past its right or bottom edge, is left out; every
colour pixel of the rectangle gets the pixel's depth, the nearest where several cover it (a
z-buffer). So depth of a lower resolution than the colour covers the colour image without a grid of
holes. Computed in float32 as the C++ does; points behind the colour camera are left out. One
difference: the depth written is the pixel centre's z in the colour camera (as depth_image_proc
writes it), not the depth camera's z that align.cpp copies, which is off by about sin(angle) * x
where the two cameras are turned apart (5 cm at 1 degree and 3 m to the side: measured).

The point registration, as depth_image_proc's ``register`` node does it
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

MAX_BASELINE = 10.0  # m between the depth and the colour camera, at most


@dataclass
class Registration:
    """Registers depth images of ``depth_camera`` into ``color_camera``; ``T_color_depth`` maps
    depth-camera coordinates into the colour camera's (both optical frames)."""

    depth_camera: CameraModel
    color_camera: CameraModel
    T_color_depth: np.ndarray
    footprint: bool = True  # align.cpp's footprint (False: depth_image_proc's point per pixel)
    _rays: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _corners: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _centre: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_color_depth, np.float64)
        with np.errstate(over="ignore"):
            baseline = float(np.linalg.norm(T[:3, 3])) if np.isfinite(T).all() else np.inf
        if not baseline <= MAX_BASELINE:
            far = f"{baseline:.3g} m" if np.isfinite(baseline) else "farther than a float holds"
            raise InputError(
                f"the depth camera is {far} from the colour camera by its transform; no RGB-D "
                f"camera's two are more than {MAX_BASELINE:g} m apart: check the TF between "
                "their optical frames"
            )

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Per depth pixel, the normalised image coordinates (x/z, y/z) of its ray."""
        if self._rays is None:
            c = self.depth_camera
            u, v = np.meshgrid(np.arange(c.width, dtype=np.float64), np.arange(c.height))
            self._rays = _normalised(c, u, v)
        return self._rays

    def register(self, depth: np.ndarray) -> np.ndarray:
        """The colour camera's HxW float32 depth in metres (0 where nothing lands) of ``depth``
        (the depth camera's HxW metres, 0 or non-finite invalid)."""
        return self.register_footprint(depth) if self.footprint else self.register_points(depth)

    def register_footprint(self, depth: np.ndarray) -> np.ndarray:
        """:meth:`register` as align.cpp does (see the module docstring)."""
        if self._corners is None:  # the (H+1) x (W+1) pixel corners' rays, shared by neighbours
            d = self.depth_camera
            self._corners = _rays32(d, d.width + 1, d.height + 1, -0.5)
        xn, yn = self._corners
        z = np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        rows, cols = np.nonzero(z > 0)
        z = z[rows, cols]
        c = self.color_camera
        R = self.T_color_depth[:3, :3].astype(np.float32)
        t = self.T_color_depth[:3, 3].astype(np.float32)
        fx, fy, cx, cy = (np.float32(v) for v in (c.fx, c.fy, c.cx, c.cy))
        ends = []
        for dr in (0, 1):  # the top-left corner, then the bottom-right
            px, py = xn[rows + dr, cols + dr] * z, yn[rows + dr, cols + dr] * z
            ox = R[0, 0] * px + R[0, 1] * py + R[0, 2] * z + t[0]
            oy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * z + t[1]
            oz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * z + t[2]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                u = np.trunc((ox / oz) * fx + cx + np.float32(0.5))  # C++ int(): toward zero
                v = np.trunc((oy / oz) * fy + cy + np.float32(0.5))
            ends.append((u, v, oz))
        (x0, y0, z0), (x1, y1, z1) = ends
        centre = self._centre_z(rows, cols, z, R, t)
        keep = (x0 >= 0) & (y0 >= 0) & (x1 < c.width) & (y1 < c.height) & (z0 > 0) & (z1 > 0)
        keep &= centre > 0
        x0, y0, x1, y1 = (a[keep].astype(np.int64) for a in (x0, y0, x1, y1))
        z = centre[keep]
        out = np.full(c.width * c.height, np.inf, np.float32)
        width, height = (x1 - x0 + 1).clip(0), (y1 - y0 + 1).clip(0)
        for j in range(int(height.max(initial=0))):
            for i in range(int(width.max(initial=0))):
                inside = (width > i) & (height > j)
                index = (y0[inside] + j) * c.width + x0[inside] + i
                np.minimum.at(out, index, z[inside])
        out[~np.isfinite(out)] = 0.0
        return out.reshape(c.height, c.width)

    def _centre_z(self, rows, cols, z, R, t) -> np.ndarray:
        """The z in the colour camera of each depth pixel's centre, in float32."""
        if self._centre is None:
            d = self.depth_camera
            self._centre = _rays32(d, d.width, d.height, 0.0)
        xn, yn = self._centre
        return R[2, 0] * (xn[rows, cols] * z) + R[2, 1] * (yn[rows, cols] * z) + R[2, 2] * z + t[2]

    def register_points(self, depth: np.ndarray) -> np.ndarray:
        """:meth:`register` as depth_image_proc's node does (see the module docstring)."""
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


def _normalised(c: CameraModel, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The normalised image coordinates (x/z, y/z) of the rays through pixels ``u, v`` of
    camera ``c`` (its distortion undone, where it has one)."""
    if c.distortion is not None and any(c.distortion):
        import cv2

        K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1]], np.float64)
        points = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2).astype(np.float64)
        undone = cv2.undistortPoints(points, K, np.array(c.distortion, np.float64))
        return undone[:, 0, 0].reshape(u.shape), undone[:, 0, 1].reshape(u.shape)
    return (u - c.cx) / c.fx, (v - c.cy) / c.fy


def _rays32(
    c: CameraModel, columns: int, rows: int, offset: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_normalised` at the pixel positions ``(u + offset, v + offset)`` (``u`` up to
    ``columns``, ``v`` to ``rows``), in float32 as rs2_deproject_pixel_to_point computes them
    (a distortion is undone by OpenCV, in float64)."""
    f32 = np.float32
    u, v = np.meshgrid(
        np.arange(columns, dtype=f32) + f32(offset), np.arange(rows, dtype=f32) + f32(offset)
    )
    if c.distortion is not None and any(c.distortion):
        xn, yn = _normalised(c, u.astype(np.float64), v.astype(np.float64))
    else:
        xn, yn = (u - f32(c.cx)) / f32(c.fx), (v - f32(c.cy)) / f32(c.fy)
    return xn.astype(f32), yn.astype(f32)
