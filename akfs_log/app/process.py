"""``process``: run a selector over an input's frame stream and write the annotated MCAP.

Two passes, so memory stays bounded however long the log is:

1. Selection: the frame stream goes through the selector; each decision (a few numbers), the
   frame's input message log times and its mask PNG (spooled to a temporary file) are kept.
   An offline strategy (the default) has read the stream once already, in its analysis pass;
   for an MCAP or bag without a recording, that pass kept the frames at the analysis scale
   (:mod:`.replay`) and they are what is selected from here: the log is decoded once.
   A TUM folder is written as the ``convert`` channels into a temporary MCAP meanwhile,
   compressed as the output will be, so that pass 2 can copy its chunks as they are; a ROS 1 bag
   or a rosbag2 is first copied whole, every message's bytes as they are, into a temporary
   ``ros1``- or ``ros2``-profile MCAP (:mod:`akfs_log.sinks.bag_mcap`).
2. Copy: every schema, channel, message (bytes unchanged), metadata record and attachment of the
   MCAP is written again, with the annotation messages at their frames' colour log times. When
   no message is to be dropped and the chunks are already compressed as asked, the input's chunks
   are copied as they are (:func:`_copy_chunks`, ~20x cheaper than re-compressing images);
   otherwise message by message in log-time order (:func:`_copy`). Earlier ``/akfs/*`` channels
   and ``akfs`` metadata are dropped (re-processing replaces them); ``keyframes_only`` drops the
   colour, depth and camera-info messages of every frame that is not a keyframe.
"""

from __future__ import annotations

import json
import logging
import struct
import tempfile
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from .. import __version__
from ..converters import FrameSource, SourceOptions, open_source
from ..converters.mcap import damage
from ..errors import AkfsError, InputError, ProcessingError
from ..frames import Frame
from ..jit import numba
from ..progress import NO_PROGRESS, Progress
from ..selection.base import Decision, Selector
from ..selection.registry import StrategySpec
from ..sinks import annotations as ann
from ..sinks.atomic import atomic_file, check_paths, temp_file
from ..sinks.mcap_frames import (
    CALIBRATION_TOPIC,
    CAMERA_FRAME,
    COMPRESSION,
    DEPTH_TOPIC,
    MCAP_COMPRESSION,
    RGB_TOPIC,
    WORLD_FRAME,
    FrameMcapWriter,
    compression_of,
)
from .select import build_selector, prefetch, recorder_for
from .specs import KEEP, OutputOptions, RecordingOptions
from .text import path_size, size_text, value_text

NO_INDEX = -1


@dataclass
class _Record:
    """What pass 2 needs of one frame (or one skipped colour message)."""

    frame_index: int
    stamp_ns: int
    rgb_topic: str | None
    rgb_log: int
    depth_topic: str | None
    depth_log: int | None
    decision: Decision | None  # None: skipped before selection
    reason: str
    pose: np.ndarray | None = None  # keyframes only
    mask_at: tuple[int, int] | None = None  # (offset, length) in the mask spool


@dataclass
class ProcessSummary:
    input: str
    output: str
    strategy: str
    frames: int
    keyframes: int
    kfcr: float
    skipped: dict[str, int]
    wall_seconds: float
    frames_per_second: float
    input_bytes: int
    output_bytes: int
    keyframes_only: bool
    annotations_only: bool = False
    keyframes_by_reason: dict[str, int] = field(default_factory=dict)
    keyframe_indices: list[int] = field(default_factory=list)
    keyframe_timestamps_ns: list[int] = field(default_factory=list)
    salvaged: str | None = None  # with allow_truncated: what could be copied of a damaged input

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def _kind(self) -> str:
        if self.annotations_only:
            return " (annotations only)"
        return " (keyframes only)" if self.keyframes_only else ""

    def describe(self) -> list[tuple[str, str]]:
        """The summary in words, one (name, value) pair per line."""
        skipped, reasons = value_text(self.skipped), self.keyframes_by_reason
        sizes = f"input {size_text(self.input_bytes)} -> output {size_text(self.output_bytes)}"
        return [
            ("output", self.output), ("frames", str(self.frames)),
            ("keyframes", f"{self.keyframes}" + (f" ({value_text(reasons)})" if reasons else "")),
            ("KFCR", f"{self.kfcr:.1f} %"),
            ("skipped", skipped),
            ("wall time", f"{self.wall_seconds:.2f} s ({self.frames_per_second:.1f} frames/s)"),
            ("sizes", sizes + self._kind),
        ] + ([("salvaged", self.salvaged)] if self.salvaged else [])  # fmt: skip


