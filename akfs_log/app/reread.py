"""An output read again as ``process`` read its input: the topics it read the frames from and
the reading options it was given (a depth scale, a pose topic, intrinsics, ...) go into the
``akfs`` metadata record (docs/OUTPUT.md), and ``export`` and ``view`` take them from there
unless the user says otherwise.

May import converters and the frame model; never click or rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Metadata

from ..converters import FrameSource, SourceOptions
from ..converters.containers.mcap_records import data_records, record_at
from ..errors import InputError
from ..sinks.mcap_frames import DEPTH_TOPIC, RGB_TOPIC

# the options that decide how frames are read, recorded as ``source.<name>`` (JSON) when given;
# not the time range (a later command picks its own) and not --allow-truncated (the output is
# whole)
RECORDED = (
    "poses",
    "pose_topic",
    "world_frame",
    "camera_frame",
    "max_time_diff",
    "intrinsics",
    "depth_scale",
    "registration",
    "undistort",
    "bonn_correction",
)


def recorded_reading(source: FrameSource, converted: bool) -> dict[str, str]:
    """The metadata entries of how ``source`` was read: its topics in the output (``export``
    reads the same camera of a log with several) and the options it was given."""
    from ..converters.roslike.stream import RosLikeSource

    options = getattr(source, "options", None) or SourceOptions()
    record = {
        f"source.{name}": json.dumps(value)
        for name, value in options.given().items()
        if name in RECORDED
    }
    if converted:  # a folder written as the `convert` channels
        return {"rgb_topic": RGB_TOPIC, "depth_topic": DEPTH_TOPIC, **record}
    if not isinstance(source, RosLikeSource):
        return record
    record.update(rgb_topic=source.rgb.topic, depth_topic=source.depth.topic)
    if source.calibration is not None:
        record["camera_info_topic"] = source.calibration.topic
    return record


def processed_metadata(path: Path) -> dict[str, str] | None:
    """The ``akfs`` metadata record of an output of ``process`` (None: not one, or unreadable:
    ``open_source`` then says what is wrong)."""
    try:
        with open(path, "rb") as stream:
            for record in _metadata(stream):
                if record.name == "akfs":
                    return dict(record.metadata)
    except Exception:  # a folder, a bag, a damaged MCAP: read as it is
        return None
    return None


def _metadata(stream: IO[bytes]) -> Iterator[Metadata]:
    """The metadata records of the MCAP in ``stream``: by its summary's index, or, in a file
    without one, by a walk of the data section's record headers. Never ``mcap``'s stream
    reader, which decompresses every chunk on the way (a 4 GiB zstd bomb: 8.5 GB)."""
    reader = make_reader(stream)
    if reader.get_summary() is not None:
        yield from reader.iter_metadata()
        return
    for opcode, offset, length in data_records(stream):
        if opcode == Opcode.METADATA:
            yield record_at(stream, offset, Metadata, length)[0]


def read_as_processed(path: Path, source: SourceOptions, command: str) -> SourceOptions:
    """``source`` completed from the output's record: the topics ``process`` read the frames
    from (unless a camera or a topic is asked for: a log with several cameras is read from the
    one it processed) and every recorded option the user did not set. ``command`` reads the
    images (an annotations-only output has none: refused)."""
    meta = processed_metadata(Path(path)) if Path(path).is_file() else None
    if not meta:
        return source
    if meta.get("annotations_only") == "true":
        raise InputError(
            f"{path} is an annotations-only output (process --annotations-only): it holds "
            f"the decisions but no images; {command} from an output of process without "
            "--annotations-only"
        )
    defaults = SourceOptions()
    filled: dict[str, Any] = {}
    for name in RECORDED:
        if f"source.{name}" in meta and getattr(source, name) == getattr(defaults, name):
            value = json.loads(meta[f"source.{name}"])
            filled[name] = tuple(value) if isinstance(value, list) else value
    topics_asked = source.camera or source.rgb_topic or source.depth_topic
    if not topics_asked and "rgb_topic" in meta:
        filled.update(rgb_topic=meta["rgb_topic"], depth_topic=meta.get("depth_topic"))
        filled["camera_info_topic"] = source.camera_info_topic or meta.get("camera_info_topic")
    return dataclasses.replace(source, **filled)
