"""Compressed images as image_transport's plugins and Foxglove write them, decoded as their
subscribers decode them (ros-perception/image_transport_plugins):

* ``compressed`` (compressed_image_transport): ``format`` is ``"<encoding>; jpeg compressed
  <target>"`` or ``"<encoding>; png compressed <target>"`` (``target`` ``bgr8``/``mono8`` for JPEG,
  ``bgr8``/``bgr16`` for PNG colour, empty for PNG mono); older publishers and Foxglove's
  ``CompressedImage`` write the bare codec (``jpeg``, ``png``), BGR channel order in the file.
* ``compressedDepth`` (compressed_depth_image_transport): ``format`` is ``"<encoding>;
  compressedDepth <codec>"`` (``png`` or ``rvl``; without the codec word, png). ``data`` is a
  12-byte ``ConfigHeader`` (int32 format, float32 ``depthParam[2]``, little-endian) and the
  payload. 16-bit depth is stored as it is; ``32FC1`` as quantised inverse depth ``q``, with
  ``depth = A / (q - B)`` for ``q != 0`` (invalid for 0), ``A, B = depthParam``. An RVL payload is
  uint32 cols, uint32 rows, then the RVL stream (:func:`rvl_decode`).

Sizes are checked before anything is decoded (no image bombs).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import MAX_IMAGE_SIDE, fits

from .encodings import to_rgb8
from .sizes import check_size

CONFIG_HEADER = struct.Struct("<iff")  # ConfigHeader: format (INV_DEPTH = 0), depthParam[2]
RVL_SIZE = struct.Struct("<II")  # cols, rows
COLOR_CODECS = ("jpeg", "jpg", "png", "tiff", "webp", "bmp")


@dataclass(frozen=True)
class Format:
    """What a ``CompressedImage.format`` says, lower case."""

    transport: str  # "compressed" or "compresseddepth"
    encoding: str  # the raw image's encoding before compression ("" when not said)
    codec: str  # "jpeg", "png", "rvl", ...
    target: str  # compressed: the channel order compressed ("bgr8", "mono8", ""); else ""


def parse_format(text: str) -> Format:
    """The transport, encoding, codec and target of a ``format`` string (see the module)."""
    text = text.strip().lower()
    encoding, sep, rest = text.partition(";")
    if not sep:  # a bare codec: Foxglove, or compressed_image_transport before the format header
        return Format("compressed", "", text, "")
    encoding, words = encoding.strip(), rest.split()
    if words and words[0] == "compresseddepth":
        return Format("compresseddepth", encoding, words[1] if len(words) > 1 else "png", "")
    if len(words) >= 2 and words[1] == "compressed":
        return Format("compressed", encoding, words[0], words[2] if len(words) > 2 else "")
    raise InputError(
        f"unknown compressed image format {text!r}: expected '<encoding>; jpeg compressed "
        "<encoding>', '<encoding>; png compressed <encoding>', '<encoding>; compressedDepth "
        "png|rvl' or a bare 'jpeg'/'png'"
    )


def is_depth_format(text: str) -> bool:
    """Whether a ``format`` string is image_transport's ``compressedDepth``."""
    return "compresseddepth" in text.lower()


def _imdecode(data: bytes, flags: int, where: str) -> np.ndarray | None:
    """cv2.imdecode after the header's size is checked; None if unreadable."""
    import cv2

    check_size(data, where)
    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    except cv2.error:
        return None


