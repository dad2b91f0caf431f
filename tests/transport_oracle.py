"""Encoders of image_transport's compressed transports and of cv_bridge's raw encodings, written
plainly from the reference implementations, independent of akfs-log's decoders:

* ``compressed_depth``: compressed_depth_image_transport ``encodeCompressedDepthImage``
  (ros-perception/image_transport_plugins, ``compressed_depth_image_transport/src/codec.cpp``):
  the 12-byte ``ConfigHeader`` (int32 format = INV_DEPTH = 0, float32 depthParam[2]) then a PNG
  or RVL payload; 32FC1 quantised as ``q = (uint16)(A / d + B)`` for ``d < depth_max`` (else 0),
  ``A = z0 (z0 + 1)``, ``B = 1 - A / depth_max`` in float32; 16UC1 with values above
  ``depth_max`` mm set to 0. Defaults as the publisher's parameters: depth_max 10 m,
  depth_quantization 100, png_level 3.
* ``rvl_compress`` / ``rvl_decompress``: ``RvlCodec::CompressRVL`` / ``DecompressRVL``
  (``rvl_codec.cpp``), nibble by nibble, as slow as it is plain.
* ``compressed_color``: compressed_image_transport's publisher: ``format = "<encoding>; jpeg
  compressed bgr8"`` (or ``png compressed bgr8|bgr16``), the image converted to that target by
  cv_bridge's rules, then ``cv::imencode``.
* ``raw_bytes``: an rgb8 image as a camera driver would publish it in another encoding (YUYV /
  UYVY by BT.601 studio swing, Bayer by sampling the pattern, 16-bit by x 257), and
  ``rgb_from_yuv422``, the textbook inverse of the YUV to check a decoder against.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

INV_DEPTH = 0


# --- RVL -------------------------------------------------------------------------------------


class _Rvl:
    def __init__(self) -> None:
        self.words: list[int] = []
        self.word = 0
        self.nibbles = 0

    def encode_vle(self, value: int) -> None:
        while True:
            nibble = value & 0x7
            value >>= 3
            if value:
                nibble |= 0x8
            self.word = ((self.word << 4) | nibble) & 0xFFFFFFFF
            self.nibbles += 1
            if self.nibbles == 8:
                self.words.append(self.word)
                self.nibbles = 0
                self.word = 0
            if not value:
                break


def rvl_compress(image: np.ndarray) -> bytes:
    """``CompressRVL`` of a uint16 image's pixels in row-major order."""
    values = [int(v) for v in np.asarray(image, np.uint16).ravel()]
    rvl = _Rvl()
    i, n, previous = 0, len(values), 0
    while i != n:
        zeros = 0
        while i != n and values[i] == 0:
            i += 1
            zeros += 1
        rvl.encode_vle(zeros)
        nonzeros = 0
        p = i
        while p != n and values[p] != 0:
            p += 1
            nonzeros += 1
        rvl.encode_vle(nonzeros)
        for _ in range(nonzeros):
            current = values[i]
            i += 1
            delta = current - previous
            positive = ((delta << 1) ^ (delta >> 31)) & 0xFFFFFFFF
            rvl.encode_vle(positive)
            previous = current
    if rvl.nibbles:
        rvl.words.append((rvl.word << (4 * (8 - rvl.nibbles))) & 0xFFFFFFFF)
    return struct.pack(f"<{len(rvl.words)}I", *rvl.words)


