"""``export``: the keyframes of an annotated MCAP as a TUM-layout folder, a nerfstudio dataset, a
COLMAP text model or a CSV of the decisions (docs/OUTPUT.md, "Exports").

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from ..converters import SourceOptions, open_source
from ..converters.containers.mcap_records import check_inflation
from ..converters.interface.source import open_regular
from ..errors import ConfigError, InputError
from ..frames import CameraModel, Frame
from ..progress import NO_PROGRESS, Progress
from ..sinks import annotations as ann
from ..sinks.atomic import atomic_dir, check_paths
from ..sinks.training_out import ColmapWriter, CsvWriter, ExportWriter, NerfstudioWriter
from ..sinks.tum_out import DEPTH_FACTOR, DepthUnits, TumWriter, pose_line_of, stamp_text
from .reread import read_as_processed
from .specs import EXPORT_FORMATS


def keyframe_records(path: Path) -> dict[int, dict]:
    """The keyframes ``/akfs/keyframe`` marks, by colour-message log time: their frame index,
    reason, and the error and threshold of ``/akfs/error`` and ``/akfs/threshold``."""
    records: dict[int, dict] = {}
    by_index: dict[int, dict] = {}
    seen = False
    topics = [ann.KEYFRAME_TOPIC, ann.ERROR_TOPIC, ann.THRESHOLD_TOPIC]
    with open_regular(Path(path)) as f:  # a missing file or a FIFO: an input error
        check_inflation(f, path)  # before mcap's reader inflates a chunk (a bomb: 1.6 GB)
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=topics):
            if channel.topic == ann.KEYFRAME_TOPIC:
                seen = True
                if msg.is_keyframe:
                    record = {"frame_index": msg.frame_index, "reason": msg.reason}
                    records[msg.rgb_log_time] = by_index[msg.frame_index] = record
            elif msg.frame_index in by_index:
                field = "error" if channel.topic == ann.ERROR_TOPIC else "threshold"
                by_index[msg.frame_index][field] = getattr(msg, field)
    if not seen:
        raise InputError(f"{path}: no {ann.KEYFRAME_TOPIC} channel; run `akfs-log process` first")
    return records


class _Tum:
    """The TUM-layout writer behind the export writers' ``add(frame, record)`` interface."""

    def __init__(self, root: Path, origin: str) -> None:
        self.writer = TumWriter(root, origin, associations=True)
        self.depth_units = DepthUnits(DEPTH_FACTOR)

    def add(self, frame: Frame, record: dict) -> None:
        src = frame.source
        assert src is not None
        encoded = src.rgb_encoded
        rgb = encoded.data if encoded and encoded.encoding == "png" else None
        depth16 = self.depth_units(frame.depth)
        depth_stamp = src.depth_stamp_ns or src.depth_log_time or frame.timestamp_ns
        rgb_t = stamp_text(frame.timestamp_ns / 1e9)
        self.writer.add(
            rgb_t,
            rgb if rgb else frame.rgb,
            stamp_text(depth_stamp / 1e9),
            depth16,
        )
        self.writer.add_pose(pose_line_of(rgb_t, frame.pose))  # at the image's own stamp

    def finish(self, camera: CameraModel) -> None:
        self.writer.finish(camera, DEPTH_FACTOR)


def export_keyframes(
    annotated: Path,
    out_dir: Path,
    force: bool = False,
    progress: Progress = NO_PROGRESS,
    fmt: str = "tum",
    source: SourceOptions | None = None,
) -> int:
    """``akfs-log export``: the keyframes of an annotated MCAP in ``fmt`` (one of
    ``EXPORT_FORMATS``) into ``out_dir`` (those in the time range of ``source``, if it has one;
    offsets count from the file's first colour image); returns their number."""
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"`format` must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    annotated = Path(annotated)
    check_paths({"DIR": Path(out_dir)}, [annotated], force)
    progress.begin(f"export ({fmt}): {annotated.name}")
    wanted = keyframe_records(annotated)
    frames = open_source(
        annotated, read_as_processed(annotated, source or SourceOptions(), "export")
    )
    frames.wanted_rgb_log_times = frozenset(wanted)  # the others are not decoded
    n = 0
    origin = f"akfs-log export {annotated.name}"
    with atomic_dir(out_dir, force, origin) as tmp:
        writers: dict[str, Callable[[], ExportWriter]] = {
            "tum": lambda: _Tum(tmp, origin),
            "nerfstudio": lambda: NerfstudioWriter(tmp),
            "colmap": lambda: ColmapWriter(tmp),
            "csv": lambda: CsvWriter(tmp),
        }
        writer = writers[fmt]()
        camera = None
        for frame in frames:
            src = frame.source
            if src is None or src.rgb_log_time not in wanted:
                continue
            writer.add(frame, wanted[src.rgb_log_time])
            camera = frame.camera
            n += 1
            progress.step()
        if camera is None:
            where = (
                " in the time range"
                if source and (source.start, source.end) != (None, None)
                else ""
            )
            raise InputError(f"{annotated}: none of its keyframes{where} could be read back")
        writer.finish(camera)
        units = getattr(writer, "depth_units", None)
        said = units.report(fmt) if units is not None else None
        if said:
            logging.getLogger("akfs_log").warning("%s", said)
    return n


__all__ = ["EXPORT_FORMATS", "export_keyframes", "keyframe_records"]