# Masks are large runs of 0 and 255: no row filter and run-length deflate encode them in 40 % of
# the time of OpenCV's defaults (1.4 vs 3.5 ms at 640x480) and half the size.
_MASK_PNG = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_NONE,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_RLE,
]


def _mask_png(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", mask.view(np.uint8) * 255, _MASK_PNG)
    if not ok:
        raise ProcessingError("mask PNG encoding failed")
    return buf.tobytes()


Observer = Callable[[Frame, Decision, int], None]  # frame, decision, colour log time


def _select(
    source: FrameSource,
    frames: Iterable[Frame] | None,
    selector: Selector,
    spool: IO[bytes],
    converted: FrameMcapWriter | None,
    progress: Progress,
    observe: Observer | None = None,
) -> list[_Record]:
    """Pass 1. Frames are read and decoded ahead in one helper thread and mask PNGs encoded in
    another, so that both overlap with the selector."""
    from collections import deque
    from concurrent.futures import Future, ThreadPoolExecutor

    records: list[_Record] = []
    pending: deque[tuple[_Record, Future[bytes]]] = deque()  # oldest first

    def spool_done(wait: bool) -> None:
        while pending and (wait or pending[0][1].done()):
            record, future = pending.popleft()
            png = future.result()
            record.mask_at = (spool.tell(), len(png))
            spool.write(png)

    # One core decodes ahead; the selector's parallel loops get the others. On 2 cores a serial
    # selector beside the decode thread is ~5 % faster than both fighting over the two.
    threads = numba.get_num_threads()
    numba.set_num_threads(max(1, threads - 1))  # this thread's setting only
    try:
        with ThreadPoolExecutor(1, thread_name_prefix="akfs-mask") as encoder:
            for frame, decision in selector.decisions(prefetch(frames or source)):
                if converted is not None:
                    converted.write(frame)
                record = _frame_record(frame, decision, converted is not None)
                records.append(record)
                if observe is not None:
                    observe(frame, decision, record.rgb_log)
                mask = selector.mask
                if mask is not None:  # strategies that do not warp have no mask to annotate
                    pending.append((record, encoder.submit(_mask_png, mask.copy())))
                spool_done(wait=len(pending) > 8)
                progress.step(keyframe=decision.is_keyframe)
            spool_done(wait=True)
    finally:
        numba.set_num_threads(threads)
    for topic, log_time, stamp, reason in source.skipped_frames:
        if converted is not None:
            topic = RGB_TOPIC
        records.append(
            _Record(
                NO_INDEX,
                stamp if stamp is not None else log_time,
                topic,
                log_time,
                None,
                None,
                None,
                f"skipped: {reason}",
            )
        )
    records.sort(key=lambda r: r.rgb_log)
    return records


def _frame_record(frame, decision: Decision, converted: bool) -> _Record:
    src = frame.source
    rgb_log = src.rgb_log_time if src.rgb_log_time is not None else frame.timestamp_ns
    if converted:  # the temporary MCAP's topics (see mcap_frames)
        topics = (RGB_TOPIC, DEPTH_TOPIC)
    else:
        topics = (src.rgb_topic, src.depth_topic)
    return _Record(
        frame.index,
        frame.timestamp_ns,
        topics[0],
        rgb_log,
        topics[1],
        src.depth_log_time,
        decision,
        decision.reason_text,
        frame.pose.copy() if decision.is_keyframe else None,
    )


def _annotate(
    channels: ann.AnnotationChannels, record: _Record, spool, camera_frame: str, world_frame: str
) -> None:
    """Writes the annotation messages of one record at its colour log time."""
    d, at = record.decision, record.rgb_log
    ref = (
        NO_INDEX if d is None or d.reference_keyframe_index is None else d.reference_keyframe_index
    )
    flag = {
        "frame_index": record.frame_index,
        "timestamp": record.stamp_ns,
        "is_keyframe": bool(d and d.is_keyframe),
        "reference_keyframe_index": ref,
        "reason": record.reason,
        "rgb_log_time": record.rgb_log,
        "depth_log_time": record.depth_log or 0,
    }
    channels.decision(ann.KEYFRAME_TOPIC, "KeyframeFlag", flag, at)
    if d is None:
        return
    error = {
        "frame_index": d.frame_index,
        "timestamp": d.timestamp_ns,
        "error": d.error,
        "photo_error": d.photo_error,
        "ssim_error": d.ssim_error,
        "mask_ratio": d.mask_ratio,
    }
    channels.decision(ann.ERROR_TOPIC, "FrameError", error, at)
    threshold = {
        "frame_index": d.frame_index,
        "timestamp": d.timestamp_ns,
        "threshold": d.threshold,
        "adaptive_threshold": d.adaptive_threshold,
        "window_mean": d.window_mean,
        "window_std": d.window_std,
        "refractory": d.refractory,
    }
    channels.decision(ann.THRESHOLD_TOPIC, "Threshold", threshold, at)
    if record.mask_at is not None:
        offset, length = record.mask_at
        spool.seek(offset)
        channels.mask(d.timestamp_ns, camera_frame, spool.read(length), at)
    if d.is_keyframe and record.pose is not None:
        channels.pose(d.timestamp_ns, world_frame, record.pose, at)


class _CalibrationStamps:
    """Header stamps of camera-info messages, decoded only for ``keyframes_only`` (ROS 2 CDR and
    protobuf with their mcap decoders; ROS 1 read off the leading header)."""

    def __init__(self) -> None:
        self._factories = [Ros2DecoderFactory(), ProtobufDecoderFactory()]
        self._decoders: dict[int, Callable[[bytes], Any]] = {}

    def stamp(self, schema: Any, channel: Any, data: bytes) -> int:
        from ..converters import messages as m

        if channel.message_encoding == "ros1":  # a std_msgs/Header first: seq, secs, nsecs
            secs, nsecs = struct.unpack_from("<II", data, 4)
            return secs * 1_000_000_000 + nsecs
        decoder = self._decoders.get(channel.id)
        if decoder is None:
            found = (f.decoder_for(channel.message_encoding, schema) for f in self._factories)
            decoder = self._decoders[channel.id] = next(d for d in found if d is not None)
        return m.as_calibration(m.normalize_schema(schema.name), decoder(data)).stamp_ns


class _Annotator:
    """Writes the annotation messages of ``records`` (sorted by colour log time) in order, as
    far as the copy has got."""

    def __init__(
        self,
        writer,
        profile: str,
        records: list[_Record],
        spool,
        camera_frame: str,
        world_frame: str,
    ) -> None:
        self._channels = ann.annotation_channels(writer, profile)
        self._records = iter(records)
        self._next = next(self._records, None)
        self._spool, self._frames = spool, (camera_frame, world_frame)

    def until(self, log_time: int | None) -> None:
        """Every record not yet written whose colour log time is <= ``log_time`` (None: all)."""
        while self._next is not None and (log_time is None or self._next.rgb_log <= log_time):
            _annotate(self._channels, self._next, self._spool, *self._frames)
            self._next = next(self._records, None)


def _copy(
    mcap_path: Path,
    out: Path,
    records: list[_Record],
    spool,
    metadata: dict[str, str],
    keyframes_only: bool,
    image_topics: set[str],
    calibration_topic: str | None,
    camera_frame: str,
    world_frame: str,
    compression: str,
    chunk_size: int,
    salvage: bool = False,
) -> None:
    keep = set()  # (topic, log time) of the image messages of keyframes
    drop_stamps = set()
    keep_stamps = set()
    for r in records:
        if r.decision is not None and r.decision.is_keyframe:
            keep.add((r.rgb_topic, r.rgb_log))
            if r.depth_log is not None:
                keep.add((r.depth_topic, r.depth_log))
            keep_stamps.add(r.stamp_ns)
        else:
            drop_stamps.add(r.stamp_ns)
    calibration = _CalibrationStamps()
    with open(mcap_path, "rb") as f_in, open(out, "wb") as f_out:
        reader: Any = _Salvaged(f_in) if salvage else make_reader(f_in, validate_crcs=True)
        writer = Writer(f_out, chunk_size=chunk_size, compression=COMPRESSION[compression])
        header = reader.get_header()
        writer.start(profile=header.profile, library=f"akfs-log {__version__}")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}

        def register(schema: Any, channel: Any) -> None:
            sid = 0
            if schema is not None:
                if schema.id not in schema_ids:
                    schema_ids[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                sid = schema_ids[schema.id]
            channel_ids[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata)
            )

        annotator = _Annotator(writer, header.profile, records, spool, camera_frame, world_frame)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic.startswith(ann.TOPIC_PREFIX):
                continue
            annotator.until(message.log_time)
            if keyframes_only:
                if channel.topic in image_topics and (channel.topic, message.log_time) not in keep:
                    continue
                if channel.topic == calibration_topic:
                    stamp = calibration.stamp(schema, channel, message.data)
                    if stamp in drop_stamps and stamp not in keep_stamps:
                        continue
            if channel.id not in channel_ids:
                register(schema, channel)
            writer.add_message(
                channel_ids[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
        summary = reader.get_summary()  # channels that had no message: kept all the same
        schemas, channels = (summary.schemas, summary.channels) if summary else ({}, {})
        for channel in channels.values():
            if channel.id not in channel_ids and not channel.topic.startswith(ann.TOPIC_PREFIX):
                register(schemas.get(channel.schema_id), channel)
        annotator.until(None)
        if salvage:
            metadata["salvaged"] = reader.lost or "the whole file was readable"
        for record in reader.iter_metadata():
            if record.name != ann.METADATA_NAME:
                writer.add_metadata(record.name, dict(record.metadata))
        for att in reader.iter_attachments():
            writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        writer.add_metadata(ann.METADATA_NAME, metadata)
        writer.finish()


class _Salvaged:
    """The readable part of a damaged MCAP (no usable summary), streamed in file order up to
    the damage, as ``mcap recover`` does; quacks like the reader ``_copy`` uses."""

    def __init__(self, stream: IO[bytes]) -> None:
        from mcap.records import Header
        from mcap.stream_reader import StreamReader

        self._stream = stream
        self.lost: str | None = None
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self._metadata: list[Any] = []
        self._attachments: list[Any] = []
        stream.seek(0)
        first = next(iter(StreamReader(stream).records))
        self._header = first if isinstance(first, Header) else None

    def get_header(self) -> Any:
        return self._header

    def get_summary(self) -> Any:
        return self  # the schemas and channels seen

    def iter_messages(self, log_time_order: bool = True) -> Iterator[tuple[Any, Any, Any]]:
        from mcap.records import Attachment, Channel, Message, Metadata, Schema
        from mcap.stream_reader import StreamReader

        self._stream.seek(0)
        read = 0
        try:
            for record in StreamReader(self._stream, validate_crcs=True).records:
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Metadata):
                    self._metadata.append(record)
                elif isinstance(record, Attachment):
                    self._attachments.append(record)
                elif isinstance(record, Message) and record.channel_id in self.channels:
                    channel = self.channels[record.channel_id]
                    read += 1
                    yield self.schemas.get(channel.schema_id), channel, record
        except Exception as exc:  # the damage: everything after it is lost
            self.lost = f"{read} messages copied; the rest is lost ({damage(exc)})"

    def iter_metadata(self) -> Iterator[Any]:
        return iter(self._metadata)

    def iter_attachments(self) -> Iterator[Any]:
        return iter(self._attachments)


def _copyable(summary, compression: str, keyframes_only: bool) -> bool:
    """Whether the copy can take the input's chunks unchanged: nothing is dropped from them, they
    are already compressed as asked (``input``: as they are), indexed, and the summary lists
    their channels."""
    if keyframes_only or summary is None or not summary.chunk_indexes:
        return False
    if any(c.topic.startswith(ann.TOPIC_PREFIX) for c in summary.channels.values()):
        return False  # an earlier run's annotations are inside the chunks: they must go
    wanted = None if compression == KEEP else MCAP_COMPRESSION[compression]
    return all(
        (wanted is None or i.compression == wanted)
        and (i.message_index_offsets or i.uncompressed_size == 0)
        and set(i.message_index_offsets) <= set(summary.channels)
        for i in summary.chunk_indexes
    )


@contextmanager
def reading(path: Path) -> Iterator[None]:
    """The reader boundary of the copy pass: damage of any kind in ``path`` is an InputError
    that says what it is (writing errors and akfs-log's own errors pass through)."""
    try:
        yield
    except (AkfsError, OSError):
        raise
    except (
        Exception
    ) as exc:  # the mcap, zstd, lz4 and protobuf readers' errors, whatever their type
        raise InputError(f"{path}: the file is damaged ({damage(exc)})") from None


def _validate(path: Path, stream: IO[bytes], offset: int, header: Any) -> None:
    """A chunk copied unchanged must be what its CRC says (and decompress): a flipped byte is an
    input error. Reads the chunk at ``offset`` from ``stream``."""
    from ..converters.mcap_records import chunk_records

    try:
        chunk_records(stream, offset, header)
    except ValueError as exc:  # (zstd's and lz4's own errors are met by reading())
        raise InputError(f"{path}: {exc}; the file is damaged") from None


class _DataCrc:
    """The running CRC of a data section, fed its byte ranges in order (on one thread)."""

    def __init__(self, path: Path, stream: IO[bytes]) -> None:
        self.path, self.stream, self.value, self.covered = path, stream, 0, 0

    def upto(self, end: int) -> None:
        self.stream.seek(self.covered)
        while self.covered < end:
            block = self.stream.read(min(end - self.covered, 16 << 20))
            self.value = zlib.crc32(block, self.value)
            self.covered += len(block)

    def check(self, end: int, declared: int) -> None:
        self.upto(end)
        if self.value != declared:
            raise InputError(
                f"{self.path}: data section CRC mismatch: expected {declared:#010x}, computed "
                f"{self.value:#010x}; the file is damaged"
            )


def _copy_chunks(
    mcap_path: Path,
    out: Path,
    summary,
    records: list[_Record],
    spool,
    metadata: dict[str, str],
    camera_frame: str,
    world_frame: str,
    compression: str,
) -> None:
    """The copy pass when :func:`_copyable`: every input chunk and its message indexes are written
    unchanged, each followed by a chunk of the annotations of the frames it holds (colour log
    time up to the chunk's end). A message outside any chunk joins the next annotation chunk.

    The input's data section is walked by record headers; a chunk's bytes are copied by the
    kernel and read only by the CRC check, on a helper thread, where there is one to check."""
    from collections import deque
    from concurrent.futures import Future, ThreadPoolExecutor

    from mcap.opcode import Opcode
    from mcap.records import Attachment, Message, MessageIndex, Metadata

    from ..converters.mcap_records import (
        ChunkHeader,
        data_records,
        declared_data_crc,
        record_at,
    )
    from ..sinks.mcap_copy import ChunkCopyWriter

    checks: deque[Future[None]] = deque()  # the checks run beside the copy (zstd, crc32: no GIL)

    def check(wait: int) -> None:
        while len(checks) > wait:
            checks.popleft().result()

    with (
        open(mcap_path, "rb") as f_in,
        open(mcap_path, "rb") as f_check,  # the helper thread's own
        open(out, "wb") as f_out,
        ThreadPoolExecutor(1, thread_name_prefix="akfs-crc") as helper,
    ):
        writer = ChunkCopyWriter(f_out, MCAP_COMPRESSION[compression])
        profile = make_reader(f_in).get_header().profile
        writer.start(
            profile,
            f"akfs-log {__version__}",
            summary.schemas.values(),
            summary.channels.values(),
        )
        annotator = _Annotator(writer, profile, records, spool, camera_frame, world_frame)
        declared = declared_data_crc(f_in)  # most writers declare none (0)
        data_crc = _DataCrc(mcap_path, f_check) if declared != 0 else None
        chunk: tuple[int, int, ChunkHeader] | None = None
        indexes: list[tuple[MessageIndex, bytes]] = []
        # Every chunk the walk meets must be one the summary indexes, and every indexed one met:
        # a damaged record length would otherwise copy garbage, or skip a chunk, silently.
        indexed = {i.chunk_start_offset: i.chunk_length for i in summary.chunk_indexes}

        def copy_pending() -> None:
            nonlocal chunk, indexes
            if chunk is not None:
                offset, length, header = chunk
                writer.copy_chunk_record(f_in, offset, length, header, indexes)
                annotator.until(header.message_end_time)
                writer.flush_chunk()
            chunk, indexes = None, []

        for opcode, offset, length in data_records(f_in):
            if opcode == Opcode.MESSAGE_INDEX:
                indexes.append(record_at(f_in, offset, MessageIndex, length))
                continue
            copy_pending()
            if data_crc is not None:
                checks.append(helper.submit(data_crc.upto, offset))
            if opcode == Opcode.CHUNK:
                if indexed.pop(offset, None) != length:
                    raise InputError(
                        f"{mcap_path}: the chunk at byte {offset} is not the one the file's "
                        "index lists there; the file is damaged"
                    )
                header = ChunkHeader.read(f_in, offset, length)
                if header.compression or header.uncompressed_crc:
                    checks.append(helper.submit(_validate, mcap_path, f_check, offset, header))
                check(wait=2)  # a damaged chunk still fails the run, a chunk or two later
                chunk = (offset, length, header)
            elif opcode == Opcode.MESSAGE:
                message, _ = record_at(f_in, offset, Message, length)
                writer.add_message(
                    message.channel_id,
                    message.log_time,
                    message.data,
                    message.publish_time,
                    message.sequence,
                )
            elif opcode == Opcode.METADATA:
                meta, _ = record_at(f_in, offset, Metadata, length)
                if meta.name != ann.METADATA_NAME:
                    writer.add_metadata(meta.name, meta.metadata)
            elif opcode == Opcode.ATTACHMENT:
                att, _ = record_at(f_in, offset, Attachment, length)
                writer.add_attachment(
                    att.create_time, att.log_time, att.name, att.media_type, att.data
                )
            elif opcode == Opcode.DATA_END and data_crc is not None:
                assert declared is not None
                checks.append(helper.submit(data_crc.check, offset, declared))
            # Header, schemas and channels were written by start(); indexes are rebuilt.
        if indexed:
            raise InputError(
                f"{mcap_path}: the chunk at byte {min(indexed)} is in the file's index but not "
                "in its data section; the file is damaged"
            )
        copy_pending()
        check(wait=0)
        annotator.until(None)
        writer.add_metadata(ann.METADATA_NAME, metadata)
        writer.finish()


def _profile(source: FrameSource, path: Path) -> str:
    """The MCAP profile of ``source``'s log: its header's for an MCAP, ``ros1``/``ros2`` for a
    bag, none for a folder of images."""
    from ..converters.mcap import McapSource

    if isinstance(source, McapSource):
        with open(path, "rb") as stream, reading(path):
            return make_reader(stream).get_header().profile
    return {"rosbag1": "ros1", "rosbag2": "ros2"}.get(source.format_name, "")


def _write_annotations(
    out: Path,
    profile: str,
    records: list[_Record],
    spool,
    metadata: dict[str, str],
    frames: tuple[str, str],
    compression: str,
    chunk_size: int,
) -> None:
    """``annotations_only``: the annotations and the metadata, at the input frames' log times."""
    with open(out, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
        writer.start(profile=profile, library=f"akfs-log {__version__}")
        _Annotator(writer, profile, records, spool, *frames).until(None)
        writer.add_metadata(ann.METADATA_NAME, metadata)
        writer.finish()


def _copy_annotated(
    mcap_path: Path,
    out: Path,
    records: list[_Record],
    spool,
    metadata: dict[str, str],
    image_topics: set[str],
    calibration_topic: str | None,
    frames: tuple[str, str],
    output: OutputOptions,
    salvage: bool,
) -> None:
    """Pass 2: the whole of ``mcap_path`` with the annotations, chunks copied where they can be."""
    keyframes_only = output.keyframes_only
    with open(mcap_path, "rb") as stream, reading(mcap_path):
        summary = None if salvage else make_reader(stream).get_summary()
    compression = output.compression
    if compression == KEEP:
        compression = compression_of(summary)  # of the chunks this writes
    with reading(mcap_path):
        if _copyable(summary, output.compression, keyframes_only):
            _copy_chunks(mcap_path, out, summary, records, spool, metadata, *frames, compression)
        else:
            _copy(
                mcap_path,
                out,
                records,
                spool,
                metadata,
                keyframes_only,
                image_topics,
                calibration_topic,
                *frames,
                compression,
                output.chunk_size,
                salvage,
            )


def annotate(
    input_path: Path,
    output: OutputOptions,
    source: FrameSource,
    selector: Selector,
    params: Mapping[str, object] | None = None,
    progress: Progress = NO_PROGRESS,
    observe: Observer | None = None,
    before_rename: Callable[[Path, ProcessSummary], None] | None = None,
    started: float | None = None,
    frames: Iterable[Frame] | None = None,
) -> ProcessSummary:
    """Runs ``selector`` over ``source`` (opened from ``input_path``) and writes ``output``.
    ``params`` are the strategy's parameters (recorded in the metadata); ``observe(frame,
    decision, rgb_log_time)`` sees every frame (the Rerun recorder); ``before_rename(tmp,
    summary)`` runs once the output is complete, before it is renamed into place (an exception
    there leaves no output). ``started`` (a ``time.perf_counter()``) is when the run began, if
    earlier (an offline strategy's analysis pass): the summary's wall time counts from there.
    ``frames``: what to select from, if not ``source`` itself (frames an analysis pass kept;
    ``source`` was read to its end then, and still gives the topics, skips and format)."""
    input_path, out = Path(input_path), Path(output.path)
    check_paths({"OUT": out}, [input_path], output.force)
    # the temporary MCAP of a folder or a bag, and --annotations-only, have no input chunks to keep
    compression = "zstd" if output.compression == KEEP else output.compression
    chunk_size, keyframes_only = output.chunk_size, output.keyframes_only
    start = time.perf_counter() if started is None else started
    progress.begin(f"process: {input_path.name}", source.length())
    from ..converters.mcap import McapSource
    from ..converters.roslike import RosLikeSource
    from ..sinks.bag_mcap import write_bag_mcap

    with tempfile.TemporaryFile() as spool, atomic_file(out) as tmp_out:
        converted_path = None
        try:
            only = output.annotations_only  # no copy: nothing but the annotations is written
            if isinstance(source, RosLikeSource):  # an MCAP, or a bag copied whole into one
                mcap_path: Path | None = input_path
                if not isinstance(source, McapSource):
                    mcap_path = None
                    if not only:
                        mcap_path = converted_path = temp_file(out, ".bag.mcap")
                        with open(converted_path, "wb") as stream, reading(input_path):
                            write_bag_mcap(input_path, stream, compression, chunk_size)
                records = _select(source, frames, selector, spool, None, progress, observe)
                image_topics = {source.rgb.topic, source.depth.topic}
                calibration_topic = source.calibration.topic if source.calibration else None
                camera_frame, world_frame = source.camera_frame, source.world_frame
            else:
                mcap_path = None
                if only:
                    records = _select(source, frames, selector, spool, None, progress, observe)
                else:
                    mcap_path = converted_path = temp_file(out, ".convert.mcap")
                    with open(converted_path, "wb") as stream:
                        converted = FrameMcapWriter(stream, compression, chunk_size)
                        records = _select(
                            source, frames, selector, spool, converted, progress, observe
                        )
                        converted.finish({"input": str(input_path), "format": source.format_name})
                image_topics = {RGB_TOPIC, DEPTH_TOPIC}
                calibration_topic = CALIBRATION_TOPIC
                camera_frame, world_frame = CAMERA_FRAME, WORLD_FRAME
            decisions = [r.decision for r in records if r.decision is not None]
            keyframes = [d for d in decisions if d.is_keyframe]
            skipped = dict(source.skipped)
            kfcr = 100.0 * (1 - len(keyframes) / len(decisions)) if decisions else 0.0
            config = getattr(selector, "config", None)
            metadata = {
                "tool": "akfs-log",
                "version": __version__,
                "input": input_path.name,
                "input_format": source.format_name,
                "strategy": selector.name,
                "frames": str(len(decisions)),
                "keyframes": str(len(keyframes)),
                "skipped": str(sum(skipped.values())),
                "skipped_by_reason": json.dumps(skipped),
                "kfcr": f"{kfcr:.4f}",
                "keyframes_only": str(keyframes_only).lower(),
            }
            if config is not None:
                metadata.update({f"param.{k}": str(v) for k, v in config.as_dict().items()})
            for k, v in (params or {}).items():
                metadata[f"param.{k}"] = str(v)
            if only:
                metadata["annotations_only"] = "true"
                profile = _profile(source, input_path)
                ids = (camera_frame, world_frame)
                _write_annotations(
                    tmp_out, profile, records, spool, metadata, ids, compression, chunk_size
                )
            else:
                assert mcap_path is not None
                _copy_annotated(
                    mcap_path,
                    tmp_out,
                    records,
                    spool,
                    metadata,
                    image_topics,
                    calibration_topic,
                    (camera_frame, world_frame),
                    output,
                    salvage=isinstance(source, McapSource) and source.log.truncated is not None,
                )
            seconds = time.perf_counter() - start
            result = ProcessSummary(
                str(input_path),
                str(out),
                selector.name,
                len(decisions),
                len(keyframes),
                kfcr,
                skipped,
                seconds,
                len(decisions) / seconds if seconds > 0 else 0.0,
                path_size(input_path),
                path_size(tmp_out),
                keyframes_only,
                only,
                dict(Counter(str(d.reason) for d in keyframes)),
                [d.frame_index for d in keyframes],
                [d.timestamp_ns for d in keyframes],
                metadata.get("salvaged"),
            )
            if before_rename is not None:
                before_rename(tmp_out, result)
        finally:
            if converted_path is not None:
                converted_path.unlink(missing_ok=True)
    return result


def process(
    input_path: Path,
    output: OutputOptions,
    source: SourceOptions | None = None,
    strategy: StrategySpec | None = None,
    recording: RecordingOptions | None = None,
    progress: Progress = NO_PROGRESS,
) -> ProcessSummary:
    """``akfs-log process``: select keyframes in ``input_path`` with ``strategy`` and write the
    annotated MCAP (and the summary JSON, the Rerun recording) that ``output`` and ``recording``
    ask for."""
    input_path = Path(input_path)
    source = source or SourceOptions()
    strategy = strategy or StrategySpec()
    if Path(output.path).suffix.lower() != ".mcap":
        logging.getLogger("akfs_log").warning(
            "OUT %s does not end in .mcap: Foxglove, Rerun and `akfs-log` tell MCAP files by it",
            output.path,
        )
    rrd = recording.rrd if recording is not None else None
    outputs = {"OUT": Path(output.path), "`summary`": output.summary, "`rrd`": rrd}
    check_paths(outputs, [input_path], output.force, replaceable={"`rrd`"})
    with (
        recorder_for(recording, f"akfs-log process {input_path.name}") as recorder,
        atomic_file(output.summary) if output.summary else nullcontext() as tmp_summary,
    ):
        started = time.perf_counter()
        opened = open_source(input_path, source)
        with _analysis_spool(strategy, opened, recorder is not None) as spool:
            opens = iter([spool.capture(opened)] if spool is not None else [])

            def frames() -> Iterable[Frame]:  # the first analysis captures; later ones re-read
                return next(opens, None) or open_source(input_path, source)

            selector, params = build_selector(strategy, frames, recorder is not None, progress)
            captured = spool is not None and spool.captured > 0
            summary = annotate(
                input_path,
                output,
                opened if captured else open_source(input_path, source),
                selector,
                params,
                progress,
                recorder.log if recorder is not None else None,
                lambda _, s: _write_summary(tmp_summary, s),
                started,
                spool.replay() if spool is not None and captured else None,
            )
    return summary


def _analysis_spool(spec: StrategySpec, source: FrameSource, recording: bool):
    """The spool that spares an offline strategy's second decode, where it can: an MCAP or bag
    input (a folder is converted from full frames in pass 2) and no recording (it shows full
    frames)."""
    from ..converters.roslike import RosLikeSource
    from ..selection.registry import strategy as registered
    from .replay import AnalysisSpool

    if recording or not registered(spec.name).offline or not isinstance(source, RosLikeSource):
        return nullcontext()
    params = spec.resolved()
    return AnalysisSpool(int(params["width"]), full=float(params.get("blur", 0)) > 0)


def _write_summary(path: Path | None, summary: ProcessSummary) -> None:
    if path is not None:
        path.write_text(json.dumps(summary.as_dict(), indent=2) + "\n")


def demo(
    out_dir: Path,
    sample: Path | None = None,
    strategy: StrategySpec | None = None,
    progress: Progress = NO_PROGRESS,
) -> ProcessSummary:
    """``akfs-log demo``: ``process`` on the shipped sample (or ``sample``) into ``out_dir``."""
    from ..samples import sample_path

    folder = sample or sample_path()
    check_paths({"`out_dir`": Path(out_dir)}, [folder], replaceable={"`out_dir`"})
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    output = OutputOptions(
        Path(out_dir) / f"{folder.name}.annotated.mcap",
        force=True,
        summary=Path(out_dir) / "summary.json",
    )
    return process(folder, output, strategy=strategy, progress=progress)
