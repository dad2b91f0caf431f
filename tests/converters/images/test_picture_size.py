"""The picture size a video packet declares, read before a decoder sees it
(converters/images/picture_size.py): judged against the streams PyAV's encoders write (libx264,
libx265, libvpx-vp9, SVT-AV1) at several sizes, profiles and chroma formats, and against
headers written bit by bit from the specifications that declare pictures past the image limit
(a ~1 MB VP9 stream declaring 30000x30000 reached 4.2 GB in libvpx before it was refused)."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np
import pytest
from helpers import (
    av1_sequence_header,
    h264_sps,
    h265_sps,
    refused,
    run,
    write_video_log,
)

from akfs_log.converters.images import picture_size, video
from akfs_log.errors import ConfigError, InputError

ENCODERS = {"h264": "libx264", "h265": "libx265", "vp9": "libvpx-vp9", "av1": "libsvtav1"}


def encode(encoder: str, width: int, height: int, pix_fmt="yuv420p", options=None, frames=3):
    try:
        ctx = av.CodecContext.create(encoder, "w")
    except Exception:
        pytest.skip(f"{encoder} is not in this PyAV build")
    ctx.width, ctx.height, ctx.pix_fmt = width, height, pix_fmt
    ctx.time_base = Fraction(1, 30)
    ctx.options = options or {}
    rng = np.random.default_rng(width * height)
    packets = []
    for i in range(frames):
        frame = av.VideoFrame.from_ndarray(
            rng.integers(0, 255, (height, width, 3), dtype=np.uint8), format="rgb24"
        )
        frame.pts = i
        packets += [bytes(p) for p in ctx.encode(frame)]
    return packets + [bytes(p) for p in ctx.encode(None)]


def coded(codec: str, width: int, height: int, interlaced: bool = False) -> tuple[int, int]:
    """The size the encoder codes: H.264 in 16x16 macroblocks (cropped on output; interlaced,
    in pairs of them a column), H.265 in its minimum coding blocks of 8, VP9 and AV1 exactly."""
    if codec == "h264":
        rows = 32 if interlaced else 16
        return -(-width // 16) * 16, -(-height // rows) * rows
    if codec == "h265":
        return -(-width // 8) * 8, -(-height // 8) * 8
    return width, height


CASES = [
    ("h264", 160, 120, "yuv420p", {"profile": "baseline"}),
    ("h264", 200, 150, "yuv420p", {"profile": "high", "x264-params": "cqm=jvt"}),
    ("h264", 176, 144, "yuv444p", {"profile": "high444"}),
    ("h264", 320, 240, "yuv420p", {"x264-params": "interlaced=1"}),  # frame_mbs_only 0
    ("h265", 200, 150, "yuv420p", {"x265-params": "log-level=none"}),
    ("h265", 640, 360, "yuv444p", {"x265-params": "log-level=none"}),
    ("vp9", 200, 150, "yuv420p", {}),
    ("vp9", 130, 98, "yuv444p", {}),  # profile 1: its colour config's subsampling bits
    ("av1", 200, 150, "yuv420p", {"preset": "12"}),
    ("av1", 64, 64, "yuv420p", {"preset": "12"}),
]


@pytest.mark.parametrize("codec, width, height, pix_fmt, options", CASES)
def test_the_declared_size_is_the_size_the_encoder_codes(codec, width, height, pix_fmt, options):
    packets = encode(ENCODERS[codec], width, height, pix_fmt, options)
    sizes = [picture_size.declared_sizes(codec, p) for p in packets]
    interlaced = "interlaced" in options.get("x264-params", "")
    assert sizes[0] == [coded(codec, width, height, interlaced)], sizes
    # what a decoder makes of the same stream
    decoder = video.VideoDecoder(codec, "test")
    frames = [f for p in packets for f in decoder.decode(p)] + decoder.decode(None)
    assert frames and all(rgb.shape[:2] == (height, width) for _, rgb, _ in frames)
    if codec in ("h264", "h265", "av1"):  # only the keyframe carries a parameter set here
        assert all(s in ([], sizes[0]) for s in sizes)
    else:  # every VP9 frame says its size, or that it is a reference's
        assert all(s in ([], sizes[0]) for s in sizes[1:])


def test_headers_written_from_the_specifications_read_back():
    for sub_layers in (0, 1, 3):
        got = picture_size.declared_sizes("h265", h265_sps(1920, 1080, sub_layers))
        assert got == [(1920, 1080)]
    for timing in (False, True):
        assert picture_size.declared_sizes("av1", av1_sequence_header(640, 480, timing)) == [
            (640, 480)
        ]


def bombs() -> dict[str, bytes]:
    import bombs

    vp9 = encode("libvpx-vp9", 160, 120, frames=1)[0]
    return {
        "h264": h264_sps(1875, 1875),
        "h265": h265_sps(30000, 30000),
        "vp9": bombs.vp9_frame_size(vp9, 30000, 30000),
        "av1": av1_sequence_header(30000, 30000, timing=True),
    }


@pytest.mark.parametrize("codec", ["h264", "h265", "vp9", "av1"])
def test_a_packet_declaring_a_picture_past_the_limit_is_refused_before_decoding(codec):
    decoder = video.VideoDecoder(codec, "log.mcap /cam/video")
    with pytest.raises(InputError) as raised:
        decoder.decode(bombs()[codec])
    said = str(raised.value)
    assert said.startswith("log.mcap /cam/video: the ") and "30000x30000 picture" in said
    assert "AKFS_MAX_IMAGE_PIXELS" in said and "16777216 pixels" in said


def test_the_image_limit_can_be_raised(monkeypatch):
    monkeypatch.setenv("AKFS_MAX_IMAGE_PIXELS", str(30000 * 30000))
    assert picture_size.declared_sizes("av1", av1_sequence_header(30000, 30000)) == [(30000, 30000)]
    decoder = video.VideoDecoder("h265", "t")
    with pytest.raises(InputError, match="30000x30000 picture"):  # a side beyond 16384
        decoder._check_size(h265_sps(30000, 30000))
    decoder._check_size(h265_sps(8000, 6000))  # 48 Mpx: within the raised limit
    monkeypatch.setenv("AKFS_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(ConfigError, match="AKFS_MAX_IMAGE_PIXELS must be a number of pixels"):
        decoder._check_size(h265_sps(64, 64))


@pytest.mark.parametrize(
    "codec, data",
    [("h264", b"\x00\x00\x01\x67\x64"), ("h265", b"\x00\x00\x01\x42\x01\x01"),
     ("vp9", b"\x82\x49"), ("av1", b"\x0a\x05\x00\x00"), ("av1", b"\x0a\xff\xff")],
)  # fmt: skip
def test_a_declaring_header_cut_short_is_damage(codec, data):
    with pytest.raises(video.DamagedPacketError, match="header cannot be read"):
        video.VideoDecoder(codec, "t").decode(data)


def test_a_vp9_log_declaring_a_huge_picture_is_refused_in_one_line(tmp_path):
    """The red team's case: libvpx reached 4.2 GB on a ~1 MB stream declaring 30000x30000,
    then said "no usable frame". The same log with honest sizes decodes."""
    import bombs

    source = write_video_log(tmp_path / "h264.mcap", "foxglove-h264")
    honest = bombs.vp9_log(tmp_path / "vp9.mcap", source)
    result = run("process", honest, tmp_path / "honest.mcap", "--quiet")
    assert result.exit_code == 0, result.output
    bomb = bombs.vp9_log(tmp_path / "bomb.mcap", source, (30000, 30000))
    refused(run("process", bomb, tmp_path / "o.mcap"), "vp9 stream declares a 30000x30000 "
            "picture", "/cam/color/video")  # fmt: skip
    assert not (tmp_path / "o.mcap").exists()
