"""The picture sizes a video packet declares, read from the bitstream's own headers before a
decoder sees it: H.264 and H.265 sequence parameter sets (ITU-T H.264 7.3.2.1.1, H.265
7.3.2.2.1), VP9 frame headers (VP9 bitstream specification 6.2, superframes by annex B) and AV1
sequence headers (AV1 specification 5.5.1; every frame of the sequence is at most the size it
declares). What a decoder allocates follows from these sizes, so the image limit is checked on
them: libvpx, for one, allocates a declared 30000x30000 picture whatever FFmpeg's
``max_pixels`` says.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections.abc import Iterator

Size = tuple[int, int]  # width, height


class UnreadableHeaderError(ValueError):
    """A header that declares a picture size but cannot be read to it."""


class _Bits:
    """MSB-first bits of ``data``; reading past its end raises :class:`UnreadableHeaderError`."""

    def __init__(self, data: bytes) -> None:
        self.value, self.left = int.from_bytes(data, "big"), 8 * len(data)

    def u(self, n: int) -> int:
        if n > self.left:
            raise UnreadableHeaderError("the header ends early")
        self.left -= n
        return (self.value >> self.left) & ((1 << n) - 1)

    def zeros(self, most: int) -> int:
        """Zero bits before the next one bit (which is read), at most ``most``."""
        count = 0
        while not self.u(1):
            count += 1
            if count > most:
                raise UnreadableHeaderError("an Exp-Golomb code too long")
        return count

    def ue(self) -> int:  # H.264 / H.265 9.2: Exp-Golomb, unsigned
        n = self.zeros(31)
        return (1 << n) - 1 + self.u(n)

    def se(self) -> int:
        k = self.ue()
        return (k + 1) // 2 if k % 2 else -(k // 2)

    def uvlc(self) -> int:  # AV1 4.10.3
        n = self.zeros(32)
        return (1 << 32) - 1 if n >= 32 else self.u(n) + (1 << n) - 1


def _rbsp(nal: bytes) -> bytes:
    """A NAL unit's payload with its emulation prevention bytes (00 00 03) removed."""
    return nal.replace(b"\x00\x00\x03", b"\x00\x00")


def nal_units(data: bytes) -> Iterator[bytes]:
    """The NAL units of an Annex B access unit, each from its header byte on."""
    starts = []
    i = data.find(b"\x00\x00\x01")
    while i >= 0:
        starts.append(i + 3)
        i = data.find(b"\x00\x00\x01", i + 3)
    for k, start in enumerate(starts):
        end = starts[k + 1] - 3 if k + 1 < len(starts) else len(data)
        yield data[start:end]


_HIGH_PROFILES = {100, 110, 122, 244, 44, 83, 86, 118, 128, 138, 139, 134, 135}


def _h264_sps(bits: _Bits) -> Size:
    profile = bits.u(8)
    bits.u(16)  # constraint flags, level_idc
    bits.ue()  # seq_parameter_set_id
    if profile in _HIGH_PROFILES:
        chroma = bits.ue()
        if chroma == 3:
            bits.u(1)  # separate_colour_plane_flag
        bits.ue(), bits.ue(), bits.u(1)  # bit depths, qpprime_y_zero_transform_bypass_flag
        if bits.u(1):  # seq_scaling_matrix_present_flag
            for i in range(8 if chroma != 3 else 12):
                if bits.u(1):  # 7.3.2.1.1.1 scaling_list
                    last = following = 8
                    for _ in range(16 if i < 6 else 64):
                        if following:
                            following = (last + bits.se() + 256) % 256
                        last = following or last
    bits.ue()  # log2_max_frame_num_minus4
    order = bits.ue()  # pic_order_cnt_type
    if order == 0:
        bits.ue()
    elif order == 1:
        bits.u(1), bits.se(), bits.se()
        for _ in range(bits.ue()):
            bits.se()
    bits.ue(), bits.u(1)  # max_num_ref_frames, gaps_in_frame_num_value_allowed_flag
    width_mbs, height_units = bits.ue() + 1, bits.ue() + 1
    frame_mbs_only = bits.u(1)
    return 16 * width_mbs, 16 * height_units * (2 - frame_mbs_only)  # before any cropping


def _h265_sps(bits: _Bits) -> Size:
    bits.u(4)  # sps_video_parameter_set_id
    sub_layers = bits.u(3)  # sps_max_sub_layers_minus1
    bits.u(1)
    bits.u(88), bits.u(8)  # profile_tier_level: the general profile, general_level_idc
    present = [(bits.u(1), bits.u(1)) for _ in range(sub_layers)]
    if sub_layers:
        bits.u(2 * (8 - sub_layers))  # reserved_zero_2bits
    for profile, level in present:
        bits.u(88 * profile + 8 * level)
    bits.ue()  # sps_seq_parameter_set_id
    if bits.ue() == 3:  # chroma_format_idc
        bits.u(1)
    return bits.ue(), bits.ue()  # pic_width_in_luma_samples, pic_height_in_luma_samples


