"""Image sizes from their headers (PNG IHDR, JPEG SOF), read before anything is decoded, so an
image "bomb" (a small file declaring a huge image) is refused before it costs memory. Only PNG and
JPEG are decoded: other formats (TIFF, BMP, WebP, ...) are refused, since their size cannot be
checked first; so is a PNG or JPEG whose header cannot be read.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import struct

from akfs_log.errors import InputError
from akfs_log.frames import fits, image_limit_text

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_OTHERS = (
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"BM", "BMP"),
    (b"RIFF", "WebP"),
    (b"GIF8", "GIF"),
    (b"\x00\x00\x00\x0cjP", "JPEG 2000"),
)
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` a PNG or JPEG declares, or None when the bytes are neither (or the
    header is cut short)."""
    if data.startswith(PNG_MAGIC):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data.startswith(b"\xff\xd8"):
        i = 2
        while i + 9 <= len(data):
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # a fill byte before the marker (ITU T.81 B.1.1.2)
                i += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            if marker in _SOF:
                height, width = struct.unpack(">HH", data[i + 5 : i + 9])
                return int(width), int(height)
            i += 2 + length
    return None


def check_size(data: bytes, where: str, expected: tuple[int, int] | None = None) -> None:
    """Refuses an image whose header declares more than :data:`MAX_IMAGE_SIDE` pixels a side,
    or a size other than ``expected`` (width, height), before it is decoded."""
    size = header_size(data)
    if size is None:
        if data.startswith(PNG_MAGIC) or data.startswith(b"\xff\xd8"):
            raise InputError(f"{where}: the image's header cannot be read; refusing to decode it")
        kind = next((name for magic, name in _OTHERS if data.startswith(magic)), None)
        what = f"{kind} bytes, not a PNG or JPEG image" if kind else "not a PNG or JPEG image"
        raise InputError(
            f"{where}: {what}; only PNG and JPEG images are read (their size is checked before "
            "decoding)"
        )
    width, height = size
    if not fits(width, height):
        raise InputError(
            f"{where}: the image declares {width}x{height} pixels (the image limit: "
            f"{image_limit_text()}); refusing to decode it"
        )
    if expected is not None and (width, height) != expected:
        raise InputError(
            f"{where}: the image is {width}x{height} but the camera model says "
            f"{expected[0]}x{expected[1]}"
        )


def standard_codec(data: bytes) -> str | None:
    """``"png"`` or ``"jpeg"`` when ``data`` is an 8-bit PNG or a JPEG (by its bytes, not a file
    name or a format string): what a viewer shows as it is. None otherwise (a 16-bit PNG, other
    bytes), where writers must re-encode the decoded image."""
    if data.startswith(PNG_MAGIC) and len(data) > 24 and data[12:16] == b"IHDR":
        return "png" if data[24] == 8 else None
    if data.startswith(b"\xff\xd8"):
        return "jpeg"
    return None
