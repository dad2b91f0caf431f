"""``convert``, ``inspect`` and ``synth``: frame streams in and out, no selection.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..converters import SourceOptions, detect_format, log_topics, open_source
from ..errors import ConfigError, RoleError
from ..progress import NO_PROGRESS, Progress
from ..sinks.atomic import atomic_file, check_paths
from .specs import KEEP, OutputOptions, SynthSpec
from .text import duration_text, path_size, size_text, stamp_text, value_text


@dataclass(frozen=True)
class Written:
    """What a writing command wrote."""

    path: Path
    frames: int
    seconds: float
    skipped: dict[str, int]

    @property
    def skipped_text(self) -> str:
        return value_text(self.skipped)


def convert(
    input_path: Path,
    output: OutputOptions,
    source: SourceOptions | None = None,
    progress: Progress = NO_PROGRESS,
) -> Written:
    """``INPUT`` (any format) as one MCAP frame stream with Foxglove schemas."""
    from ..sinks.mcap_frames import write_frames

    out = Path(output.path)
    check_paths({"OUT": out}, [input_path], output.force)
    stream = open_source(input_path, source or SourceOptions())
    start = time.perf_counter()
    progress.begin(f"convert: {Path(input_path).name}", stream.length())
    compression = output.compression
    if compression == KEEP:  # an MCAP's own chunk compression; zstd for anything else
        compression = "zstd"
        if detect_format(Path(input_path)) == "mcap":
            from mcap.reader import make_reader

            from ..sinks.mcap_frames import compression_of

            try:
                with open(input_path, "rb") as f:
                    compression = compression_of(make_reader(f).get_summary())
            except Exception:  # no readable summary (a damaged input, with allow_truncated)
                compression = "zstd"
    with atomic_file(out, output.force) as tmp:
        n = write_frames(
            stream,
            tmp,
            compression,
            output.chunk_size,
            progress,
            metadata={"input": str(input_path), "format": stream.format_name},
        )
    return Written(out, n, time.perf_counter() - start, dict(stream.skipped))


def inspect_log(input_path: Path, source: SourceOptions | None = None) -> dict[str, Any]:
    """What akfs-log reads from ``input_path``: format, size, duration, every topic (type,
    count, rate), the roles, camera and poses it would use, and the frames it would yield and
    skip. A ROS or MCAP log that ``process`` cannot read (no images, say) is described all the
    same, with ``process`` saying what is missing; a damaged one is an error."""
    path, source = Path(input_path), source or SourceOptions()
    info: dict[str, Any] = {
        "format": detect_format(path),
        "path": str(path),
        "size_bytes": path_size(path),
    }
    try:
        stream = open_source(path, source)
    except RoleError as exc:  # readable, but not for process: its topics are read on their own
        topics = log_topics(path, source)
        if topics is None:
            raise
        info.update(_topics_info(topics))
        info["process"] = f"cannot run: {exc}"
        return info
    reader = getattr(stream, "reader", None)  # a ROS or MCAP log's (a folder has none)
    if reader is not None:
        info.update(_topics_info(reader.topics()))
    described = stream.describe()
    described.pop("topics", None)
    span = described.pop("time_range_ns", None)
    if "start_ns" not in info and span:  # a folder: its colour images' stamps
        info["start_ns"], info["end_ns"] = span
    info.update({k: v for k, v in described.items() if k not in info})
    frames, skipped = stream.preview()
    if source.start is not None or source.end is not None:  # what frames and skipped count
        ends = (("from", source.start), ("to", source.end))
        info["range"] = " ".join(f"{word} {value:g} s" for word, value in ends if value is not None)
    info["frames"], info["skipped"] = frames, dict(skipped)
    info["process"] = "ready" if frames else "no frame to select from"
    rates = stream.stamp_rates() if hasattr(stream, "stamp_rates") else {}
    for row in info.get("topics", []):  # the images' own stamps, not the times they were logged
        row["rate_hz"] = rates.get(row["topic"], row["rate_hz"])
    for row in info.get("cameras", []):
        row["rate_hz"] = round(rates[row["color"]], 2) if row["color"] in rates else row["rate_hz"]
    return info


def _topics_info(topics: list) -> dict[str, Any]:
    """The time span and the topics (``TopicInfo``) as ``inspect`` reports them."""
    info: dict[str, Any] = {}
    held = [t for t in topics if t.count]  # an empty topic's span is the log's, or nothing
    starts = [t.start_ns for t in held if t.start_ns is not None]
    ends = [t.end_ns for t in held if t.end_ns is not None]
    if starts and ends:
        info["start_ns"], info["end_ns"] = min(starts), max(ends)
    info["topics"] = [
        {"topic": t.topic, "type": t.schema, "count": t.count, "rate_hz": t.rate} for t in topics
    ]
    return info


PLAUSIBLE_SPAN_S = 10 * 365.25 * 86400  # no robot records one log for longer


def inspect_rows(info: dict[str, Any]) -> list[tuple[str, str]]:
    """``inspect``'s answer in words, one (name, value) pair per line, without the topics."""
    rows = []
    for key, value in info.items():
        if key in ("topics", "start_ns", "end_ns"):
            continue
        if key == "size_bytes":
            rows.append(("size", size_text(value)))
            if "start_ns" in info:
                span = (info["end_ns"] - info["start_ns"]) / 1e9
                text = duration_text(span)
                if span > PLAUSIBLE_SPAN_S:
                    text += " (more than ten years: the log's stamps or metadata are wrong)"
                rows.append(("duration", text))
                rows.append(("start", stamp_text(info["start_ns"])))
                rows.append(("end", stamp_text(info["end_ns"])))
            continue
        if key == "cameras":
            for c in value:
                size = "x".join(str(v) for v in c["resolution"]) if c["resolution"] else "?"
                rate = f"{c['rate_hz']:.2f} Hz" if c["rate_hz"] else "? Hz"
                how = "aligned" if c["aligned"] else f"not aligned (depth info {c['depth_info']})"
                text = (
                    f"colour {c['color']}, depth {c['depth']}, info {c['color_info'] or 'none'}, "
                    f"{size}, {rate}, {how}"
                )
                rows.append((f"camera {c['namespace']}", text))
            continue
        if key == "resolution" and value:
            value = "x".join(str(v) for v in value)
        rows.append((key.replace("_", " "), value_text(value)))
    return rows


