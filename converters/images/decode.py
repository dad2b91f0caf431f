"""One image message decoded, whatever its transport: raw encodings as cv_bridge converts them
(:mod:`.encodings`), image_transport's compressed and compressedDepth (:mod:`.transports`), or a
video frame the stream decoded (:mod:`.video`).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import EncodedImage

from .encoded import ImageMsg
from .encodings import raw_color, raw_depth
from .sizes import standard_codec
from .transports import compressed_color, compressed_depth, parse_format


def decode_color(img: ImageMsg, where: str, reduce: int = 1) -> np.ndarray:
    """HxWx3 uint8 RGB of a colour image message (raw: :mod:`.encodings`; compressed:
    :mod:`.transports`, a JPEG at 1/``reduce`` of its size where ``reduce`` is 2, 4 or 8)."""
    if img.video:
        assert img.pixels is not None, "video frames are decoded in the stream (video.py)"
        return img.pixels
    if img.compressed:
        return compressed_color(img.data, img.encoding, where, reduce)
    return raw_color(img.data, img.encoding, img.width, img.height, img.step, img.big_endian, where)


def decode_depth_units(
    img: ImageMsg, where: str, depth_scale: float | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(metres, units)``: HxW float32 metres (16UC1/mono16: mm unless ``depth_scale`` says how
    many units make a metre; 32FC1: metres) and, for 16-bit depth, the raw uint16 values (for
    lossless re-writing; None for 32FC1), from one decode. Compressed: image_transport's
    ``compressedDepth`` or a 16-bit PNG (:mod:`.transports`)."""
    if img.compressed:
        return compressed_depth(img.data, img.encoding, where, depth_scale)
    return raw_depth(
        img.data, img.encoding, img.width, img.height, img.step, img.big_endian, where, depth_scale
    )


def standard_image(rgb: ImageMsg) -> EncodedImage | None:
    """A compressed colour image's bytes as a viewer would show them (an 8-bit PNG or a JPEG
    holding BGR, i.e. a standard image), labelled by its bytes; None where they are not (an
    RGB-ordered array, 16 bits): writers re-encode the decoded image then."""
    if not rgb.compressed or rgb.video:
        return None
    try:
        fmt = parse_format(rgb.encoding)
    except InputError:
        return None
    codec = standard_codec(rgb.data)
    if codec is None or fmt.target.startswith("rgb") or fmt.target.endswith("16"):
        return None
    return EncodedImage(rgb.data, codec)
