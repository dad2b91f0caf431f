"""Video-coded colour: one access unit a message (``foxglove.CompressedVideo`` and its ROS
twins, ``ffmpeg_image_transport``'s ``FFMPEGPacket``), decoded with PyAV (FFmpeg's libavcodec).

A video stream is a chain: a frame decodes only from the stream's last keyframe on. So the colour
messages are decoded here, in log order, before they are paired with depth
(:func:`decoded_stream`): each comes out with its pixels (``ImageMsg.pixels``), or is skipped and
counted with its reason (before the first keyframe; a packet the decoder refuses, and the frames
after it up to the next keyframe). Where only some frames are wanted (``export``: the
keyframes), only the stretch from the keyframe before each of them is decoded.

Keyframes are told by the bitstream, as the Foxglove schema defines the formats (h264 and h265:
Annex B, a keyframe an IDR / IRAP access unit with its parameter sets; vp9: a key frame's
uncompressed header; av1: a temporal unit with a sequence header), so a log that starts mid-GOP
is not fed to the decoder until its first keyframe. The decoder's ``max_pixels`` is the image
limit: a stream that declares a larger picture is refused before anything is allocated for it.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, NoReturn

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import fits, image_limit_text, max_image_pixels

from .encoded import ImageMsg
from .picture_size import UnreadableHeaderError, declared_sizes, nal_units

log = logging.getLogger(__name__)

# the formats as the Foxglove schema names them -> FFmpeg's decoders, in order of preference
DECODERS = {"h264": ("h264",), "h265": ("hevc",), "vp9": ("libvpx-vp9", "vp9"),
            "av1": ("libdav1d", "libaom-av1", "av1")}  # fmt: skip
REORDER = 16  # the most frames a decoder may hold back (H.264's and H.265's DPB)
GOP_BYTES = 64 << 20  # packets held undecoded at most, waiting for a wanted frame of their GOP
BEFORE_KEYFRAME = "video frame before the stream's first keyframe"
DAMAGED = "video frame damaged, or after damage until the next keyframe"


def video_format(text: str) -> str | None:
    """The codec of a ``CompressedVideo.format`` or an ``FFMPEGPacket.encoding`` (an encoder's
    name such as ``libx264`` or ``hevc_nvenc``, or ``codec;pixel format;...``): ``h264``,
    ``h265``, ``vp9``, ``av1``, or None."""
    name = text.split(";")[0].strip().lower()
    if name in DECODERS:
        return name
    if "264" in name or "avc" in name:
        return "h264"
    if "265" in name or "hevc" in name:
        return "h265"
    if "vp9" in name:
        return "vp9"
    if "av1" in name or "aom" in name:
        return "av1"
    return None


def _nal_types(data: bytes, h265: bool) -> Iterator[int]:
    """The NAL unit types of an Annex B access unit (after each 00 00 01 start code)."""
    for nal in nal_units(data):
        if nal:
            yield (nal[0] >> 1) & 0x3F if h265 else nal[0] & 0x1F


def is_keyframe(codec: str, data: bytes) -> bool:
    """Whether an access unit can start decoding (see the module docstring)."""
    if codec == "h264":
        types = set(_nal_types(data, h265=False))
        return 5 in types and 7 in types  # an IDR slice, with its SPS
    if codec == "h265":
        types = set(_nal_types(data, h265=True))
        return any(16 <= t <= 23 for t in types) and 33 in types  # IRAP, with its SPS
    if codec == "vp9":  # uncompressed header: frame_marker(2) profile(2) [reserved] show_existing
        if not data:
            return False
        bits = "".join(f"{b:08b}" for b in data[:2])
        if bits[:2] != "10":
            return False
        profile = int(bits[3] + bits[2], 2)
        i = 4 + (profile == 3)
        return bits[i] == "0" and bits[i + 1] == "0"  # not show_existing_frame; KEY_FRAME
    if codec == "av1":  # OBU headers: type in bits 1-4, a size field when bit 6 is set
        i = 0
        while i < len(data):
            head = data[i]
            if (head >> 3) & 0x0F == 1:  # OBU_SEQUENCE_HEADER
                return True
            i += 2 if head & 0x04 else 1  # the extension byte
            if not head & 0x02:
                return False  # no size field: the rest is one OBU
            size, shift = 0, 0
            while i < len(data):
                size |= (data[i] & 0x7F) << shift
                shift += 7
                i += 1
                if not data[i - 1] & 0x80:
                    break
            i += size
        return False
    return False


class DamagedPacketError(InputError):
    """A packet the decoder refuses: the stream goes on at its next keyframe."""


class _FFmpegLog(logging.Handler):
    """FFmpeg's messages (PyAV forwards them to the ``libav`` logger): the last few kept, to
    say why a packet was refused, and never printed as they come."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.recent: deque[str] = deque(maxlen=8)

    def emit(self, record: logging.LogRecord) -> None:
        self.recent.append(record.getMessage())


