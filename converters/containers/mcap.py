"""MCAP logs: ROS 2 (cdr) and Foxglove protobuf channels, decoded by the mcap libraries.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import io
import itertools
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from akfs_log.errors import InputError

from ..interface.options import SourceOptions
from ..interface.source import LogReader, TopicInfo, decoded_in_order
from ..roslike.messages import (
    IMAGE_BEARING,
    check_image_message,
    check_transform_count,
    normalize_schema,
)
from ..roslike.ros1 import Ros1DecoderFactory
from .mcap_index import Spans, channel_spans
from .mcap_records import (
    RECORD_HEAD,
    ChunkHeader,
    VerifiedChunks,
    check_inflation,
    chunk_records,
    message_index_at,
    record_at,
)


def damage(exc: BaseException) -> str:
    """What went wrong reading an MCAP, in words (never empty)."""
    if isinstance(exc, CRCValidationError):
        what = type(exc.record).__name__.lower().replace("dataend", "data section")
        return f"{what} CRC mismatch: expected {exc.expected:#010x}, computed {exc.actual:#010x}"
    return str(exc) or type(exc).__name__


def not_utf8(path: Path, exc: UnicodeDecodeError) -> InputError:
    """A record's string (a topic, a schema, a metadata name) that is not UTF-8, as every MCAP
    string must be: the file is unreadable, and ``allow_truncated`` would not help."""
    return InputError(
        f"{path}: a string of a record (a topic, schema or metadata name) is not UTF-8, as the "
        f"MCAP format requires ({exc.reason} at its byte {exc.start}); the file cannot be read"
    )


class _Ros2Decoders(Ros2DecoderFactory):
    """mcap-ros2-support's decoders, with a ``ros2msg`` schema its parser cannot read refused as
    bad input in one line (the parser prints a line of its own on stderr first: kept off it)."""

    def __init__(self, where: object) -> None:
        super().__init__()
        self.where = where

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                return super().decoder_for(message_encoding, schema)
        except Exception as exc:  # the vendored rosidl parser raises many kinds
            name = schema.name if schema is not None else "?"
            raise InputError(
                f"{self.where}: ros2msg schema {name!r} cannot be parsed ({exc})"
            ) from None


def _counted(decoder, encoding: str, schema, where: str) -> Callable[[bytes], Any]:
    """``decoder``, for a ROS TF schema checking first how many transforms a message declares
    (:func:`.messages.check_transform_count`), for an image schema its size
    (:func:`.messages.check_image_message`)."""
    name = normalize_schema(schema.name) if schema is not None else ""
    if name in IMAGE_BEARING:

        def decode_image(data: bytes) -> Any:
            check_image_message(len(data), where)
            return decoder(data)

        return decode_image
    if name != "tf2_msgs/msg/TFMessage" or encoding not in ("cdr", "ros1"):
        return decoder

    def decode(data: bytes) -> Any:
        check_transform_count(bytes(data[:8]), encoding, where)
        return decoder(data)

    return decode


class _Counting(McapDecoderFactory):
    """A decoder factory whose TF decoders check the transform count first (mcap's reader
    decodes with the factories it is given)."""

    def __init__(self, factory: Any, where: object) -> None:
        super().__init__()
        self.factory, self.where = factory, where

    def decoder_for(self, message_encoding: str, schema: Schema | None, topic: str = "") -> Any:
        decoder = self.factory.decoder_for(message_encoding, schema)
        if decoder is None:
            return None
        where = f"{self.where} {topic}" if topic else str(self.where)
        return _counted(decoder, message_encoding, schema, where)


def decoder_factories(where: object) -> list[McapDecoderFactory]:
    """The decoders of every message encoding akfs-log reads in an MCAP (ROS 2 CDR, protobuf,
    ROS 1), a TF message's transforms counted before it is parsed (:class:`_Counting`)."""
    plain = (_Ros2Decoders(where), ProtobufDecoderFactory(), Ros1DecoderFactory(where))
    return [_Counting(factory, where) for factory in plain]


def decoder_of(factories: list[McapDecoderFactory], channel, schema) -> Callable[[bytes], Any]:
    """The decoder of ``channel``'s messages, from the first of ``factories`` that has one."""
    for factory in factories:
        if isinstance(factory, _Counting):  # its errors name the topic
            decoder = factory.decoder_for(channel.message_encoding, schema, channel.topic)
        else:
            decoder = factory.decoder_for(channel.message_encoding, schema)
        if decoder is not None:
            return decoder
    raise DecoderNotFoundError(
        f"on {channel.topic}: {channel.message_encoding}, {schema.name if schema else 'no schema'}"
    )


