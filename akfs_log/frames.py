"""The common frame model: every source yields :class:`Frame` objects, every selector reads them.

Conventions (the spine of the project, see docs/ARCHITECTURE.md):

* ``rgb``: H x W x 3 ``uint8`` in RGB order.
* ``depth``: H x W ``float32`` metres; 0 or NaN means "no measurement".
* ``pose``: 4 x 4 ``float64`` camera-to-world transform of the camera *optical* frame
  (x right, y down, z forward).
* ``timestamp_ns``: integer nanoseconds; ``index``: 0-based position in the stream.

May import akfs_log.errors only: every layer above may import it (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError

MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 4096 * 4096  # larger than any RGB-D camera's (Azure Kinect: 4096x3072)
IMAGE_LIMIT_VARIABLE = "AKFS_MAX_IMAGE_PIXELS"  # the environment's other limit, if any
# a focal length in pixels, in times the image's longer side: 0.001 is a 179.9 deg pinhole, 1e4 a
# 0.006 deg telephoto; beyond either the projection divides by ~0 or loses the image
FOCAL_RANGE = (1e-3, 1e4)


def max_image_pixels() -> int:
    """The most pixels an image may have: :data:`MAX_IMAGE_PIXELS`, or the environment's
    ``AKFS_MAX_IMAGE_PIXELS`` (a positive integer). Every decoder asks before it allocates."""
    from .errors import ConfigError

    text = os.environ.get(IMAGE_LIMIT_VARIABLE)
    if not text:
        return MAX_IMAGE_PIXELS
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise ConfigError(f"{IMAGE_LIMIT_VARIABLE} must be a number of pixels > 0, got {text!r}")
    return value


def max_image_bytes() -> int:
    """The most bytes one image's rows (or one image message) may take: 3 bytes a pixel of
    :func:`max_image_pixels` (an rgb8 image at the limit; an Azure Kinect's 4096x3072 bgra8)."""
    return 3 * max_image_pixels()


def fits(width: int, height: int) -> bool:
    """Whether an image of ``width`` x ``height`` may be decoded: at most :data:`MAX_IMAGE_SIDE`
    a side and :func:`max_image_pixels` in all (every decoder here asks this
    first)."""
    return (
        0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE
    ) and width * height <= max_image_pixels()


def image_limit_text() -> str:
    """The image limit as error messages name it."""
    pixels = max_image_pixels()
    return (
        f"{pixels} pixels and {max_image_bytes() >> 20} MiB an image, {MAX_IMAGE_SIDE} pixels "
        f"a side; {IMAGE_LIMIT_VARIABLE} raises it"
    )


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels.

    ``distortion`` holds OpenCV-ordered coefficients (k1, k2, p1, p2, k3) of the raw images, or
    ``None`` when the images are already rectified. The selector assumes rectified images.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or not 0 < value <= MAX_IMAGE_SIDE:
                raise InputError(
                    f"camera {name} must be an integer in 1..{MAX_IMAGE_SIDE}, got {value!r}"
                )
            object.__setattr__(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise InputError(f"camera {name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        side = max(self.width, self.height)
        low, high = FOCAL_RANGE
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not low * side <= value <= high * side:
                raise InputError(
                    f"camera {name} = {value:g} px is no focal length of a {self.width}x"
                    f"{self.height} image: it must be within {low:g} to {high:g} times its longer "
                    f"side ({low * side:g} to {high * side:g} px)"
                )
        for name, extent in (("cx", self.width), ("cy", self.height)):
            value = getattr(self, name)
            if not -extent <= value <= 2 * extent:
                raise InputError(
                    f"camera {name} = {value:g} px is no principal point of a {self.width}x"
                    f"{self.height} image: it must lie within one image size of it "
                    f"({-extent} to {2 * extent} px)"
                )
        if self.distortion is not None:
            coeffs = tuple(float(c) for c in self.distortion)
            if not all(np.isfinite(coeffs)):
                raise InputError(f"distortion coefficients must be finite, got {coeffs}")
            object.__setattr__(self, "distortion", coeffs)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the conventional name of the matrix
        """The 3 x 3 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, scale: float) -> CameraModel:
        """The model of the same camera after resizing its images by ``scale``.

        Pixel centres map as ``u' = (u + 0.5) * scale - 0.5``, the convention of ``cv2.resize``.
        """
        width = max(1, round(self.width * scale))
        height = max(1, round(self.height * scale))
        sx, sy = width / self.width, height / self.height
        return CameraModel(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.distortion,
        )


@dataclass(frozen=True, eq=False)
class EncodedImage:
    """An image as the input stored it (written again unchanged where it can be)."""

    data: bytes
    encoding: str  # "png" or "jpeg"


@dataclass(frozen=True, eq=False)
class SourceRef:
    """Where a frame came from in its input, for the writers (log times in ns).

    A log gives ``rgb_topic``/``depth_topic`` and the messages' log times; a dataset folder gives
    ``rgb_file``/``depth_file`` (relative to it) and the image stamps as log times.
    """

    rgb_log_time: int | None = None
    depth_log_time: int | None = None
    rgb_topic: str | None = None
    depth_topic: str | None = None
    rgb_file: str | None = None
    depth_file: str | None = None
    depth_stamp_ns: int | None = None  # the depth image's own stamp, when it differs
    rgb_encoded: EncodedImage | None = None  # the colour image's original bytes
    depth_units: np.ndarray | None = None  # the depth as stored (16-bit units)
    depth_scale: float | None = None  # units per metre of ``depth_units``


QUATERNION_TOLERANCE = 1e-2  # how far from 1 a quaternion's norm may be before it is refused


def unit_quaternions(quaternions: Any) -> np.ndarray:
    """``(x, y, z, w)`` quaternions (one, or N x 4) divided by their norms; a ValueError names
    the first that is not finite or whose norm is further than 1 % from 1."""
    q = np.asarray(quaternions, dtype=np.float64)
    # one quaternion: np.linalg.norm's dot-product path (bit for bit what a single norm gives)
    norms = np.linalg.norm(q, axis=1) if q.ndim == 2 else np.array([np.linalg.norm(q)])
    rows = q.reshape(-1, 4)
    bad = ~np.isfinite(rows).all(axis=1) | ~(np.abs(norms - 1.0) <= QUATERNION_TOLERANCE)
    if bad.any():
        i = int(np.argmax(bad))
        where = f"quaternion {i + 1}: " if q.ndim > 1 else ""
        if not np.isfinite(rows[i]).all():
            raise ValueError(f"{where}NaN or infinite quaternion")
        raise ValueError(f"{where}quaternion norm {norms[i]:.4f} is far from 1")
    unit: np.ndarray = q / (norms[:, None] if q.ndim == 2 else norms[0])
    return unit


def quaternion_matrix(q: Any) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_quaternion(rotation: Any) -> np.ndarray:
    """The unit quaternion ``(x, y, z, w)`` of a 3x3 rotation matrix (Shepperd's method: the
    largest of ``w``, ``x``, ``y``, ``z`` is found first, so no division is by a small number)."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    i = int(np.argmax(np.diag(r)))
    q = np.empty(4)
    if trace >= r[i, i]:
        q[:] = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], 1 + trace
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        q[i] = 1 - trace + 2 * r[i, i]
        q[j] = r[j, i] + r[i, j]
        q[k] = r[k, i] + r[i, k]
        q[3] = r[k, j] - r[j, k]
    unit: np.ndarray = q / np.linalg.norm(q)
    return unit


def slerp(q0: Any, q1: Any, a: float) -> np.ndarray:
    """The unit quaternion a fraction ``a`` of the way from ``q0`` to ``q1`` (both unit, ``(x, y,
    z, w)``) along the shorter arc, at constant angular speed."""
    p, q = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    cos = float(p @ q)
    if cos < 0:  # q and -q are the same rotation: take the shorter way round
        q, cos = -q, -cos
    angle = math.acos(min(cos, 1.0))
    if angle < 1e-9:
        out = p + a * (q - p)
    else:
        s = math.sin(angle)
        out = (math.sin((1 - a) * angle) / s) * p + (math.sin(a * angle) / s) * q
    unit: np.ndarray = out / np.linalg.norm(out)
    return unit


def rotation_angle(rotation: Any) -> float:
    """The angle (radians, 0..pi) of a 3x3 rotation matrix."""
    x, y, z, w = matrix_quaternion(rotation)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def _check_pose(value: Any) -> np.ndarray:
    pose: np.ndarray = np.asarray(value, dtype=np.float64)
    if pose.shape != (4, 4):
        raise InputError(f"pose must be a 4x4 matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise InputError("pose contains NaN or infinite values")
    if not np.allclose(pose[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise InputError(f"pose is not a rigid transform: last row is {pose[3].tolist()}")
    rotation = pose[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-5) or np.linalg.det(rotation) < 0:
        raise InputError("pose rotation is not orthonormal with determinant +1")
    return pose


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame with its pose and camera model (validated at construction)."""

    index: int
    timestamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    camera: CameraModel
    source: SourceRef | None = None

    def __post_init__(self) -> None:
        if int(self.index) != self.index or self.index < 0:
            raise InputError(f"frame index must be a non-negative integer, got {self.index!r}")
        object.__setattr__(self, "index", int(self.index))
        object.__setattr__(self, "timestamp_ns", int(self.timestamp_ns))
        if not isinstance(self.camera, CameraModel):
            raise InputError(f"frame {self.index}: camera must be a CameraModel")
        expected = (self.camera.height, self.camera.width)
        rgb = self.rgb
        if (
            not isinstance(rgb, np.ndarray)
            or rgb.dtype != np.uint8
            or rgb.ndim != 3
            or rgb.shape[2] != 3
        ):
            raise InputError(
                f"frame {self.index}: rgb must be an HxWx3 uint8 array, got "
                f"{getattr(rgb, 'shape', None)} {getattr(rgb, 'dtype', type(rgb).__name__)}"
            )
        if rgb.shape[:2] != expected:
            raise InputError(
                f"frame {self.index}: rgb is {rgb.shape[1]}x{rgb.shape[0]} but the camera model is "
                f"{self.camera.width}x{self.camera.height}"
            )
        depth = self.depth
        if not isinstance(depth, np.ndarray) or depth.ndim != 2:
            raise InputError(
                f"frame {self.index}: depth must be an HxW array, got "
                f"{getattr(depth, 'shape', None)}"
            )
        if depth.dtype != np.float32:
            if depth.dtype.kind != "f":
                raise InputError(
                    f"frame {self.index}: depth must be float32 metres, got {depth.dtype}; convert "
                    "integer depth with its depth scale first"
                )
            depth = depth.astype(np.float32)
            object.__setattr__(self, "depth", depth)
        if depth.shape != expected:
            raise InputError(
                f"frame {self.index}: depth is {depth.shape[1]}x{depth.shape[0]} but rgb is "
                f"{expected[1]}x{expected[0]}; depth must be registered to the colour camera"
            )
        try:
            object.__setattr__(self, "pose", _check_pose(self.pose))
        except InputError as exc:
            raise InputError(f"frame {self.index}: {exc}") from None