def compressed_color(data: bytes, text: str, where: str, reduce: int = 1) -> np.ndarray:
    """HxWx3 uint8 RGB of a ``compressed`` image. ``reduce`` (2, 4 or 8): a JPEG is decoded at
    that fraction of its size in the DCT (OpenCV's reduced modes), other codecs at full size."""
    import cv2

    fmt = parse_format(text)
    if fmt.transport != "compressed" or fmt.codec not in COLOR_CODECS:
        raise InputError(f"{where}: {text!r} is not a compressed colour image")
    # The file holds the image in BGR order (the publisher converts to bgr8 / bgr16 / mono8
    # first) unless its target says rgb: then the array it holds is in RGB order already.
    rgb_order = fmt.target.startswith("rgb")
    if fmt.codec in ("jpeg", "jpg"):  # always 8-bit
        flags = {
            2: cv2.IMREAD_REDUCED_COLOR_2,
            4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8,
        }.get(reduce)
        swap = flags is not None and not rgb_order  # the reduced modes decode to BGR only
        if flags is None:
            flags = cv2.IMREAD_COLOR if rgb_order else cv2.IMREAD_COLOR_RGB
        image = _imdecode(data, flags, where)
        if image is None:
            raise InputError(f"{where}: compressed image ({text}) cannot be decoded")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if swap else image
    image = _imdecode(data, cv2.IMREAD_UNCHANGED, where)
    if image is None or image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{where}: compressed image ({text}) cannot be decoded")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels not in (1, 3, 4):
        raise InputError(f"{where}: compressed image ({text}) has {channels} channels")
    order = "rgb" if rgb_order else "bgr"
    encoding = {1: "mono", 3: order, 4: order + "a"}[channels]
    return to_rgb8(image, encoding + ("16" if image.dtype == np.uint16 else "8"))