class McapLog(LogReader):
    format_name = "mcap"

    def __init__(self, path: Path, allow_truncated: bool = False) -> None:
        self.path = Path(path)
        self.allow_truncated = allow_truncated
        self.verified = VerifiedChunks()  # the chunks read so far: the copy need not inflate them
        self._chunks_in_order: bool | None = None
        self.truncated: str | None = None
        self._decoders = decoder_factories(self.path)
        with open(self.path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise InputError(f"{self.path}: not an MCAP file (bad magic)")
            broken = None  # what is wrong with the summary section, if anything
            f.seek(0)
            try:  # (the summary's records: nothing is decompressed)
                summary = make_reader(f).get_summary()
            except UnicodeDecodeError as exc:
                raise not_utf8(self.path, exc) from None
            except Exception as exc:  # a damaged end of any kind: the records are scanned
                summary, broken = None, damage(exc)
            indexed = summary.chunk_indexes if summary is not None else []
            check_inflation(f, self.path, indexed)  # no chunk bomb reaches a decompressor
        self._summary = summary
        if summary is None or summary.statistics is None:
            self._scan()  # no summary (truncated or written without one): one streaming pass
        if broken is not None and self.truncated is None:  # the data whole, its summary not
            self.truncated = (
                f"{self.path}: the summary section is damaged ({broken}); the messages can be "
                "read without it"
            )
            if not self.allow_truncated:
                raise InputError(self.truncated + "; pass `allow_truncated` to use them")

    def _scan(self) -> None:
        """Collects channels, schemas and counts by streaming the records up to any damage."""
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, list[int]] = {}
        read = 0
        try:
            with open(self.path, "rb") as f:
                for record in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        self._schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self._channels[record.id] = record
                    elif isinstance(record, Message):
                        read += 1
                        c = self._counts.setdefault(
                            record.channel_id, [0, record.log_time, record.log_time]
                        )
                        c[0] += 1
                        c[1] = min(c[1], record.log_time)
                        c[2] = max(c[2], record.log_time)
        except UnicodeDecodeError as exc:  # no salvage would help: said as what it is
            raise not_utf8(self.path, exc) from None
        except Exception as exc:  # any damage ends the scan; what is lost is said
            self.truncated = (
                f"{self.path}: the file is damaged or truncated ({damage(exc)}); {read} "
                "messages were read before the damage, the rest are lost"
            )
            if not self.allow_truncated:
                raise InputError(self.truncated + "; pass `allow_truncated` to use them") from None

    def described(self) -> dict:
        return {"truncated": self.truncated}

    def topics(self) -> list[TopicInfo]:
        out = []
        if self._summary is not None and self._summary.statistics is not None:
            s, stats = self._summary, self._summary.statistics
            counts = stats.channel_message_counts
            spans = self._spans()
            whole = (stats.message_start_time, stats.message_end_time)
            for cid, ch in s.channels.items():
                schema = s.schemas.get(ch.schema_id)
                out.append(
                    TopicInfo(
                        ch.topic,
                        normalize_schema(schema.name if schema else ""),
                        counts.get(cid, 0),
                        *(spans.get(cid, whole) if spans is not None else whole),
                        tuple(ch.metadata.items()),
                    )
                )
            return out
        for cid, ch in self._channels.items():
            schema = self._schemas.get(ch.schema_id)
            n, start, end = self._counts.get(cid, [0, None, None])
            out.append(
                TopicInfo(
                    ch.topic,
                    normalize_schema(schema.name if schema else ""),
                    n,
                    start,
                    end,
                    tuple(ch.metadata.items()),
                )
            )
        return out

    def _spans(self) -> Spans | None:
        assert self._summary is not None
        with open(self.path, "rb") as f:
            return channel_spans(f, self._summary)

    def messages(
        self, topics: list[str], sparse: bool = False
    ) -> Iterator[tuple[str, str, int, object]]:
        if not topics:
            return
        with open(self.path, "rb") as f:
            try:
                it = None
                if self._summary is not None and (sparse or self._in_order()):
                    it = self._indexed(f, set(topics))
                if it is None and self._summary is not None:
                    f.seek(0)
                    reader = make_reader(f, decoder_factories=self._decoders, validate_crcs=True)
                    it = reader.iter_decoded_messages(topics=topics, log_time_order=True)
                elif it is None:
                    it = self._stream_decoded(f, set(topics))
                for schema, channel, message, decoded in it:
                    name = schema.name if schema else ""
                    yield channel.topic, normalize_schema(name), message.log_time, decoded
            except InputError:
                raise
            except DecoderNotFoundError as exc:
                raise InputError(
                    f"{self.path}: unsupported message encoding or schema ({exc})"
                ) from None
            except Exception as exc:  # the reader boundary: damage of any kind
                if not self.allow_truncated:
                    raise InputError(
                        self.truncated or f"{self.path}: the file is damaged ({damage(exc)})"
                    ) from None
                self.truncated = self.truncated or f"{self.path}: damaged ({damage(exc)})"

    def _in_order(self) -> bool:
        """Whether the chunks follow one another in log time (every writer's default): then a
        log-time-ordered read takes each chunk whole, once, and :meth:`_indexed` reads them
        ahead on both cores, where mcap's reader inflates them one by one on its own thread."""
        if self._chunks_in_order is None:
            assert self._summary is not None
            chunks = sorted(self._summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            self._chunks_in_order = all(
                b.message_start_time >= a.message_end_time for a, b in itertools.pairwise(chunks)
            )
        return self._chunks_in_order

    def _indexed(self, f, topics: set[str]):
        """The decoded messages of ``topics`` fetched through the message indexes, in the order
        of ``iter_decoded_messages(log_time_order=True)``: the poses and calibration of a log
        without parsing its images. A raw chunk with no CRC to check (as rosbag2 records by
        default) is not even read: each message is read where it lies; any other chunk is read,
        decompressed and checked, and only the wanted messages are parsed out of it. None where
        the summary has no message indexes for them."""
        summary = self._summary
        assert summary is not None
        wanted = {i for i, c in summary.channels.items() if c.topic in topics}
        chunks = [c for c in summary.chunk_indexes if wanted & c.message_index_offsets.keys()]
        if not chunks:
            return None
        found = []  # (log time, chunk offset, offset in the chunk's records, chunk number)
        for number, chunk in enumerate(chunks):
            for channel in wanted & chunk.message_index_offsets.keys():
                offset = chunk.message_index_offsets[channel]
                index = message_index_at(f, offset, chunk.message_index_length)
                for log_time, offset in index.records:
                    found.append((log_time, chunk.chunk_start_offset, offset, number))
        found.sort()
        return self._decoded_at(f, chunks, found)

    def _decoded_at(self, f, chunks, found):
        """The messages that ``found`` lists (see :meth:`_indexed`), decoded; the chunks they lie
        in are read and decompressed ahead, on both cores (zstd and crc32 release the GIL)."""
        summary = self._summary
        decoders: dict[int, Callable[[bytes], Any]] = {}
        runs = [list(run) for _, run in itertools.groupby(found, key=lambda item: item[3])]
        headers = [ChunkHeader.read(f, c.chunk_start_offset, c.chunk_length) for c in chunks]
        starts = [c.chunk_start_offset + h.records_at for c, h in zip(chunks, headers, strict=True)]
        path = self.path

        def job(number: int) -> Callable[[], bytes | None]:
            def read() -> bytes | None:  # None: a raw chunk without a CRC, read in place
                header = headers[number]
                if not header.compression and not header.uncompressed_crc:
                    return None
                with open(path, "rb") as g:  # this thread's own file position
                    offset = chunks[number].chunk_start_offset
                    return chunk_records(g, offset, header, self.verified)

            return read

        jobs = [job(run[0][3]) for run in runs]
        read: Iterator[bytes | None]
        if any(h.compression or h.uncompressed_crc for h in headers):
            read = decoded_in_order(jobs)
        else:  # raw chunks without CRCs (a rosbag2 default): no chunk to read ahead
            read = (None for _ in runs)
        images = {i for i, c in summary.channels.items() if self._image_bearing(c)}
        for run, data in zip(runs, read, strict=True):
            start = starts[run[0][3]]
            for log_time, _, offset, _ in run:
                records = f if data is None else io.BytesIO(data)
                at = start + offset if data is None else offset
                if images:  # an image's size, before the record is copied out of its chunk
                    records.seek(at)
                    head = records.read(RECORD_HEAD + 2)
                    if len(head) == RECORD_HEAD + 2:
                        _, length, channel_id = struct.unpack("<BQH", head)
                        if channel_id in images:
                            topic = summary.channels[channel_id].topic
                            check_image_message(length - RECORD_HEAD, f"{path} {topic}")
                message, _ = record_at(records, at, Message)
                if message.log_time != log_time:
                    raise ValueError(f"a message of the chunk at byte {start} is not where indexed")
                channel = summary.channels[message.channel_id]
                schema = summary.schemas.get(channel.schema_id)
                decoder = decoders.get(channel.id)
                if decoder is None:
                    decoder = decoders[channel.id] = self._decoder(channel, schema)
                yield schema, channel, message, decoder(message.data)

    def _image_bearing(self, channel) -> bool:
        assert self._summary is not None
        schema = self._summary.schemas.get(channel.schema_id)
        return schema is not None and normalize_schema(schema.name) in IMAGE_BEARING

    def _decoder(self, channel, schema) -> Callable[[bytes], Any]:
        return decoder_of(self._decoders, channel, schema)

    def _stream_decoded(self, f, topics: set[str]):
        """Decoded messages of a file without a summary, in file order (up to any damage)."""
        decoders: dict[int, Callable[[bytes], Any]] = {}
        for record in StreamReader(f, skip_magic=False).records:
            if isinstance(record, Message):
                channel = self._channels.get(record.channel_id)
                if channel is None or channel.topic not in topics:
                    continue
                schema = self._schemas.get(channel.schema_id)
                decoder = decoders.get(channel.id)
                if decoder is None:
                    decoder = decoders[channel.id] = self._decoder(channel, schema)
                yield schema, channel, record, decoder(record.data)


def open_log(path: Path, options: SourceOptions) -> McapLog:
    """The registry's reader of an MCAP (:data:`~akfs_log.converters.FORMATS`)."""
    return McapLog(Path(path), options.allow_truncated)