_LOG = _FFmpegLog()


def _listen() -> None:
    import av.logging

    libav = logging.getLogger("libav")
    if _LOG not in libav.handlers:
        libav.addHandler(_LOG)
        libav.propagate = False
    av.logging.set_level(av.logging.ERROR)


class VideoDecoder:
    """One stream's decoder: packets in, ``(pts, HxWx3 uint8 RGB, corrupt)`` out, in the order
    the decoder gives them (presentation order). A packet it refuses raises
    :class:`DamagedPacketError`; a stream that declares a picture beyond the image limits,
    InputError."""

    def __init__(self, codec: str, where: str) -> None:
        import av

        _listen()
        self.codec, self.where = codec, where
        for name in DECODERS[codec]:
            try:
                self._ctx: Any = av.CodecContext.create(name, "r")
                break
            except (av.error.FFmpegError, ValueError):  # not in this FFmpeg build
                continue
        else:
            raise InputError(f"{where}: no {codec} decoder in this FFmpeg build (PyAV)")
        self._ctx.options = {"max_pixels": str(max_image_pixels())}
        self._ctx.thread_type = "NONE"  # frames come out at once, in order, deterministically

    def decode(self, data: bytes | None, pts: int = 0) -> list[tuple[int, np.ndarray, bool]]:
        """The frames ``data`` completes (None: flush what the decoder holds back). An empty
        packet is refused as damage: to FFmpeg it is the end of the stream, after which the
        decoder refuses every packet ("End of file")."""
        import av

        if data is not None and not len(data):
            raise DamagedPacketError("an empty packet (0 bytes)")
        if data is not None:
            self._check_size(data)
        packet = None if data is None else av.Packet(data)
        if packet is not None:
            packet.pts = pts
        _LOG.recent.clear()
        try:
            frames = self._ctx.decode(packet)
        except av.error.FFmpegError as exc:
            said = list(_LOG.recent)
            for line in said:
                size = re.search(r"Picture size (\d+)x(\d+) (is invalid|exceeds)", line)
                if size:
                    self._refuse(int(size[1]), int(size[2]))
            why = said[-1] if said else exc.strerror
            raise DamagedPacketError(f"the {self.codec} decoder refuses it ({why})") from None
        out = []
        for frame in frames:
            if not fits(frame.width, frame.height):
                self._refuse(frame.width, frame.height)
            rgb = frame.to_ndarray(format="rgb24")
            out.append((int(frame.pts), rgb, bool(frame.is_corrupt)))
        return out

    def _check_size(self, data: bytes) -> None:
        """Refuses a packet that declares a picture beyond the image limit, before the decoder
        allocates for it (libvpx-vp9 would allocate 4 GB for a declared 30000x30000); one whose
        declaring header cannot be read is damage (:class:`DamagedPacketError`)."""
        try:
            sizes = declared_sizes(self.codec, bytes(data))
        except UnreadableHeaderError as exc:
            raise DamagedPacketError(f"its {self.codec} header cannot be read ({exc})") from None
        for width, height in sizes:
            if not fits(width, height):
                self._refuse(width, height)

    def _refuse(self, width: int, height: int) -> NoReturn:
        raise InputError(
            f"{self.where}: the {self.codec} stream declares a {width}x{height} picture, more "
            f"than the image limit ({image_limit_text()}); refusing to decode it"
        ) from None

    def reset(self) -> None:
        """Forget the references (before decoding from another keyframe)."""
        self._ctx.flush_buffers()


