"""Copying a log with its annotations added: ``process``'s second pass, and the file it writes.

:func:`copy_annotated` writes every schema, channel, message, metadata record and attachment of
an MCAP again, with the ``/akfs/*`` annotation messages of each frame at its colour log time;
:func:`write_annotations_only` writes the annotations alone. The guarantees are documented on
:func:`copy_annotated`. Reads the input with mcap's readers and
:mod:`akfs_log.converters.containers.mcap_records`; the copy by chunks is :mod:`.chunk_copy`.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from .. import __version__
from ..converters import FrameSource
from ..converters.containers.mcap import damage, decoder_factories, decoder_of
from ..converters.containers.mcap_records import VerifiedChunks
from ..converters.roslike import messages as m
from ..errors import AkfsError, InputError
from .annotations import METADATA_NAME, TOPIC_PREFIX, Annotator, FrameRecord
from .chunk_copy import copy_chunks
from .kept_video import KeptVideo
from .mcap_frames import COMPRESSION, MCAP_COMPRESSION, compression_of


def copy_annotated(
    mcap_path: Path,
    out: Path,
    records: list[FrameRecord],
    spool: IO[bytes],
    metadata: dict[str, str],
    image_topics: set[str],
    calibration_topic: str | None,
    frames: tuple[str, str],
    compression: str | None,
    chunk_size: int,
    keyframes_only: bool = False,
    salvage: bool = False,
    video_topic: str | None = None,
    verified: VerifiedChunks | None = None,
) -> None:
    """Writes ``out``: the whole of the MCAP ``mcap_path`` with the annotations of ``records``
    (sorted by colour log time; their mask PNGs in ``spool``) and the ``akfs`` ``metadata``.

    Guarantees:

    * Every message of the input is written with its bytes, log time, publish time and sequence
      unchanged, and every schema, channel (those without messages too), metadata record and
      attachment; only earlier ``/akfs/*`` channels and ``akfs`` metadata are left out
      (re-processing replaces them). With ``keyframes_only``, the messages of ``image_topics``
      and the camera infos on ``calibration_topic`` of every frame that is not a keyframe are
      left out, nothing else; a video-coded colour topic (``video_topic``) is the one whose
      messages change: its kept frames are re-encoded as PNG images on the same topic
      (:mod:`.kept_video`), since its messages do not decode without those left out.
    * Each annotation message is written at its frame's colour log time, in log-time order with
      the input's messages (``frames``: the camera and world frame ids they name).
    * Damage is an :class:`InputError`: chunk CRCs (and a data section CRC the file declares)
      are checked, every chunk is decompressed, and a data section that disagrees with the
      summary's chunk index is refused.
    * ``salvage`` (``--allow-truncated``, a file without a usable summary): the records are read
      in file order up to the damage, as ``mcap recover`` does; ``metadata["salvaged"]`` says
      how many messages were copied and what was lost.

    Where nothing is to be dropped and the chunks are already compressed as asked
    (``compression``; None: as they are), the chunks are copied unchanged by byte range
    (:func:`~.chunk_copy.copy_chunks`, ~20x cheaper than re-compressing images); otherwise
    message by message in log-time order, into chunks of ``chunk_size`` bytes; ``verified``:
    what pass 1 checked of the chunks it read (those are not decompressed again)."""
    with open(mcap_path, "rb") as stream, reading(mcap_path):
        summary = None if salvage else make_reader(stream).get_summary()
    chunks = compression_of(summary) if compression is None else compression  # of new chunks
    with reading(mcap_path):
        if _copyable(summary, compression, keyframes_only):
            copy_chunks(
                mcap_path, out, summary, records, spool, metadata, *frames, chunks, verified
            )
        else:
            _copy_messages(
                mcap_path,
                out,
                records,
                spool,
                metadata,
                keyframes_only,
                image_topics,
                calibration_topic,
                *frames,
                chunks,
                chunk_size,
                salvage,
                video_topic if keyframes_only else None,
            )


def write_annotations_only(
    out: Path,
    profile: str,
    records: list[FrameRecord],
    spool: IO[bytes],
    metadata: dict[str, str],
    frames: tuple[str, str],
    compression: str,
    chunk_size: int,
) -> None:
    """``--annotations-only``: the annotations and the metadata alone, at the input frames' log
    times, in an MCAP of the input's ``profile``."""
    with open(out, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
        writer.start(profile=profile, library=f"akfs-log {__version__}")
        Annotator(writer, profile, records, spool, *frames).until(None)
        writer.add_metadata(METADATA_NAME, metadata)
        writer.finish()


def log_profile(source: FrameSource, path: Path) -> str:
    """The MCAP profile of ``source``'s log: its header's for an MCAP, ``ros1``/``ros2`` for a
    bag, none for a folder of images."""
    from ..converters.containers.mcap import McapLog

    if isinstance(getattr(source, "reader", None), McapLog):
        with open(path, "rb") as stream, reading(path):
            return str(make_reader(stream).get_header().profile)
    return {"rosbag1": "ros1", "rosbag2": "ros2"}.get(source.format_name, "")


class _CalibrationStamps:
    """Header stamps of camera-info messages, decoded only for ``keyframes_only`` (ROS 2 CDR and
    protobuf with their mcap decoders; ROS 1 read off the leading header)."""

    def __init__(self, where: object) -> None:
        self._factories = decoder_factories(where)
        self._decoders: dict[int, Callable[[bytes], Any]] = {}

    def stamp(self, schema: Any, channel: Any, data: bytes) -> int:
        if channel.message_encoding == "ros1":  # a std_msgs/Header first: seq, secs, nsecs
            secs, nsecs = struct.unpack_from("<II", data, 4)
            return secs * 1_000_000_000 + nsecs
        decoder = self._decoders.get(channel.id)
        if decoder is None:
            decoder = self._decoders[channel.id] = decoder_of(self._factories, channel, schema)
        return m.as_calibration(m.normalize_schema(schema.name), decoder(data)).stamp_ns


def _copy_messages(
    mcap_path: Path,
    out: Path,
    records: list[FrameRecord],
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
    video_topic: str | None = None,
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
    calibration = _CalibrationStamps(mcap_path)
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

        annotator = Annotator(writer, header.profile, records, spool, camera_frame, world_frame)
        video = None
        if video_topic is not None:
            kept = {log_time for topic, log_time in keep if topic == video_topic}
            video = KeptVideo(writer, video_topic, kept, mcap_path)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic.startswith(TOPIC_PREFIX):
                continue
            annotator.until(message.log_time)
            if video is not None and channel.topic == video_topic:
                video.add(schema, channel, message)
                continue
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
            if channel.topic == video_topic:
                continue  # its frames are images now
            if channel.id not in channel_ids and not channel.topic.startswith(TOPIC_PREFIX):
                register(schemas.get(channel.schema_id), channel)
        if video is not None:
            video.finish()
        annotator.until(None)
        if salvage:
            metadata["salvaged"] = reader.lost or "the whole file was readable"
        for record in reader.iter_metadata():
            if record.name != METADATA_NAME:
                writer.add_metadata(record.name, dict(record.metadata))
        for att in reader.iter_attachments():
            writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        writer.add_metadata(METADATA_NAME, metadata)
        writer.finish()


class _Salvaged:
    """The readable part of a damaged MCAP (no usable summary), streamed in file order up to
    the damage, as ``mcap recover`` does; quacks like the reader :func:`_copy_messages` uses."""

    def __init__(self, stream: IO[bytes]) -> None:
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


def _copyable(summary, compression: str | None, keyframes_only: bool) -> bool:
    """Whether the copy can take the input's chunks unchanged: nothing is dropped from them, they
    are already compressed as asked (None: as they are), indexed, and the summary lists
    their channels."""
    if keyframes_only or summary is None or not summary.chunk_indexes:
        return False
    if any(c.topic.startswith(TOPIC_PREFIX) for c in summary.channels.values()):
        return False  # an earlier run's annotations are inside the chunks: they must go
    wanted = None if compression is None else MCAP_COMPRESSION[compression]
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
