"""``process``: run a selector over an input's frame stream and write the annotated MCAP.

Two passes, so memory stays bounded however long the log is:

1. Selection (:mod:`.selection_pass`): the frame stream goes through the selector; each decision
   (a few numbers), the frame's input message log times and its mask PNG (spooled to a
   temporary file) are kept. An offline strategy (the default) has read the stream once already,
   in its analysis pass; for an MCAP or bag without a recording, that pass kept the frames at
   the analysis scale (:mod:`.replay`) and they are what is selected from here: the log is
   decoded once. A TUM folder is written as the ``convert`` channels into a temporary MCAP
   meanwhile, compressed as the output will be, so that pass 2 can copy its chunks as they are;
   a ROS 1 bag or a rosbag2 is first copied whole, every message's bytes as they are, into a
   temporary ``ros1``- or ``ros2``-profile MCAP (:mod:`akfs_log.sinks.bag_mcap`).
2. Copy (:func:`akfs_log.sinks.annotated_copy.copy_annotated`, whose docstring states the
   guarantees): every message of that MCAP again, bytes unchanged, with the annotations at
   their frames' colour log times; or, with ``annotations_only``, the annotations alone.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING

from ..converters import FrameSource, SourceOptions, open_source
from ..converters.roslike.messages import VIDEO_SCHEMAS
from ..frames import Frame
from ..progress import NO_PROGRESS, Progress
from ..selection.base import Selector
from ..selection.registry import StrategySpec
from ..selection.registry import strategy as registered
from ..sinks.annotated_copy import copy_annotated, log_profile, reading, write_annotations_only
from ..sinks.annotations import FrameRecord
from ..sinks.atomic import atomic_file, check_paths, temp_file
from ..sinks.mcap_frames import (
    CALIBRATION_TOPIC,
    CAMERA_FRAME,
    DEPTH_TOPIC,
    RGB_TOPIC,
    WORLD_FRAME,
    FrameMcapWriter,
)
from .reread import read_as_processed, recorded_reading
from .select import build_selector, recorder_for
from .selection_pass import Observer, select_frames
from .specs import KEEP, OutputOptions, RecordingOptions
from .summary import ProcessSummary, estimated_poses, run_metadata, run_summary

if TYPE_CHECKING:
    from ..sinks.rerun import Recorder  # imports rerun: only with a recording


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
    from ..converters.containers.mcap import McapLog
    from ..converters.roslike.stream import RosLikeSource
    from ..sinks.bag_mcap import write_bag_mcap

    input_path, out = Path(input_path), Path(output.path)
    check_paths({"OUT": out}, [input_path], output.force)
    # the temporary MCAP of a folder or a bag, and --annotations-only, have no input chunks to keep
    compression = "zstd" if output.compression == KEEP else output.compression
    chunk_size, only = output.chunk_size, output.annotations_only
    start = time.perf_counter() if started is None else started
    progress.begin(f"process: {input_path.name}", source.length())

    def select(converted: FrameMcapWriter | None = None) -> list[FrameRecord]:
        return select_frames(source, frames, selector, spool, converted, progress, observe)

    with tempfile.TemporaryFile() as spool, atomic_file(out, output.force) as tmp_out:
        mcap_path: Path | None = None  # what pass 2 copies (none with annotations only)
        video_topic: str | None = None  # a video-coded colour topic (re-encoded if dropped)
        converted_path: Path | None = None  # a temporary MCAP of the input, removed at the end
        try:
            roslike = isinstance(source, RosLikeSource)
            log = source.reader if isinstance(source, RosLikeSource) else None
            mcap = log if isinstance(log, McapLog) else None
            if isinstance(source, RosLikeSource):  # an MCAP, or a bag copied whole into one
                if mcap is not None:
                    mcap_path = input_path
                elif not only:
                    mcap_path = converted_path = temp_file(out, ".bag.mcap")
                    with open(converted_path, "wb") as stream, reading(input_path):
                        write_bag_mcap(input_path, stream, compression, chunk_size)
                records = select()
                image_topics = {source.rgb.topic, source.depth.topic}
                if source.rgb.schema in VIDEO_SCHEMAS:
                    video_topic = source.rgb.topic
                calibration_topic = source.calibration.topic if source.calibration else None
                ids = (source.camera_frame, source.world_frame)
            else:  # a folder of images: its frames are written as the `convert` channels
                if only:
                    records = select()
                else:
                    mcap_path = converted_path = temp_file(out, ".convert.mcap")
                    with open(converted_path, "wb") as stream:
                        converted = FrameMcapWriter(stream, compression, chunk_size)
                        records = select(converted)
                        converted.finish({"input": str(input_path), "format": source.format_name})
                image_topics, calibration_topic = {RGB_TOPIC, DEPTH_TOPIC}, CALIBRATION_TOPIC
                ids = (CAMERA_FRAME, WORLD_FRAME)
            decisions = [r.decision for r in records if r.decision is not None]
            if not decisions:
                raise source.nothing_usable(input_path)
            metadata = run_metadata(input_path, source, selector, params, decisions, output)
            metadata.update(recorded_reading(source, converted_path is not None and not roslike))
            if only:
                profile = log_profile(source, input_path)
                write_annotations_only(
                    tmp_out, profile, records, spool, metadata, ids, compression, chunk_size
                )
            else:
                assert mcap_path is not None
                copy_annotated(
                    mcap_path,
                    tmp_out,
                    records,
                    spool,
                    metadata,
                    image_topics,
                    calibration_topic,
                    ids,
                    None if output.compression == KEEP else output.compression,
                    chunk_size,
                    output.keyframes_only,
                    salvage=mcap is not None and mcap.truncated is not None,
                    video_topic=video_topic,
                    verified=mcap.verified if mcap is not None else None,
                )
            result = run_summary(
                input_path, out, tmp_out, output, source, selector, decisions, start
            )
            result.salvaged = metadata.get("salvaged")
            if video_topic is not None and output.keyframes_only:
                result.reencoded = (
                    f"{video_topic}: the kept frames of the video as lossless PNG images (a "
                    "video's frames do not decode without those dropped)"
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
    source = read_as_processed(input_path, source or SourceOptions(), "process")  # an output, again
    strategy = strategy or StrategySpec()
    rrd = recording.rrd if recording is not None else None
    outputs = {"OUT": Path(output.path), "`summary`": output.summary, "`rrd`": rrd}
    check_paths(outputs, [input_path], output.force)  # (a refusal is then the only line)
    if Path(output.path).suffix.lower() != ".mcap":
        logging.getLogger("akfs_log").warning(
            "OUT %s does not end in .mcap: Foxglove, Rerun and `akfs-log` tell MCAP files by it",
            output.path,
        )
    with (
        recorder_for(
            recording,
            f"akfs-log process {input_path.name}",
            output.force,
            registered(strategy.name).offline,
        ) as recorder,
        atomic_file(output.summary, output.force)
        if output.summary
        else nullcontext() as tmp_summary,
    ):
        started = time.perf_counter()
        opened = open_source(input_path, source)
        if recorder is not None and (poses := estimated_poses(opened)):
            recorder.note("poses", f"poses {poses}")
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
                lambda _, s: _finish(recorder, tmp_summary, s),
                started,
                spool.replay() if spool is not None and captured else None,
            )
    return summary


def _analysis_spool(spec: StrategySpec, source: FrameSource, recording: bool):
    """The spool that spares an offline strategy's second decode, where it can: an MCAP or bag
    input (a folder is converted from full frames in pass 2) and no recording (it shows full
    frames)."""
    from ..converters.roslike.stream import RosLikeSource
    from .replay import AnalysisSpool

    if recording or not registered(spec.name).offline or not isinstance(source, RosLikeSource):
        return nullcontext()
    params = spec.resolved()
    return AnalysisSpool(int(params["width"]), full=float(params.get("blur", 0)) > 0)


def _finish(recorder: Recorder | None, summary_path: Path | None, summary: ProcessSummary) -> None:
    """What must succeed before OUT is renamed into place: the recording's last bytes (a full
    disk may show only then) and the summary."""
    if recorder is not None:
        recorder.close()
    if summary_path is not None:
        summary_path.write_text(json.dumps(summary.as_dict(), indent=2) + "\n")


def demo(
    out_dir: Path,
    sample: Path | None = None,
    strategy: StrategySpec | None = None,
    progress: Progress = NO_PROGRESS,
    force: bool = False,
) -> ProcessSummary:
    """``akfs-log demo``: ``process`` on the shipped sample (or ``sample``) into ``out_dir``
    (made for it, or an earlier demo's: a folder akfs-log did not make needs ``force``)."""
    from ..samples import sample_path
    from ..sinks.atomic import claim_folder

    folder = sample or sample_path()
    check_paths({"`out_dir`": Path(out_dir)}, [folder], replaceable={"`out_dir`"})
    mine = {f"{folder.name}.annotated.mcap", "summary.json"}  # an earlier demo's, before markers
    names = {p.name for p in Path(out_dir).iterdir()} if Path(out_dir).is_dir() else set()
    earlier = f"{folder.name}.annotated.mcap" in names and names <= mine
    claim_folder("`out_dir`", Path(out_dir), force or earlier, "akfs-log demo")
    output = OutputOptions(
        Path(out_dir) / f"{folder.name}.annotated.mcap",
        force=True,
        summary=Path(out_dir) / "summary.json",
    )
    return process(folder, output, strategy=strategy, progress=progress)