def rvl_decompress(data: bytes, pixels: int) -> np.ndarray:
    """``DecompressRVL``: ``pixels`` uint16 values."""
    words = list(struct.unpack(f"<{len(data) // 4}I", data[: len(data) // 4 * 4]))
    state = {"at": 0, "word": 0, "left": 0}

    def decode_vle() -> int:
        value, bits = 0, 29
        while True:
            if not state["left"]:
                state["word"] = words[state["at"]]
                state["at"] += 1
                state["left"] = 8
            nibble = state["word"] & 0xF0000000
            value |= ((nibble << 1) & 0xFFFFFFFF) >> bits
            state["word"] = (state["word"] << 4) & 0xFFFFFFFF
            state["left"] -= 1
            bits -= 3
            if not nibble & 0x80000000:
                return value

    out: list[int] = []
    previous = 0
    while len(out) < pixels:
        zeros = decode_vle()
        out += [0] * zeros
        nonzeros = decode_vle()
        for _ in range(nonzeros):
            positive = decode_vle()
            delta = (positive >> 1) ^ -(positive & 1)
            previous = (previous + delta) & 0xFFFF
            out.append(previous)
    return np.array(out[:pixels], np.uint16)


# --- compressedDepth -------------------------------------------------------------------------


def quantisation(depth_max: float = 10.0, depth_quantization: float = 100.0):
    """The publisher's (A, B) as float32."""
    z0, dmax = np.float32(depth_quantization), np.float32(depth_max)
    a = np.float32(z0 * (z0 + np.float32(1.0)))
    b = np.float32(np.float32(1.0) - a / dmax)
    return a, b


def compressed_depth(
    depth: np.ndarray,
    encoding: str = "16UC1",
    codec: str = "png",
    depth_max: float = 10.0,
    depth_quantization: float = 100.0,
    png_level: int = 3,
    codec_word: bool = True,
) -> tuple[str, bytes]:
    """``(format, data)`` of a ``compressedDepth`` message of ``depth`` (uint16 mm for 16UC1,
    float32 metres with NaN invalid for 32FC1)."""
    header_a = header_b = 0.0
    if encoding == "32FC1":
        a, b = quantisation(depth_max, depth_quantization)
        d = np.asarray(depth, np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(d < np.float32(depth_max), a / d + b, 0)
        image = np.trunc(np.nan_to_num(q, nan=0.0)).astype(np.uint16)  # C++ float -> ushort
        header_a, header_b = float(a), float(b)
    elif encoding == "16UC1":
        image = np.asarray(depth, np.uint16).copy()
        image[image > np.uint16(depth_max * 1000.0)] = 0
    else:
        raise ValueError(encoding)
    if codec == "png":
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, png_level])
        assert ok
        payload = buf.tobytes()
    else:
        h, w = image.shape
        payload = struct.pack("<II", w, h) + rvl_compress(image)
    header = struct.pack("<iff", INV_DEPTH, header_a, header_b)
    fmt = f"{encoding}; compressedDepth" + (f" {codec}" if codec_word else "")
    return fmt, header + payload


# --- compressed colour -----------------------------------------------------------------------


def compressed_color(
    rgb: np.ndarray, encoding: str = "rgb8", codec: str = "jpeg", quality: int = 90
) -> tuple[str, bytes]:
    """``(format, data)`` of compressed_image_transport's publisher for an image whose raw
    encoding is ``encoding`` (``rgb``: the rgb8 pixels; mono encodings: their gray image,
    16-bit encodings: 8-bit values x 257)."""
    mono = encoding.startswith("mono")
    bits = 16 if encoding.endswith("16") else 8
    image = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY if mono else cv2.COLOR_RGB2BGR)
    if codec == "jpeg":
        target = "mono8" if mono else "bgr8"
        image = (
            cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if mono else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        )
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        fmt = f"{encoding}; jpeg compressed {target}"
    else:
        target = "" if mono else f"bgr{bits}"
        image = (
            cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if mono else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        )
        if bits == 16:
            image = image.astype(np.uint16) * np.uint16(257)
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        fmt = f"{encoding}; png compressed {target}"
    assert ok
    return fmt, buf.tobytes()


# --- raw encodings ---------------------------------------------------------------------------


def _yuv_from_rgb(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BT.601 studio-swing Y (16..235), U and V (16..240), the YUV OpenCV's YUV2RGB_YUY2 /
    _UYVY invert; chroma averaged over each horizontal pair of pixels (4:2:2)."""
    f = rgb.astype(np.float64)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    y = 16.0 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128.0 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128.0 + 0.439 * r - 0.368 * g - 0.071 * b
    u2 = (u[:, 0::2] + u[:, 1::2]) / 2
    v2 = (v[:, 0::2] + v[:, 1::2]) / 2
    q = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    return q(y), q(u2), q(v2)


def rgb_from_yuv422(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The BT.601 studio-swing inverse, each chroma pair shared by its two pixels: an oracle of
    what a YUYV / UYVY decoder must give (within rounding)."""
    yf = y.astype(np.float64) - 16.0
    uf = np.repeat(u.astype(np.float64), 2, axis=1) - 128.0
    vf = np.repeat(v.astype(np.float64), 2, axis=1) - 128.0
    r = 1.164 * yf + 1.596 * vf
    g = 1.164 * yf - 0.391 * uf - 0.813 * vf
    b = 1.164 * yf + 2.018 * uf
    return np.clip(np.rint(np.stack([r, g, b], axis=-1)), 0, 255).astype(np.uint8)


def raw_bytes(rgb: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """``(data, step)`` of an rgb8 image in ``encoding`` (little-endian)."""
    h, w, _ = rgb.shape
    if encoding in ("yuv422_yuy2", "yuv422"):
        y, u, v = _yuv_from_rgb(rgb)
        out = np.empty((h, w, 2), np.uint8)
        if encoding == "yuv422_yuy2":  # Y0 U Y1 V
            out[:, :, 0] = y
            out[:, 0::2, 1], out[:, 1::2, 1] = u, v
        else:  # UYVY: U Y0 V Y1
            out[:, :, 1] = y
            out[:, 0::2, 0], out[:, 1::2, 0] = u, v
        return out.tobytes(), 2 * w
    if encoding.startswith("bayer_"):
        pattern = encoding[6:10]  # e.g. rggb: row 0 = R G, row 1 = G B
        index = {"r": 0, "g": 1, "b": 2}
        out = np.empty((h, w), np.uint8)
        for dy in (0, 1):
            for dx in (0, 1):
                out[dy::2, dx::2] = rgb[dy::2, dx::2, index[pattern[2 * dy + dx]]]
        return out.tobytes(), w
    if encoding in ("rgb16", "bgr16", "rgba16", "bgra16"):
        order = {"rgb16": [0, 1, 2], "bgr16": [2, 1, 0]}.get(encoding)
        if order is None:
            base = rgb[..., [0, 1, 2]] if encoding == "rgba16" else rgb[..., [2, 1, 0]]
            image = np.concatenate([base, np.full((h, w, 1), 255, np.uint8)], axis=2)
        else:
            image = rgb[..., order]
        return (image.astype("<u2") * 257).tobytes(), w * image.shape[2] * 2
    if encoding == "mono16":
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        return (gray.astype("<u2") * 257).tobytes(), 2 * w
    if encoding == "8UC1":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).tobytes(), w
    if encoding == "8UC3":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR).tobytes(), 3 * w
    raise ValueError(encoding)