def topic_rows(info: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(topic, type, count, rate) of every topic ``inspect`` found."""
    return [
        (t["topic"], t["type"], str(t["count"]), f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] else "-")
        for t in info.get("topics", [])
    ]


def synth(
    out: Path, spec: SynthSpec, force: bool = False, progress: Progress = NO_PROGRESS
) -> Written:
    """Renders ``spec`` into a TUM-layout folder ``out`` with ground truth, or (``layout``) into
    a camera driver's ROS 2 MCAP or ROS 1 bag ``out`` with the truth beside it."""
    from ..synthetic import Renderer, build_scene, kinect_camera
    from ..synthetic.writer import write_tum_folder

    inputs = [spec.trajectory_dir, spec.trajectory, spec.stamps]
    check_paths({"OUT": Path(out)}, inputs, force)
    options: dict[str, Path | None] = {}
    if spec.scene == "tum-fr1-xyz":
        options = {"trajectory_dir": spec.trajectory_dir}
    elif spec.scene == "trajectory":
        options = {"trajectory": spec.trajectory, "stamps": spec.stamps}
    scene = build_scene(spec.scene, spec.frames, **options)
    renderer = Renderer(
        scene,
        kinect_camera(*spec.width_height),
        seed=spec.seed,
        noise=spec.noise,
        motion_blur=spec.motion_blur,
    )
    start = time.perf_counter()
    progress.begin(f"synth: {spec.scene}", len(scene.times))
    if spec.layout == "tum":
        write_tum_folder(renderer, out, spec.seed, force=force, progress=progress)
    else:
        from ..synthetic.drivers import DriverLog, write_driver_log

        suffix = Path(out).suffix.lower()
        if suffix not in (".mcap", ".bag"):
            raise ConfigError(
                f"OUT {out} must end in .mcap (a ROS 2 MCAP) or .bag (a ROS 1 bag) for the "
                f"{spec.layout} layout"
            )
        truth = Path(out).with_name(Path(out).name + ".truth")
        check_paths({"OUT": Path(out), "the truth folder": truth}, inputs, force)
        layout = DriverLog(spec.layout, spec.depth_encoding, spec.jpeg_quality, suffix == ".bag")
        write_driver_log(renderer, out, layout, spec.seed, force=force, progress=progress)
    return Written(Path(out), len(scene.times), time.perf_counter() - start, {})


__all__ = ["Written", "convert", "inspect_log", "inspect_rows", "synth", "topic_rows"]