def compressed_depth(
    data: bytes, text: str, where: str, depth_scale: float | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(metres, units)`` of a ``compressedDepth`` image (or of a ``compressed`` 16-bit
    single-channel PNG): 16-bit depth in units of ``depth_scale`` per metre (mm by default),
    ``units`` its uint16 values; 32FC1 de-quantised from inverse depth, ``units`` None."""
    import cv2

    fmt = parse_format(text)
    if fmt.transport == "compressed":  # a plain 16-bit PNG (what akfs-log's own writers use)
        image = _imdecode(data, cv2.IMREAD_UNCHANGED, where)
        if image is None or image.ndim != 2 or image.dtype != np.uint16:
            raise InputError(f"{where}: compressed depth must be a 16-bit single-channel PNG")
        return image.astype(np.float32) / np.float32(depth_scale or 1000.0), image
    if len(data) <= CONFIG_HEADER.size:
        raise InputError(f"{where}: compressedDepth data of {len(data)} bytes has no payload")
    _, quant_a, quant_b = CONFIG_HEADER.unpack_from(data)
    if fmt.encoding == "32fc1" and not (math.isfinite(quant_a) and quant_a > 0
                                        and math.isfinite(quant_b)):  # fmt: skip
        raise InputError(
            f"{where}: compressedDepth 32FC1 with depthQuantA {quant_a:g}, depthQuantB "
            f"{quant_b:g}: its inverse depth cannot be undone (compressed_depth_image_transport "
            "writes A = q (q + 1) > 0; 16UC1 data labelled 32FC1 has A = B = 0)"
        )
    payload = data[CONFIG_HEADER.size :]
    if fmt.codec == "png":
        q = _imdecode(payload, cv2.IMREAD_UNCHANGED, where)
        if q is None or q.ndim != 2 or q.dtype != np.uint16:
            raise InputError(f"{where}: compressedDepth png payload is not a 16-bit gray PNG")
    elif fmt.codec == "rvl":
        q = rvl_image(payload, where)
    else:
        raise InputError(f"{where}: unknown compressedDepth codec {fmt.codec!r} (png, rvl)")
    if fmt.encoding == "32fc1":
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            depth = np.float32(quant_a) / (q.astype(np.float32) - np.float32(quant_b))
        depth[(q == 0) | ~np.isfinite(depth)] = 0.0
        return depth, None
    if fmt.encoding not in ("16uc1", "mono16"):
        raise InputError(
            f"{where}: compressedDepth of {fmt.encoding or 'no'} encoding; 16UC1 and 32FC1 are "
            "what compressed_depth_image_transport writes"
        )
    return q.astype(np.float32) / np.float32(depth_scale or 1000.0), q


def rvl_image(payload: bytes, where: str) -> np.ndarray:
    """The uint16 image of an RVL payload: cols and rows (uint32), then the RVL stream."""
    if len(payload) < RVL_SIZE.size:
        raise InputError(f"{where}: RVL payload of {len(payload)} bytes has no size")
    cols, rows = RVL_SIZE.unpack_from(payload)
    if not fits(cols, rows):
        raise InputError(
            f"{where}: the RVL image declares {cols}x{rows} pixels (at most {MAX_IMAGE_SIDE} a "
            "side); refusing to decode it"
        )
    stream = payload[RVL_SIZE.size :]
    # the best RVL ratio is 4x: more than 10x is damage (the reference decoder's own check)
    if rows * cols > 5 * max(len(stream), 1):
        raise InputError(
            f"{where}: the RVL image declares {cols}x{rows} pixels in {len(stream)} bytes; "
            "the data is damaged"
        )
    # a valid stream needs at most 8 nibbles a pixel (a run pair of 0 zeros and 1 non-zero, 2
    # nibbles, and a 6-nibble delta): what follows is padding the reference decoder never reads,
    # and decoding it (a 16 MiB pad: 2 GB of nibble arrays) would only cost memory
    stream = stream[: 4 * rows * cols + 8]
    try:
        return rvl_decode(stream, rows * cols).reshape(rows, cols)
    except ValueError as exc:
        raise InputError(f"{where}: RVL data is damaged ({exc})") from None


def rvl_decode(stream: bytes, pixels: int) -> np.ndarray:
    """``pixels`` uint16 values of an RVL stream (Wilson, "Fast Lossless Depth Image
    Compression", 2017; image_transport_plugins' ``RvlCodec::DecompressRVL``).

    The stream is 32-bit little-endian words of eight 4-bit nibbles, the first in the high bits.
    A value is a run of nibbles, 3 bits each, low bits first, a nibble's high bit saying more
    follow. Values come as: a count of zeros, a count of non-zeros, then that many zig-zag
    coded differences to the previous non-zero pixel; repeated until ``pixels`` are decoded.
    Raises ValueError on a stream that ends early or overruns the image."""
    usable = len(stream) - len(stream) % 4
    words = np.frombuffer(stream[:usable], "<u4")
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nibbles = ((words[:, None] >> shifts) & 0xF).astype(np.uint8).ravel()
    last = (nibbles & 0x8) == 0  # the final nibble of a value
    ends = np.flatnonzero(last)
    if ends.size == 0:
        raise ValueError("no value in the stream")
    starts = np.concatenate([[0], ends[:-1] + 1])
    if int((ends - starts).max()) > 10:  # more than 33 bits: no pixel count or value is
        raise ValueError("a value longer than 11 nibbles")
    group = np.repeat(np.arange(ends.size), ends - starts + 1)
    position = np.arange(ends[-1] + 1) - starts[group]
    bits = (nibbles[: ends[-1] + 1] & 0x7).astype(np.int64)
    values = np.add.reduceat(bits << (3 * position), starts)
    values_list = values.tolist()
    lengths: list[int] = []  # alternating zero and non-zero run lengths
    deltas: list[int] = []  # indices into values of each run of non-zeros
    i, done, n = 0, 0, len(values_list)
    while done < pixels:
        if i + 2 > n:
            raise ValueError(f"the stream ends after {done} of {pixels} pixels")
        zeros, nonzeros = values_list[i], values_list[i + 1]
        if done + zeros + nonzeros > pixels or i + 2 + nonzeros > n:
            raise ValueError(f"a run overruns the image at pixel {done}")
        lengths += (zeros, nonzeros)
        deltas.append(i + 2)
        done += zeros + nonzeros
        i += 2 + nonzeros
    runs = np.array(lengths, np.int64)
    nonzero_counts = runs[1::2]
    take = np.repeat(np.array(deltas, np.int64), nonzero_counts)
    first = np.cumsum(nonzero_counts) - nonzero_counts  # each run's first non-zero, overall
    take += np.arange(take.size) - np.repeat(first, nonzero_counts)
    coded = values[take]
    delta = (coded >> 1) ^ -(coded & 1)  # zig-zag
    out = np.zeros(pixels, np.uint16)
    mask = np.repeat(np.tile(np.array([False, True]), runs.size // 2), runs)
    out[mask] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out
