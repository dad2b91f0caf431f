"""Raw ``sensor_msgs/Image`` encodings converted as cv_bridge converts them (``toCvCopy(msg,
"rgb8")``, vision_opencv ``cv_bridge.cpp``): the colour conversion OpenCV's ``cvtColor`` does for
that pair of encodings, then 16-bit values scaled to 8 bits by 255/65535 (rounded, saturated), and
the bytes of a big-endian image swapped first. Depth: 16-bit units or 32-bit float metres.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import fits, image_limit_text, max_image_bytes

# encoding -> (channels, bytes per channel). 8UC1 and 8UC3 carry no colour meaning in ROS; they
# are read as mono8 and bgr8, what OpenCV-based drivers that publish them mean.
COLOR_LAYOUTS = {
    "rgb8": (3, 1),
    "bgr8": (3, 1),
    "rgba8": (4, 1),
    "bgra8": (4, 1),
    "mono8": (1, 1),
    "8uc1": (1, 1),
    "8uc3": (3, 1),
    "rgb16": (3, 2),
    "bgr16": (3, 2),
    "rgba16": (4, 2),
    "bgra16": (4, 2),
    "mono16": (1, 2),
    "yuv422": (2, 1),  # UYVY
    "uyvy": (2, 1),
    "yuv422_yuy2": (2, 1),  # YUYV
    "yuyv": (2, 1),
    "bayer_rggb8": (1, 1),
    "bayer_bggr8": (1, 1),
    "bayer_gbrg8": (1, 1),
    "bayer_grbg8": (1, 1),
    "bayer_rggb16": (1, 2),
    "bayer_bggr16": (1, 2),
    "bayer_gbrg16": (1, 2),
    "bayer_grbg16": (1, 2),
}
DEPTH_LAYOUTS = {"16uc1": "u2", "mono16": "u2", "32fc1": "f4"}


def _conversion(encoding: str) -> int | None:
    """The ``cv2.cvtColor`` code cv_bridge uses from ``encoding`` to rgb8 (None: none needed).
    OpenCV names a Bayer pattern by its second row: ROS ``rggb`` is OpenCV ``BayerBG``."""
    import cv2

    family = encoding.rstrip("0123456789")  # rgb16 -> rgb, bayer_rggb8 -> bayer_rggb
    codes = {
        "rgb": None,
        "bgr": cv2.COLOR_BGR2RGB,
        "rgba": cv2.COLOR_RGBA2RGB,
        "bgra": cv2.COLOR_BGRA2RGB,
        "mono": cv2.COLOR_GRAY2RGB,
        "yuv": cv2.COLOR_YUV2RGB_UYVY,  # yuv422
        "uyvy": cv2.COLOR_YUV2RGB_UYVY,
        "yuv422_yuy": cv2.COLOR_YUV2RGB_YUY2,  # yuv422_yuy2
        "yuyv": cv2.COLOR_YUV2RGB_YUY2,
        "bayer_rggb": cv2.COLOR_BayerBG2RGB,
        "bayer_bggr": cv2.COLOR_BayerRG2RGB,
        "bayer_gbrg": cv2.COLOR_BayerGR2RGB,
        "bayer_grbg": cv2.COLOR_BayerGB2RGB,
    }
    if encoding == "8uc1":
        return cv2.COLOR_GRAY2RGB
    if encoding == "8uc3":
        return cv2.COLOR_BGR2RGB
    return codes[family]


def to_rgb8(array: np.ndarray, encoding: str) -> np.ndarray:
    """HxWx3 uint8 RGB of a decoded image in ``encoding`` (its channels in the encoding's order,
    8 or 16 bits), converted as cv_bridge converts it to rgb8."""
    import cv2

    code = _conversion(encoding)
    image = array if code is None else cv2.cvtColor(array, code)
    if image.dtype == np.uint16:  # cv_bridge: convertTo(CV_8U, 255 / 65535), rounded
        image = cv2.convertScaleAbs(image, alpha=255.0 / 65535.0)
    return np.ascontiguousarray(image)


def raw_color(
    data: bytes, encoding: str, width: int, height: int, step: int, big_endian: bool, where: str
) -> np.ndarray:
    """HxWx3 uint8 RGB of a raw colour image."""
    layout = COLOR_LAYOUTS.get(encoding)
    if layout is None:
        raise InputError(
            f"{where}: unknown colour encoding {encoding!r}; supported: "
            f"{', '.join(sorted(COLOR_LAYOUTS))}"
        )
    channels, size = layout
    if channels == 2 and width % 2:
        raise InputError(f"{where}: a {encoding} image must have an even width, got {width}")
    dtype = np.dtype(np.uint8) if size == 1 else np.dtype(">u2" if big_endian else "<u2")
    array = raw_array(data, width, height, step, dtype, channels, where)
    if dtype.byteorder == ">":
        array = array.astype(np.uint16)
    return to_rgb8(array, encoding)


def raw_depth(
    data: bytes,
    encoding: str,
    width: int,
    height: int,
    step: int,
    big_endian: bool,
    where: str,
    depth_scale: float | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(metres, units)`` of a raw depth image: 16UC1/mono16 in units of ``depth_scale`` per
    metre (mm by default), their uint16 values as ``units``; 32FC1 in metres (non-finite
    values invalid, 0), ``units`` None."""
    kind = DEPTH_LAYOUTS.get(encoding)
    if kind is None:
        raise InputError(
            f"{where}: unknown depth encoding {encoding!r}; supported: 16UC1, 32FC1, mono16"
        )
    dtype = np.dtype((">" if big_endian else "<") + kind)
    raw = raw_array(data, width, height, step, dtype, 1, where)
    if kind == "u2":
        units = raw.astype(np.uint16)
        return units.astype(np.float32) / np.float32(depth_scale or 1000.0), units
    depth = raw.astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    return depth, None


def raw_array(
    data: bytes, width: int, height: int, step: int, dtype: np.dtype, channels: int, where: str
) -> np.ndarray:
    """The ``height x width (x channels)`` array of a raw image's rows (``step`` bytes each, the
    padding after a row dropped), checked against its declared size first."""
    if not fits(width, height):
        raise InputError(
            f"{where}: absurd image size {width}x{height} (the image limit: {image_limit_text()})"
        )
    row = width * channels * dtype.itemsize
    step = step or row
    if step < row:
        raise InputError(f"{where}: step {step} is smaller than a row of {row} bytes")
    if height * step > max_image_bytes():
        raise InputError(
            f"{where}: the image's rows take {height}*{step} bytes (the image limit: "
            f"{image_limit_text()}); refusing to read it"
        )
    if len(data) != height * step:
        raise InputError(
            f"{where}: image data is {len(data)} bytes, expected height*step = "
            f"{height}*{step} = {height * step}"
        )
    rows = np.frombuffer(data, np.uint8).reshape(height, step)[:, :row]
    array = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    return array[..., 0] if channels == 1 else array