def _annex_b(data: bytes, h265: bool) -> Iterator[Size]:
    for nal in nal_units(data):
        if not nal:
            continue
        if h265:
            if (nal[0] >> 1) & 0x3F != 33:
                continue
            if len(nal) > 1 and (nal[0] & 1) << 5 | nal[1] >> 3:  # nuh_layer_id > 0
                raise UnreadableHeaderError("an SPS of another layer (multi-layer H.265)")
            yield _h265_sps(_Bits(_rbsp(nal[2:])))
        elif nal[0] & 0x1F == 7:
            yield _h264_sps(_Bits(_rbsp(nal[1:])))


def _vp9_frames(data: bytes) -> Iterator[bytes]:
    """The frames of a VP9 packet: one, or those a superframe index lists (annex B)."""
    marker = data[-1] if data else 0
    if marker & 0xE0 == 0xC0:
        count, width = (marker & 7) + 1, ((marker >> 3) & 3) + 1
        size = 2 + width * count
        if len(data) >= size and data[-size] == marker:
            at = 0
            for k in range(count):
                field = data[len(data) - size + 1 + k * width :][:width]
                length = int.from_bytes(field, "little")
                yield data[at : at + length]
                at += length
            return
    yield data


def _vp9_frame(frame: bytes) -> Size | None:
    bits = _Bits(frame[:16])  # the frame size lies within a header's first 10 bytes
    if bits.u(2) != 2:
        raise UnreadableHeaderError("not a VP9 frame (its frame marker)")
    low, high = bits.u(1), bits.u(1)
    profile = 2 * high + low
    if profile == 3:
        bits.u(1)
    if bits.u(1):  # show_existing_frame: a frame decoded before
        return None
    key, show, resilient = bits.u(1) == 0, bits.u(1), bits.u(1)
    intra = key or (not show and bits.u(1))
    if not key and not resilient:
        bits.u(2)  # reset_frame_context
    if intra:
        if bits.u(24) != 0x498342:
            raise UnreadableHeaderError("a VP9 frame without its sync code")
        if key or profile > 0:  # color_config
            if profile >= 2:
                bits.u(1)
            rgb = bits.u(3) == 7
            bits.u(0 if rgb else 1)  # color_range
            if profile in (1, 3):
                bits.u(1 if rgb else 3)
        if not key:
            bits.u(8)  # refresh_frame_flags
    else:
        bits.u(8 + 3 * 4)  # refresh_frame_flags, the references and their sign bias
        for _ in range(3):
            if bits.u(1):  # found_ref: a reference's size, checked when it was decoded
                return None
    return bits.u(16) + 1, bits.u(16) + 1


def _leb128(data: bytes, at: int) -> tuple[int, int]:
    value = 0
    for k in range(8):
        if at + k >= len(data):
            raise UnreadableHeaderError("an OBU size runs past the packet")
        value |= (data[at + k] & 0x7F) << (7 * k)
        if not data[at + k] & 0x80:
            return value, at + k + 1
    raise UnreadableHeaderError("an OBU size of more than 8 bytes")


def _av1_sequence(bits: _Bits) -> Size:
    bits.u(3), bits.u(1)  # seq_profile, still_picture
    if bits.u(1):  # reduced_still_picture_header
        bits.u(5)
    else:
        model = False
        if bits.u(1):  # timing_info_present_flag
            bits.u(64)
            if bits.u(1):  # equal_picture_interval
                bits.uvlc()
            model = bool(bits.u(1))
            if model:
                delay = bits.u(5) + 1
                bits.u(32 + 5 + 5)
        initial = bits.u(1)
        for _ in range(bits.u(5) + 1):  # operating points
            bits.u(12)
            if bits.u(5) > 7:
                bits.u(1)  # seq_tier
            if model and bits.u(1):
                bits.u(2 * delay + 1)
            if initial and bits.u(1):
                bits.u(4)
    width_bits, height_bits = bits.u(4) + 1, bits.u(4) + 1
    return bits.u(width_bits) + 1, bits.u(height_bits) + 1  # max_frame_width/height


def _av1(data: bytes) -> Iterator[Size]:
    at = 0
    while at < len(data):
        head = data[at]
        kind, sized = (head >> 3) & 0x0F, head & 0x02
        at += 2 if head & 0x04 else 1
        end = len(data)
        if sized:
            length, at = _leb128(data, at)
            end = at + length
        if kind == 1:  # OBU_SEQUENCE_HEADER
            yield _av1_sequence(_Bits(data[at:end]))
        at = end


def declared_sizes(codec: str, data: bytes) -> list[Size]:
    """The picture sizes ``data`` (one packet of ``codec``: h264, h265, vp9, av1) declares;
    none where it declares none (a frame of the size declared before). Raises
    :class:`UnreadableHeaderError` where a header that declares one cannot be read."""
    try:
        if codec in ("h264", "h265"):
            return list(_annex_b(data, codec == "h265"))
        if codec == "vp9":
            return [s for f in _vp9_frames(data) if (s := _vp9_frame(f)) is not None]
        if codec == "av1":
            return list(_av1(data))
    except UnreadableHeaderError:
        raise
    except (IndexError, ValueError) as exc:
        raise UnreadableHeaderError(str(exc)) from None
    return []
