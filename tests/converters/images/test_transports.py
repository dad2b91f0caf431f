"""image_transport's compressed transports and cv_bridge's raw encodings: images encoded by
``transport_oracle`` (written from image_transport_plugins' publishers and cv_bridge) from the
renderer's truth, decoded by akfs-log's converters."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
import transport_oracle as oracle

from akfs_log.converters.images import decode as m
from akfs_log.converters.images.encodings import raw_color, raw_depth
from akfs_log.converters.images.transports import (
    Format,
    compressed_color,
    compressed_depth,
    parse_format,
    rvl_decode,
    rvl_image,
)
from akfs_log.errors import InputError
from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def rendered():
    """A rendered frame: noisy RGB and Kinect-like depth with invalid pixels (the truth)."""
    return next(iter(render_frames("walking", frames=3, size=(160, 120)))).frame


@pytest.fixture(scope="module")
def vga():
    """The same at 640x480, the size JPEG's quality is judged at (a 160x120 image's textures
    are too fine for 8x8 blocks: PSNR 32.6 dB at quality 90 there, 36.9 here)."""
    return next(iter(render_frames("walking", frames=1, size=(640, 480)))).frame


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / mse)) if mse else float("inf")


# --- RVL -------------------------------------------------------------------------------------


def rvl_cases():
    rng = np.random.default_rng(3)
    sparse = rng.integers(1, 65536, (37, 53)).astype(np.uint16)
    sparse[rng.random(sparse.shape) < 0.4] = 0
    extremes = np.array([[0, 65535, 1, 65535, 0, 0, 0, 2, 65534, 65535]], np.uint16)
    ramp = np.arange(0, 4096, dtype=np.uint16).reshape(64, 64)
    return {
        "sparse": sparse,
        "extremes": extremes,
        "ramp": ramp,
        "zeros": np.zeros((5, 7), np.uint16),
        "no zeros": np.full((3, 9), 1234, np.uint16),
        "ends in zeros": np.array([[5, 6, 7, 0, 0, 0]], np.uint16),
    }


@pytest.mark.parametrize("name", list(rvl_cases()))
def test_rvl_round_trips_exactly_through_the_reference_encoder(name):
    image = rvl_cases()[name]
    stream = oracle.rvl_compress(image)
    # the oracle's own decoder agrees with its encoder (the oracle is sane) ...
    np.testing.assert_array_equal(oracle.rvl_decompress(stream, image.size), image.ravel())
    # ... and akfs-log's vectorised decoder gives the same pixels
    np.testing.assert_array_equal(rvl_decode(stream, image.size).reshape(image.shape), image)


def test_rvl_of_real_depth_round_trips_exactly(rendered):
    mm = np.rint(rendered.depth * 1000).astype(np.uint16)
    assert (mm == 0).any() and (mm > 0).any()
    payload = struct.pack("<II", mm.shape[1], mm.shape[0]) + oracle.rvl_compress(mm)
    np.testing.assert_array_equal(rvl_image(payload, "x"), mm)


@pytest.mark.parametrize(
    "damage, expect",
    [
        (lambda s: s[: len(s) // 2], "damaged"),  # cut short
        (lambda s: s[:8] + b"\xff" * (len(s) - 8), "damaged"),  # runs that overrun the image
    ],
)
def test_damaged_rvl_is_an_input_error(damage, expect):
    image = rvl_cases()["sparse"]
    payload = struct.pack("<II", image.shape[1], image.shape[0]) + oracle.rvl_compress(image)
    with pytest.raises(InputError, match=expect):
        rvl_image(payload[:8] + damage(payload[8:]), "x")


def test_an_rvl_size_bomb_is_refused_before_decoding():
    with pytest.raises(InputError, match="refusing"):
        rvl_image(struct.pack("<II", 100_000, 100_000) + b"\0" * 64, "x")
    with pytest.raises(InputError, match="damaged"):  # more pixels than 10x the bytes allow
        rvl_image(struct.pack("<II", 4000, 4000) + b"\0" * 64, "x")


# --- compressedDepth -------------------------------------------------------------------------


@pytest.mark.parametrize("codec", ["png", "rvl", "png-without-codec-word"])
def test_16uc1_compressed_depth_decodes_losslessly(rendered, codec):
    mm = np.rint(rendered.depth * 1000).astype(np.uint16)
    plain = codec.split("-")[0]
    fmt, data = oracle.compressed_depth(mm, "16UC1", plain, codec_word=codec == plain)
    assert fmt == ("16UC1; compressedDepth" + (f" {plain}" if codec == plain else ""))
    metres, units = compressed_depth(data, fmt.lower(), "x")
    np.testing.assert_array_equal(units, mm)
    np.testing.assert_array_equal(metres, mm.astype(np.float32) / np.float32(1000))


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_32fc1_compressed_depth_is_within_the_quantisation_step(rendered, codec):
    truth = np.where(rendered.depth > 0, rendered.depth, np.nan).astype(np.float32)
    fmt, data = oracle.compressed_depth(truth, "32FC1", codec)
    metres, units = compressed_depth(data, fmt.lower(), "x")
    assert units is None
    valid = np.isfinite(truth)
    np.testing.assert_array_equal(metres > 0, valid)  # invalid (q = 0) stays invalid
    a, _ = oracle.quantisation()
    d = truth[valid].astype(np.float64)
    # q = trunc(A / d + B) <= A / d + B, so A / (q - B) >= d: the decoded depth is at most one
    # quantisation step (d^2 / A, to first order) farther than d, never nearer
    step = d * d / float(a)
    error = metres[valid].astype(np.float64) - d
    assert np.all(error >= -1e-5 * d) and np.all(error <= 1.01 * step + 1e-6)
    assert step.max() < 0.02  # the step is what the test tolerates: at most 2 cm at 7 m


def test_compressed_depth_needs_its_header_and_a_known_codec(rendered):
    mm = np.rint(rendered.depth * 1000).astype(np.uint16)
    fmt, data = oracle.compressed_depth(mm, "16UC1", "png")
    with pytest.raises(InputError, match="no payload"):
        compressed_depth(data[:12], fmt.lower(), "x")
    with pytest.raises(InputError, match="unknown compressedDepth codec"):
        compressed_depth(data, "16uc1; compresseddepth zstd", "x")


# --- compressed colour -----------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_a_jpeg_colour_image_decodes_in_the_right_channel_order(vga, encoding):
    rendered = vga
    fmt, data = oracle.compressed_color(rendered.rgb, encoding, "jpeg", 90)
    assert fmt == f"{encoding}; jpeg compressed bgr8"
    decoded = compressed_color(data, fmt.lower(), "x")
    assert decoded.shape == rendered.rgb.shape and decoded.dtype == np.uint8
    assert psnr(decoded, rendered.rgb) >= 35.0
    swapped = decoded[..., ::-1]
    assert psnr(swapped, rendered.rgb) < psnr(decoded, rendered.rgb) - 3  # order is pinned


def test_a_mono8_jpeg_is_its_gray_image(vga):
    rendered = vga
    fmt, data = oracle.compressed_color(rendered.rgb, "mono8", "jpeg", 90)
    assert fmt == "mono8; jpeg compressed mono8"
    decoded = compressed_color(data, fmt.lower(), "x")
    gray = cv2.cvtColor(rendered.rgb, cv2.COLOR_RGB2GRAY)
    assert np.array_equal(decoded[..., 0], decoded[..., 1])
    assert psnr(decoded[..., 0], gray) >= 35.0


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgb16", "bgra16", "mono8", "mono16"])
def test_png_colour_decodes_exactly_and_16_bits_scale_as_cv_bridge(rendered, encoding):
    fmt, data = oracle.compressed_color(rendered.rgb, encoding, "png")
    decoded = compressed_color(data, fmt.lower(), "x")
    if encoding.startswith("mono"):
        gray = cv2.cvtColor(rendered.rgb, cv2.COLOR_RGB2GRAY)
        np.testing.assert_array_equal(decoded, np.repeat(gray[..., None], 3, axis=2))
    else:  # 8-bit x 257 and back by cv_bridge's 255 / 65535: exact
        np.testing.assert_array_equal(decoded, rendered.rgb)


def test_rgb_target_and_bare_codecs(rendered):
    # an RGB-ordered array written as it is ("... compressed rgb8"): no swap on decoding
    ok, buf = cv2.imencode(".png", rendered.rgb)
    assert ok
    np.testing.assert_array_equal(
        compressed_color(buf.tobytes(), "rgb8; png compressed rgb8", "x"), rendered.rgb
    )
    # a bare codec (Foxglove, old compressed_image_transport): a standard image, BGR in OpenCV
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rendered.rgb, cv2.COLOR_RGB2BGR))
    for fmt in ("png", "PNG"):
        np.testing.assert_array_equal(compressed_color(buf.tobytes(), fmt, "x"), rendered.rgb)


def test_format_strings_parse_as_image_transport_writes_them():
    F = Format
    assert parse_format("rgb8; jpeg compressed bgr8") == F("compressed", "rgb8", "jpeg", "bgr8")
    assert parse_format("mono16; png compressed ") == F("compressed", "mono16", "png", "")
    rvl = F("compresseddepth", "16uc1", "rvl", "")
    assert parse_format("16UC1; compressedDepth rvl") == rvl
    assert parse_format("32FC1; compressedDepth").codec == "png"
    assert parse_format("jpeg") == F("compressed", "", "jpeg", "")
    with pytest.raises(InputError, match="unknown compressed image format"):
        parse_format("rgb8; theora")


def test_reduced_jpeg_decoding_is_the_image_at_that_scale(rendered):
    fmt, data = oracle.compressed_color(rendered.rgb, "rgb8", "jpeg", 90)
    for reduce in (2, 4, 8):
        small = compressed_color(data, fmt, "x", reduce)
        h, w = rendered.rgb.shape[:2]
        assert small.shape == (-(-h // reduce), -(-w // reduce), 3)
        area = cv2.resize(
            rendered.rgb, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_AREA
        )
        assert psnr(small, area) >= 28.0  # the same picture, in RGB order


# --- raw encodings ---------------------------------------------------------------------------


def image_msg(data: bytes, encoding: str, w: int, h: int, step: int, big: bool = False):
    return m.ImageMsg(0, "cam", encoding, False, w, h, step, big, data)


def compressed_msg(fmt: str, data: bytes):
    """A sensor_msgs/CompressedImage as the readers hand it on (no size: the bytes carry it)."""
    return m.ImageMsg(0, "cam", fmt, True, 0, 0, 0, False, data)


@pytest.mark.parametrize("encoding", ["yuv422_yuy2", "yuv422"])
def test_yuv422_decodes_as_the_textbook_inverse(rendered, encoding):
    h, w, _ = rendered.rgb.shape
    data, step = oracle.raw_bytes(rendered.rgb, encoding)
    decoded = m.decode_color(image_msg(data, encoding, w, h, step), "x")
    packed = np.frombuffer(data, np.uint8).reshape(h, w, 2)
    if encoding == "yuv422_yuy2":
        y, u, v = packed[:, :, 0], packed[:, 0::2, 1], packed[:, 1::2, 1]
    else:
        y, u, v = packed[:, :, 1], packed[:, 0::2, 0], packed[:, 1::2, 0]
    expected = oracle.rgb_from_yuv422(y, u, v)
    assert np.abs(decoded.astype(int) - expected.astype(int)).max() <= 2  # rounding of 1.164 ...
    assert psnr(decoded, rendered.rgb) >= 30.0  # what 4:2:2 chroma and 8-bit YUV keep


def blocks(h: int = 48, w: int = 64) -> np.ndarray:
    """Flat 16x16 blocks of distinct colours: a demosaiced interior pixel is exact."""
    rng = np.random.default_rng(5)
    colours = rng.integers(30, 226, (h // 16, w // 16, 3)).astype(np.uint8)
    return np.kron(colours, np.ones((16, 16, 1), np.uint8))


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_decode_to_the_right_channels(pattern):
    rgb = blocks()
    h, w, _ = rgb.shape
    encoding = f"bayer_{pattern}8"
    data, step = oracle.raw_bytes(rgb, encoding)
    decoded = m.decode_color(image_msg(data, encoding, w, h, step), "x")
    interior = np.zeros((h, w), bool)
    for by in range(0, h, 16):
        for bx in range(0, w, 16):
            interior[by + 3 : by + 13, bx + 3 : bx + 13] = True
    interior[:4], interior[-4:], interior[:, :4], interior[:, -4:] = False, False, False, False
    np.testing.assert_array_equal(decoded[interior], rgb[interior])


@pytest.mark.parametrize(
    "encoding", ["rgb16", "bgr16", "rgba16", "bgra16", "mono16", "8UC1", "8UC3"]
)
def test_16_bit_and_generic_colour_encodings(rendered, encoding):
    h, w, _ = rendered.rgb.shape
    data, step = oracle.raw_bytes(rendered.rgb, encoding)
    decoded = raw_color(data, encoding.lower(), w, h, step, False, "x")
    if encoding in ("mono16", "8UC1"):
        gray = cv2.cvtColor(rendered.rgb, cv2.COLOR_RGB2GRAY)
        np.testing.assert_array_equal(decoded, np.repeat(gray[..., None], 3, axis=2))
    else:
        np.testing.assert_array_equal(decoded, rendered.rgb)


def test_big_endian_16_bit_colour_is_byte_swapped(rendered):
    h, w, _ = rendered.rgb.shape
    big = (rendered.rgb.astype(">u2") * 257).tobytes()
    np.testing.assert_array_equal(raw_color(big, "rgb16", w, h, 6 * w, True, "x"), rendered.rgb)


@pytest.mark.parametrize("encoding", ["16UC1", "mono16", "32FC1"])
@pytest.mark.parametrize("big", [False, True])
def test_raw_depth_in_either_byte_order(rendered, encoding, big):
    h, w = rendered.depth.shape
    order = ">" if big else "<"
    if encoding == "32FC1":
        data = rendered.depth.astype(order + "f4").tobytes()
        metres, units = raw_depth(data, encoding.lower(), w, h, 4 * w, big, "x")
        np.testing.assert_array_equal(metres, rendered.depth)
        assert units is None
    else:
        mm = np.rint(rendered.depth * 1000).astype(np.uint16)
        data = mm.astype(order + "u2").tobytes()
        metres, units = raw_depth(data, encoding.lower(), w, h, 2 * w, big, "x")
        np.testing.assert_array_equal(units, mm)


def test_an_odd_width_yuyv_and_an_unknown_encoding_are_input_errors():
    with pytest.raises(InputError, match="even width"):
        raw_color(b"\0" * 2 * 3 * 2, "yuv422_yuy2", 3, 2, 6, False, "x")
    with pytest.raises(InputError, match="unknown colour encoding 'nv24'"):
        raw_color(b"\0" * 12, "nv24", 2, 2, 6, False, "x")


def test_a_compressed_colour_image_is_kept_as_it_came_where_a_viewer_shows_it_so():
    """``standard_image``: the message's own bytes (an 8-bit PNG, or a JPEG of BGR: what a
    viewer shows) passed on unchanged, labelled by their bytes; None where a writer must encode
    the decoded image again (a raw image, an RGB-ordered or 16-bit target, bytes of no standard
    codec, a format string it cannot read)."""
    from akfs_log.converters.images.decode import standard_image
    from akfs_log.frames import EncodedImage

    bgr = np.random.default_rng(3).integers(0, 256, (8, 10, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", bgr)[1].tobytes()
    png = cv2.imencode(".png", bgr)[1].tobytes()

    kept = standard_image(compressed_msg("rgb8; jpeg compressed bgr8", jpeg))
    assert isinstance(kept, EncodedImage) and (kept.data, kept.encoding) == (jpeg, "jpeg")
    kept = standard_image(compressed_msg("bgr8; png compressed bgr8", png))
    assert (kept.data, kept.encoding) == (png, "png")
    assert standard_image(compressed_msg("jpeg", jpeg)).encoding == "jpeg"  # bare codec (Foxglove)
    assert standard_image(image_msg(bgr.tobytes(), "rgb8", 10, 8, 30)) is None  # raw
    for fmt, data in [
        ("rgb8; jpeg compressed rgb8", jpeg),
        ("bgr16; png compressed bgr16", png),
        ("bgr8; jpeg compressed bgr8", b"not an image"),
        ("bgr8; weird", jpeg),
    ]:
        assert standard_image(compressed_msg(fmt, data)) is None, fmt


def test_a_depth_message_is_decoded_with_its_rows_byte_order_and_depth_scale():
    """``decode_depth_units`` passes a message's layout (row step, byte order) and the depth
    scale to the raw and the compressed decoders alike, and names the message in an error."""
    from akfs_log.converters.images.decode import decode_depth_units

    units = np.array([[1000, 2000, 3000], [4000, 0, 9000]], np.uint16)
    padded = np.zeros((2, 8), np.uint8)  # 3 pixels of 2 bytes and 2 bytes of padding a row
    padded[:, :6] = units.astype(">u2").view(np.uint8)
    raw = image_msg(padded.tobytes(), "16uc1", 3, 2, 8, big=True)
    metres, got = decode_depth_units(raw, "here", depth_scale=4000.0)
    np.testing.assert_array_equal(got, units)
    np.testing.assert_allclose(metres[0], [0.25, 0.5, 0.75], rtol=1e-6)
    fmt, data = oracle.compressed_depth(units)
    packed = compressed_msg(fmt.lower(), data)
    metres, got = decode_depth_units(packed, "here", depth_scale=4000.0)
    np.testing.assert_array_equal(got, units)
    np.testing.assert_allclose(metres[0], [0.25, 0.5, 0.75], rtol=1e-6)
    damaged = compressed_msg(fmt.lower(), data[:20])
    with pytest.raises(InputError, match=r"^/depth at log time 7: "):
        decode_depth_units(damaged, "/depth at log time 7")


def test_a_colour_message_is_decoded_with_its_rows_byte_order_and_reduction():
    """``decode_color`` passes a message's layout (size, row step, byte order) to the raw
    decoder and the reduction to the compressed one, and names the message in an error."""
    from akfs_log.converters.images.decode import decode_color

    rgb = np.array([[[65280, 256, 0], [0, 65535, 32768]]], np.uint16)  # 1 row, 2 pixels
    padded = np.zeros((1, 16), np.uint8)  # 12 bytes of pixels, 4 of padding
    padded[:, :12] = rgb.astype(">u2").view(np.uint8).reshape(1, 12)
    raw = image_msg(padded.tobytes(), "rgb16", 2, 1, 16, big=True)
    np.testing.assert_allclose(decode_color(raw, "here"), rgb / 257.0, atol=1)
    bgr = np.random.default_rng(4).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", bgr)[1].tobytes()
    packed = compressed_msg("bgr8; jpeg compressed bgr8", jpeg)
    assert decode_color(packed, "here").shape == (32, 48, 3)
    assert decode_color(packed, "here", reduce=2).shape == (16, 24, 3)
    for bad in (
        compressed_msg("bgr8; jpeg compressed bgr8", jpeg[:30]),
        image_msg(padded.tobytes()[:10], "rgb16", 2, 1, 16, big=True),
    ):
        with pytest.raises(InputError, match=r"^/rgb at log time 7: "):
            decode_color(bad, "/rgb at log time 7")