Images = Iterable[tuple[str, int, ImageMsg]]
Skip = Callable[..., None]  # (reason, rgb topic, rgb log time, stamp)


def decoded_stream(
    images: Images,
    topic: str,
    where: object,
    skip: Skip,
    wanted: Callable[[int], bool] | None = None,
) -> Iterator[tuple[str, int, ImageMsg]]:
    """``images`` (``(topic, log time, image)`` in log order) with the video messages of
    ``topic`` decoded (``pixels`` set) and the others passed through; frames that cannot be
    decoded are ``skip``-ped with their reason. ``wanted(log time)``: only these frames are
    needed (the others pass undecoded, ``pixels`` None). A video stream's frames come out in
    their presentation order, within :data:`REORDER` messages of where they were."""
    decoder = VideoFrames(topic, where, skip, wanted)
    for item in images:
        if item[0] != topic:
            yield from decoder.ready()
            yield item
            continue
        decoder.add(item[1], item[2])
        yield from decoder.ready()
    decoder.finish()
    yield from decoder.ready(final=True)


class VideoFrames:
    """One video topic's messages in (:meth:`add`), decoded frames out (:meth:`ready`, then
    :meth:`finish`): the decoder, the messages waiting for their frame, and a small heap that
    puts what is done in stamp order (:func:`decoded_stream`; ``--keyframes-only``'s copy)."""

    def __init__(self, topic: str, where: object, skip: Skip, wanted) -> None:
        self.topic, self.where, self._skip, self.wanted = topic, where, skip, wanted
        self.decoder: VideoDecoder | None = None
        self.started = False  # a keyframe was seen
        self.broken = False  # damage since the last keyframe
        self.said = False
        self.fresh = False  # the decoder must forget its references before the next packet
        self.gop: list[tuple[int, int, ImageMsg]] = []  # (pts, log time, msg) not yet fed
        self.gop_bytes = 0  # their packets' bytes (held to GOP_BYTES)
        self.pending: dict[int, tuple[int, ImageMsg]] = {}  # fed, waiting for their frame
        self.done: list[tuple[int, int, int, ImageMsg]] = []  # (stamp, pts, log time, msg)
        self.pts = 0
        self.fed: dict[int, int] = {}  # pts -> log time of the packets fed lately
        self.passing = 0  # undecoded messages in ``done``

    def add(self, log_time: int, msg: ImageMsg) -> None:
        codec = video_format(msg.encoding)
        if codec is None:
            raise InputError(
                f"{self.where} {self.topic} at log time {log_time}: video format "
                f"{msg.encoding!r} is none of {', '.join(DECODERS)}"
            )
        if self.decoder is None:
            self.decoder = VideoDecoder(codec, f"{self.where} {self.topic}")
        pts, self.pts = self.pts, self.pts + 1
        key = is_keyframe(codec, msg.data)
        if not (self.started or key):
            self._skip(BEFORE_KEYFRAME, self.topic, log_time, msg.stamp_ns)
            return
        if key:
            self.started, self.broken = True, False
            if self.wanted is not None:  # a later wanted frame decodes from here
                self.gop, self.gop_bytes, self.fresh = [], 0, True
        needed = self.wanted is None or self.wanted(log_time)
        if not needed and not self.pending:  # nothing waits for the decoder: not decoded
            self.gop.append((pts, log_time, msg))
            self.gop_bytes += len(msg.data)
            self._pass(pts, log_time, msg)
            if self.gop_bytes > GOP_BYTES:  # a long GOP: decoded as it goes, not held
                self._catch_up()
            return
        self._catch_up()
        self._feed(pts, log_time, msg, keep=needed)

    def _catch_up(self) -> None:
        """The decoder fed the stretch since its last packet (from the GOP's keyframe, its
        references forgotten first), quietly."""
        assert self.decoder is not None
        if self.fresh:
            self.decoder.reset()
            self.fresh = False
        for early in self.gop:
            self._feed(*early, keep=False)
        self.gop, self.gop_bytes = [], 0

    def _pass(self, pts: int, log_time: int, msg: ImageMsg) -> None:
        """An undecoded message: on to the heap, which holds it until :data:`REORDER` later
        messages are in (in decoding order a B-frame's stamp comes after a later frame's)."""
        self.passing += 1
        heapq.heappush(self.done, (msg.stamp_ns, pts, log_time, msg))

    def _feed(self, pts: int, log_time: int, msg: ImageMsg, keep: bool) -> None:
        assert self.decoder is not None
        self.fed[pts] = log_time
        if len(self.fed) > 4 * REORDER:
            del self.fed[next(iter(self.fed))]  # the oldest
        if keep:
            self.pending[pts] = (log_time, msg)
        try:
            frames = self.decoder.decode(msg.data, pts)
        except DamagedPacketError as exc:
            self._damage(log_time, str(exc))
            self._lost(pts)
            return
        self._frames(frames)
        while len(self.pending) > REORDER:  # never came out: lost in the decoder
            self._lost(min(self.pending))

    def _frames(self, frames: list[tuple[int, np.ndarray, bool]]) -> None:
        for pts, rgb, corrupt in frames:
            if corrupt:
                self._damage(self.fed.get(pts, -1), "the decoder marks the frame corrupt")
            if pts not in self.pending:
                continue  # decoded on the way to a wanted frame
            log_time, msg = self.pending[pts]
            if self.broken:
                self._lost(pts)
                continue
            del self.pending[pts]
            height, width = rgb.shape[:2]
            decoded = dataclasses.replace(msg, pixels=rgb, width=width, height=height)
            heapq.heappush(self.done, (msg.stamp_ns, pts, log_time, decoded))

    def _damage(self, log_time: int, why: str) -> None:
        self.broken = True
        if not self.said:
            self.said = True
            log.warning(
                "%s %s at log time %d: %s; it and the frames after it up to the next keyframe "
                "are skipped (said once; the summary counts them)",
                self.where, self.topic, log_time, why,
            )  # fmt: skip

    def _lost(self, pts: int) -> None:
        found = self.pending.pop(pts, None)
        if found is not None:
            self._skip(DAMAGED, self.topic, found[0], found[1].stamp_ns)

    def finish(self) -> None:
        if self.decoder is not None and (self.pending or self.wanted is None):
            try:
                self._frames(self.decoder.decode(None))
            except DamagedPacketError as exc:  # what it held back is lost, not the log
                self._damage(max(self.fed.values(), default=-1), str(exc))
        for pts in sorted(self.pending):
            self._lost(pts)

    def ready(self, final: bool = False) -> Iterator[tuple[str, int, ImageMsg]]:
        """What is done, in stamp order: all of it once no waiting message can come before."""
        waiting = min((m.stamp_ns for _, m in self.pending.values()), default=None)
        while self.done:
            stamp, _, log_time, msg = self.done[0]
            if not final and len(self.done) <= REORDER:
                if waiting is not None and waiting < stamp:
                    return  # a frame still in the decoder comes first
                if self.passing:
                    return  # a message left undecoded may be followed by one that goes first
            heapq.heappop(self.done)
            if msg.pixels is None:
                self.passing -= 1
            yield self.topic, log_time, msg
