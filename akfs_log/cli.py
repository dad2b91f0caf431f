"""The ``akfs-log`` command line. The only place that turns errors into exit codes.

Exit codes: 0 success, 1 processing failure, 2 bad usage or bad input.
"""

from __future__ import annotations

import functools
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from . import __version__
from .errors import AkfsError, ConfigError
from .selection.selector import SelectorConfig

console = Console(stderr=True)
stdout = Console()

_DEFAULTS = SelectorConfig()


def selector_options(command: Callable) -> Callable:
    """The selector parameters, shared by every command that selects."""
    options = [
        click.option("--alpha", type=float, default=_DEFAULTS.alpha, show_default=True,
                     help="Weight of the photometric (L1) error."),
        click.option("--beta", type=float, default=_DEFAULTS.beta, show_default=True,
                     help="Weight of the SSIM error."),
        click.option("--window", type=int, default=_DEFAULTS.window, show_default=True,
                     help="W: number of recent errors in the sliding window."),
        click.option("--k", "k", type=float, default=_DEFAULTS.k, show_default=True,
                     help="Sensitivity: theta = max(theta0, mean + k * std)."),
        click.option("--decay", type=float, default=_DEFAULTS.decay, show_default=True,
                     help="gamma: post-selection decay factor."),
        click.option("--decay-mode", type=click.Choice(["refractory", "paper"]),
                     default=_DEFAULTS.decay_mode, show_default=True,
                     help="'refractory' (authors' code) or 'paper' (Eq. 7 read literally)."),
        click.option("--theta0", type=float, default=_DEFAULTS.theta0, show_default=True,
                     help="Base threshold."),
        click.option("--theta-init", type=float, default=_DEFAULTS.theta_init, show_default=True,
                     help="Threshold at the start of the warm-up."),
        click.option("--scale", type=float, default=_DEFAULTS.scale, show_default=True,
                     help="Processing scale; 1.0 is exact, 0.5 runs the math at half size."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def _floats(n: int, flag: str):
    def parse(ctx, param, value):
        if value is None:
            return None
        try:
            values = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise click.BadParameter(f"expected {n} comma-separated numbers") from None
        if len(values) != n:
            raise click.BadParameter(f"expected {n} comma-separated numbers, got {len(values)}")
        return values

    return parse


def source_options(command: Callable) -> Callable:
    """Options of the converters, shared by every command that reads an input log."""
    options = [
        click.option("--rgb-topic", default=None, help="Colour image topic (ROS/MCAP)."),
        click.option("--depth-topic", default=None, help="Depth image topic (ROS/MCAP)."),
        click.option("--camera-info-topic", default=None,
                     help="CameraInfo/CameraCalibration topic (ROS/MCAP)."),
        click.option("--pose-topic", default=None,
                     help="Pose/odometry topic to use instead of TF (ROS/MCAP)."),
        click.option("--world-frame", default=None, help="TF world frame (default: the root)."),
        click.option("--camera-frame", default=None,
                     help="TF camera frame (default: the image header's frame_id)."),
        click.option("--max-time-diff", type=float, default=None,
                     help="Max rgb/depth stamp difference in seconds [default: 0.02]."),
        click.option("--intrinsics", default=None, callback=_floats(4, "--intrinsics"),
                     help="fx,fy,cx,cy overriding the log's or the dataset's intrinsics."),
        click.option("--depth-scale", type=float, default=None,
                     help="Units per metre of 16-bit depth (TUM/Bonn 5000, ROS 16UC1 1000)."),
        click.option("--undistort/--no-undistort", default=None,
                     help="Undistort TUM/Bonn images with the published coefficients."),
        click.option("--bonn-correction/--no-bonn-correction", default=None,
                     help="Apply the Bonn marker-to-camera pose correction (default: for "
                          "rgbd_bonn_* folders)."),
        click.option("--allow-truncated", is_flag=True,
                     help="Use what is readable of a damaged MCAP instead of failing."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


SOURCE_OPTION_NAMES = ("rgb_topic", "depth_topic", "camera_info_topic", "pose_topic",
                       "world_frame", "camera_frame", "max_time_diff", "intrinsics",
                       "depth_scale", "undistort", "bonn_correction")


def open_input(path: Path, kwargs: dict):
    """Pops the source options out of a command's kwargs and opens the input."""
    from .converters import open_source

    options = {name: kwargs.pop(name) for name in SOURCE_OPTION_NAMES}
    allow_truncated = kwargs.pop("allow_truncated")
    return open_source(path, allow_truncated=allow_truncated, **options)


def config_from(kwargs: dict) -> SelectorConfig:
    """Pops the selector options out of a command's kwargs."""
    return SelectorConfig(**{name: kwargs.pop(name) for name in SelectorConfig.field_names()})


def handle_errors(command: Callable) -> Callable:
    """Turns akfs-log's typed errors into one red line and an exit code (no traceback)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except AkfsError as exc:
            # one line, never wrapped, and the message is text, not rich markup ([...] is common)
            console.print(Text.assemble(("error: ", "bold red"), str(exc)), soft_wrap=True,
                          highlight=False)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]")
            sys.exit(130)

    return wrapper


def progress_bar(quiet: bool = False) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"), TextColumn("kf {task.fields[keyframes]}"),
        TimeRemainingColumn(), console=console, disable=quiet or not console.is_terminal,
    )


class _WarningLine(logging.Handler):
    """Library warnings as one yellow ``warning:`` line on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        console.print(Text.assemble(("warning: ", "yellow"), record.getMessage()), soft_wrap=True,
                      highlight=False)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="akfs-log")
def main() -> None:
    """Compress and explain RGB-D robot logs by adaptive keyframe selection."""
    root = logging.getLogger("akfs_log")
    if not any(isinstance(h, _WarningLine) for h in root.handlers):
        root.addHandler(_WarningLine(logging.WARNING))


def _size(value: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 640x480, got {value!r}") from None
    if not (8 <= w <= 4096 and 8 <= h <= 4096):
        raise click.BadParameter(f"each side must be within 8..4096, got {value!r}")
    return w, h


@main.command()
@selector_options
@click.option("--sample", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="TUM-layout folder to run on (default: the shipped sample).")
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("demo-out"), show_default=True, help="Where the results go.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def demo(sample: Path | None, out_dir: Path, quiet: bool, **kwargs) -> None:
    """Process the shipped sample sequence into OUT_DIR and say what to open next."""
    from .samples import sample_path

    folder = sample or sample_path()
    out_dir.mkdir(parents=True, exist_ok=True)
    out, summary_json = out_dir / f"{folder.name}.annotated.mcap", out_dir / "summary.json"
    empty = {name: None for name in SOURCE_OPTION_NAMES} | {
        "allow_truncated": False, "rrd": None, "spawn": False, "connect": None, "rrd_scale": 0.5,
        "rrd_points": False, "strategy": DEFAULT_STRATEGY, "min_overlap": None, "max_gap_frames": None,
        "max_gap_s": None, "target_kfcr": None}
    summary = run_process(folder, out, {**kwargs, **empty}, False, "zstd", 4 << 20, True, quiet,
                          summary_json)
    print_process_summary(summary)
    stdout.print(f"next: open {out} in Foxglove, or `rerun mcap convert {out} -o demo.rrd`; "
                 f"export the keyframes with `akfs-log export {out} keyframes/`; summary in "
                 f"{summary_json}", highlight=False)


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--scene", default="walking", show_default=True,
              help="static, slow-pan, fast-rotation, walking, lights, elevator, corridor, "
                   "tum-fr1-xyz, or trajectory (with --trajectory).")
@click.option("--frames", type=click.IntRange(1, 100000), default=None,
              help="Number of frames (default: the scene's own length).")
@click.option("--size", "size", default="640x480", show_default=True, help="Image size WxH.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--no-noise", is_flag=True, help="Render without image and depth noise.")
@click.option("--motion-blur", is_flag=True, help="Blur proportional to image motion.")
@click.option("--trajectory-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of the freiburg1_xyz trajectories (tum-fr1-xyz scene); default "
                   "../shared/data/trajectories of the source tree.")
@click.option("--trajectory", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TUM trajectory file to render along (--scene trajectory).")
@click.option("--stamps", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TUM file whose stamps are the frame times (--scene trajectory; default 30 Hz).")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def synth(out: Path, scene: str, frames: int | None, size: str, seed: int, no_noise: bool,
          motion_blur: bool, trajectory_dir: Path | None, trajectory: Path | None,
          stamps: Path | None, force: bool, quiet: bool) -> None:
    """Render a synthetic RGB-D scene with ground truth into a TUM-layout folder OUT."""
    from .synthetic import Renderer, build_scene, kinect_camera
    from .synthetic.writer import write_tum_folder

    try:
        width, height = _size(size)
    except click.BadParameter as exc:
        raise ConfigError(f"--size: {exc.message}") from None
    options: dict = {}
    if scene == "tum-fr1-xyz":
        options = {"trajectory_dir": trajectory_dir}
    elif scene == "trajectory":
        options = {"trajectory": trajectory, "stamps": stamps}
    if trajectory_dir is not None and scene != "tum-fr1-xyz":
        raise ConfigError("--trajectory-dir only applies to --scene tum-fr1-xyz")
    if (trajectory is not None or stamps is not None) and scene != "trajectory":
        raise ConfigError("--trajectory and --stamps only apply to --scene trajectory")
    built = build_scene(scene, frames, **options)
    renderer = Renderer(built, kinect_camera(width, height), seed=seed, noise=not no_noise,
                        motion_blur=motion_blur)
    total = len(built.times)
    start = time.perf_counter()
    with progress_bar(quiet) as progress:
        task = progress.add_task(f"synth: {scene}", total=total, rate="", keyframes="-")
        done = 0

        def tick(_item) -> None:
            nonlocal done
            done += 1
            progress.update(task, advance=1,
                            rate=f"{done / (time.perf_counter() - start):.1f} fr/s")

        write_tum_folder(renderer, out, seed, force=force, progress=tick)
    seconds = time.perf_counter() - start
    message = f"wrote {out}: {total} frames of '{scene}' at {width}x{height} in {seconds:.1f} s"
    stdout.print(message, highlight=False)


@main.command()
@click.argument("input_path", metavar="INPUT", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@source_options
@click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]), default="zstd",
              show_default=True, help="MCAP chunk compression.")
@click.option("--chunk-size", type=click.IntRange(1024, 1 << 30), default=4 << 20,
              show_default=True, help="MCAP chunk size in bytes.")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def convert(input_path: Path, out: Path, compression: str, chunk_size: int, force: bool,
            quiet: bool, **kwargs) -> None:
    """Convert INPUT (TUM/Bonn folder, MCAP, ROS 1 bag, rosbag2) to an MCAP frame stream with
    Foxglove schemas (opens in Foxglove and Rerun)."""
    from .sinks.atomic import atomic_file, check_output
    from .sinks.mcap_frames import write_frames

    check_output(out, [input_path], force)
    source = open_input(input_path, kwargs)
    start = time.perf_counter()
    with progress_bar(quiet) as progress, atomic_file(out) as tmp:
        task = progress.add_task(f"convert: {input_path.name}", total=source.length(), rate="",
                                 keyframes="-")
        n = write_frames(source, tmp, compression, chunk_size,
                         progress=lambda f: progress.advance(task),
                         metadata={"input": str(input_path), "format": source.format_name})
    skipped = ", ".join(f"{k}: {v}" for k, v in source.skipped.items()) or "none"
    stdout.print(f"wrote {out}: {n} frames in {time.perf_counter() - start:.1f} s "
                 f"(skipped: {skipped})", highlight=False)


@main.command()
@click.argument("input_path", metavar="INPUT", type=click.Path(path_type=Path))
@source_options
@click.option("--json", "as_json", is_flag=True, help="Print JSON for scripts.")
@handle_errors
def inspect(input_path: Path, as_json: bool, **kwargs) -> None:
    """Show what akfs-log reads from INPUT: format, topics and roles, camera, poses, skips."""
    import json

    source = open_input(input_path, kwargs)
    info = source.describe()
    frames, skipped = source.preview()
    info["frames"] = frames
    info["skipped"] = dict(skipped)
    if as_json:
        click.echo(json.dumps(info, indent=2, default=str))
        return
    table = Table(title=f"akfs-log inspect {input_path}", show_header=False)
    for key, value in info.items():
        if key == "topics":
            continue
        table.add_row(key, str(value))
    stdout.print(table)
    if "topics" in info:
        topics = Table(title="topics")
        for col in ("topic", "schema", "count", "rate_hz"):
            topics.add_column(col)
        for t in info["topics"]:
            topics.add_row(t["topic"], t["schema"], str(t["count"]), str(t["rate_hz"] or "-"))
        stdout.print(topics)


def _bytes(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def print_process_summary(summary) -> None:
    table = Table(title=f"akfs-log process {summary.input}", show_header=False)
    table.add_row("output", summary.output)
    table.add_row("frames", str(summary.frames))
    table.add_row("keyframes", str(summary.keyframes))
    table.add_row("KFCR", f"{summary.kfcr:.1f} %")
    skipped = ", ".join(f"{k}: {v}" for k, v in summary.skipped.items()) or "none"
    table.add_row("skipped", skipped)
    table.add_row("wall time", f"{summary.wall_seconds:.2f} s ({summary.frames_per_second:.1f} frames/s)")
    table.add_row("sizes", f"input {_bytes(summary.input_bytes)} -> output {_bytes(summary.output_bytes)}"
                  + (" (keyframes only)" if summary.keyframes_only else ""))
    stdout.print(table)


DEFAULT_STRATEGY = "adaptive+"  # never worse than the paper's rule on the suite (EVALUATION.md)


def strategy_options(command: Callable) -> Callable:
    """--strategy and the guards of adaptive+ (see docs/EVALUATION.md)."""
    from .selection.strategies import STRATEGIES

    options = [
        click.option("--strategy", type=click.Choice(STRATEGIES), default=DEFAULT_STRATEGY,
                     show_default=True, help="Selection strategy: adaptive+ = the paper's rule "
                     "with overlap and gap guards (docs/EVALUATION.md); adaptive = the paper "
                     "exactly."),
        click.option("--min-overlap", type=float, default=None,
                     help="adaptive+: force a keyframe below this co-visible fraction [0.5]."),
        click.option("--max-gap-frames", type=click.IntRange(1), default=None,
                     help="adaptive+: force a keyframe after this many frames."),
        click.option("--max-gap-s", type=float, default=None,
                     help="adaptive+: force a keyframe after this many seconds [3]."),
        click.option("--target-kfcr", type=click.FloatRange(0, 100, max_open=True), default=None,
                     help="Calibrate the strategy's main parameter to drop this percentage of "
                          "frames (reads the whole input into memory first)."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def strategy_params(kwargs: dict) -> tuple[str, dict]:
    """Pops --strategy and the adaptive+ guards; returns the name and its parameters."""
    name = kwargs.pop("strategy")
    guards = {k: kwargs.pop(k) for k in ("min_overlap", "max_gap_frames", "max_gap_s")}
    params = {k: v for k, v in guards.items() if v is not None}
    if params and name != "adaptive+":
        raise ConfigError(f"--{next(iter(params)).replace('_', '-')} applies to --strategy "
                          "adaptive+ only")
    if name == "adaptive+":
        params = {"min_overlap": 0.5, "max_gap_s": 3.0, **params}
    return name, params


def make_strategy(kwargs: dict, config: SelectorConfig, keep_debug: bool, open_frames):
    """The selector a command asked for; with --target-kfcr, calibrated on ``open_frames()``."""
    from .selection.strategies import make_selector

    name, params = strategy_params(kwargs)
    target_kfcr = kwargs.pop("target_kfcr")
    if target_kfcr is not None:
        from .evaluation.metrics import calibrate

        frames = list(open_frames())
        target = max(1, round(len(frames) * (1 - target_kfcr / 100)))
        calibrated = calibrate(name, frames, target, config)
        got = calibrated.result.keyframes
        if abs(got - target) > max(1, int(0.01 * len(frames))):
            from .selection.strategies import MAIN_PARAMETER

            logging.getLogger("akfs_log").warning(
                "--target-kfcr %g: %s reaches %d keyframes at best, not %d: its main parameter "
                "(%s) cannot get closer on this input", target_kfcr, name, got, target,
                MAIN_PARAMETER[name][0])
        del frames
        calibrated_params = dict(calibrated.params)
        params.update(calibrated_params)
    return make_selector(name, config, keep_debug, **params), params


def recording_options(command: Callable) -> Callable:
    """Rerun recording options; without --rrd/--spawn/--connect nothing of Rerun is imported."""
    options = [
        click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="Save a Rerun recording of every decision to this .rrd file."),
        click.option("--spawn", is_flag=True, help="Open a Rerun viewer and stream to it."),
        click.option("--connect", is_flag=False, flag_value="default", default=None,
                     metavar="[URL]", help="Stream to a running Rerun viewer (default address, "
                     "or rerun+http://HOST:PORT/proxy)."),
        click.option("--rrd-scale", type=float, default=0.5, show_default=True,
                     help="Image scale in the recording."),
        click.option("--rrd-points", is_flag=True,
                     help="Also log a downsampled point cloud of each keyframe."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def make_recorder(kwargs: dict, name: str):
    rrd, spawn, connect = kwargs.pop("rrd"), kwargs.pop("spawn"), kwargs.pop("connect")
    scale, points = kwargs.pop("rrd_scale"), kwargs.pop("rrd_points")
    if not (rrd or spawn or connect):
        return None
    from .sinks.rerun import Recorder  # Rerun is imported only here

    return Recorder(rrd, spawn, connect, scale, points, name=name)


def run_process(input_path: Path, out: Path, kwargs: dict, keyframes_only: bool,
                compression: str, chunk_size: int, force: bool, quiet: bool,
                summary_path: Path | None):
    from .sinks.atomic import check_output
    from .app.process import process

    config = config_from(kwargs)
    check_output(out, [input_path], force)
    recorder = make_recorder(kwargs, f"akfs-log process {input_path.name}")
    source_kwargs = {k: kwargs[k] for k in (*SOURCE_OPTION_NAMES, "allow_truncated")}
    selector, params = make_strategy(kwargs, config, recorder is not None,
                                     lambda: open_input(input_path, dict(source_kwargs)))
    source = open_input(input_path, kwargs)
    with progress_bar(quiet) as progress:
        task = progress.add_task(f"process: {input_path.name}", total=source.length(), rate="",
                                 keyframes=0)
        start = time.perf_counter()
        done = keyframes = 0

        def tick(decision) -> None:
            nonlocal done, keyframes
            done += 1
            keyframes += decision.is_keyframe
            progress.update(task, advance=1, keyframes=keyframes,
                            rate=f"{done / (time.perf_counter() - start):.1f} fr/s")

        try:
            summary = process(input_path, out, source, selector, keyframes_only, compression,
                              chunk_size, force, tick,
                              observe=recorder.log if recorder is not None else None,
                              strategy_params=params)
        finally:
            if recorder is not None:
                recorder.close()
    if summary_path is not None:
        import json

        summary_path.write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
    return summary


@main.command()
@click.argument("input_path", metavar="INPUT", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@selector_options
@source_options
@click.option("--keyframes-only", is_flag=True,
              help="Drop the colour, depth and camera-info messages of non-keyframes.")
@click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]), default="zstd",
              show_default=True, help="MCAP chunk compression. Input chunks already compressed "
              "so are copied as they are (fast); others are re-compressed.")
@click.option("--chunk-size", type=click.IntRange(1024, 1 << 30), default=4 << 20,
              show_default=True, help="MCAP chunk size in bytes (of re-written chunks).")
@click.option("--summary", "summary_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Also write the summary as JSON (with keyframe indices).")
@strategy_options
@recording_options
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def process(input_path: Path, out: Path, keyframes_only: bool, compression: str, chunk_size: int,
            summary_path: Path | None, force: bool, quiet: bool, **kwargs) -> None:
    """Select keyframes in INPUT and write OUT.mcap: everything INPUT had, plus /akfs/* channels
    with every decision (see docs/OUTPUT.md)."""
    summary = run_process(input_path, out, kwargs, keyframes_only, compression, chunk_size,
                          force, quiet, summary_path)
    print_process_summary(summary)


@main.command()
@click.argument("annotated", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--force", is_flag=True, help="Replace OUT_DIR if it exists.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def export(annotated: Path, out_dir: Path, force: bool, quiet: bool) -> None:
    """Write the keyframes of an annotated MCAP as a TUM-layout folder (rgb/, depth/, lists,
    groundtruth.txt, camera.json): the input reconstruction networks take."""
    from .app.export import export_keyframes

    with progress_bar(quiet) as progress:
        task = progress.add_task(f"export: {annotated.name}", total=None, rate="", keyframes=0)
        n = export_keyframes(annotated, out_dir, force,
                             progress=lambda: progress.update(task, advance=1))
    stdout.print(f"wrote {out_dir}: {n} keyframes", highlight=False)


@main.command()
@click.argument("input_path", metavar="INPUT", type=click.Path(path_type=Path))
@selector_options
@source_options
@strategy_options
@recording_options
@click.option("--from", "start", type=float, default=None,
              help="Start, in seconds from the first frame.")
@click.option("--to", "end", type=float, default=None, help="End, in seconds from the first frame.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def view(input_path: Path, start: float | None, end: float | None, quiet: bool, **kwargs) -> None:
    """Recompute the selection on INPUT and open (--spawn, the default) or save (--rrd) a Rerun
    recording of it, without writing an MCAP."""
    if not (kwargs["rrd"] or kwargs["spawn"] or kwargs["connect"]):
        kwargs["spawn"] = True
    config = config_from(kwargs)
    where = kwargs["rrd"] or "the viewer"
    recorder = make_recorder(kwargs, f"akfs-log view {input_path.name}")
    source_kwargs = {k: kwargs[k] for k in (*SOURCE_OPTION_NAMES, "allow_truncated")}
    selector, _ = make_strategy(kwargs, config, True,
                                lambda: open_input(input_path, dict(source_kwargs)))
    source = open_input(input_path, kwargs)
    selector.reset()
    first = None
    n = keyframes = 0
    try:
        with progress_bar(quiet) as progress:
            task = progress.add_task(f"view: {input_path.name}", total=source.length(), rate="",
                                     keyframes=0)
            t0 = time.perf_counter()
            for frame in source:
                first = frame.timestamp_ns if first is None else first
                t = (frame.timestamp_ns - first) / 1e9
                if end is not None and t > end:
                    break
                if start is not None and t < start:
                    progress.advance(task)
                    continue
                decision = selector.update(frame)
                recorder.log(frame, decision, frame.source.rgb_log_time if frame.source else None)
                n += 1
                keyframes += decision.is_keyframe
                progress.update(task, advance=1, keyframes=keyframes,
                                rate=f"{n / (time.perf_counter() - t0):.1f} fr/s")
    finally:
        recorder.close()
    stdout.print(f"recorded {n} frames, {keyframes} keyframes to {where}", highlight=False)


DEFAULT_EVAL_STRATEGIES = "adaptive,adaptive+,uniform,interval,pose,overlap"


@main.command(name="eval")
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@click.option("--suite", type=click.Choice(["synthetic"]), default=None,
              help="Render the named synthetic scenes and evaluate on them.")
@click.option("--strategies", default=DEFAULT_EVAL_STRATEGIES, show_default=True,
              help="Comma-separated strategies (adaptive, adaptive+, uniform, interval, pose, "
                   "overlap, photo-only, ssim-only, no-warp, fixed-threshold).")
@click.option("--target-kfcr", type=click.FloatRange(0, 100, max_open=True), default=None,
              help="Calibrate every strategy to drop this percentage of frames.")
@click.option("--keyframes", type=click.IntRange(1), default=None,
              help="Calibrate every strategy to keep this many keyframes.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Folder for results.csv, results.json and plots.")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Markdown report path (default OUT/RESULTS.md).")
@click.option("--suite-frames", type=click.IntRange(10), default=150, show_default=True,
              help="Frames per synthetic scene (at most its default length).")
@click.option("--voxel", type=float, default=0.01, show_default=True,
              help="Voxel size (m) of the 3D metrics.")
@selector_options
@source_options
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def eval_command(inputs, suite, strategies, target_kfcr, keyframes, out_dir, report,
                 suite_frames, voxel, quiet, **kwargs) -> None:
    """Compare selection strategies at equal keyframe budgets on INPUT logs or the synthetic
    suite: prediction of dropped frames, 3D accuracy/completeness/Chamfer, dynamic coverage."""
    from .evaluation.metrics import Sequence3D, evaluate_all, suite_sequences
    from .evaluation.report import markdown, plot, write_tables
    from .selection.strategies import STRATEGIES

    if not inputs and not suite:
        raise ConfigError("give INPUT logs or --suite synthetic")
    if target_kfcr is not None and keyframes is not None:
        raise ConfigError("--target-kfcr and --keyframes are alternatives; give one")
    names = [n.strip() for n in strategies.split(",") if n.strip()]
    unknown = [n for n in names if n not in STRATEGIES]
    if unknown:
        raise ConfigError(f"unknown strategies {', '.join(unknown)}; choose from "
                          f"{', '.join(STRATEGIES)}")
    config = config_from(kwargs)

    def sequences():
        for path in inputs:
            frames = list(open_input(path, dict(kwargs)))
            yield Sequence3D(path.name, frames, None, voxel)
        if suite:
            yield from suite_sequences(suite_frames, voxel=voxel)

    start = time.perf_counter()
    with progress_bar(quiet) as progress:
        task = progress.add_task("eval", total=None, rate="", keyframes="-")
        rows, traces = evaluate_all(sequences(), names, target_kfcr, keyframes, config,
                                    progress=lambda seq, name: progress.update(
                                        task, advance=1, description=f"eval {seq}: {name}"))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_tables(rows, out_dir)
    plots = plot(rows, traces, out_dir)
    report = report or out_dir / "RESULTS.md"
    budget = (f"KFCR {target_kfcr:g} %" if target_kfcr is not None else
              f"{keyframes} keyframes" if keyframes is not None else "each strategy's defaults")
    command = "akfs-log " + " ".join(sys.argv[1:]) if sys.argv[1:] else "akfs-log eval"
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(markdown(rows, plots, report, command, budget))
    table = Table(title=f"akfs-log eval ({budget})")
    shown = ("sequence", "strategy", "keyframes", "kfcr", "dropped_psnr", "uncovered", "chamfer",
             "coverage", "dynamic_coverage", "ms_per_frame")
    for col in shown:
        table.add_column(col)
    for r in rows:
        table.add_row(*[f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in shown])
    stdout.print(table)
    stdout.print(f"wrote {out_dir}/results.csv, results.json, {len(plots)} plots and {report} "
                 f"in {time.perf_counter() - start:.0f} s", highlight=False)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Where the outputs (mirroring the input names) and manifest.jsonl go.")
@click.option("--keyframes-only", is_flag=True,
              help="Drop the colour, depth and camera-info messages of non-keyframes.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: a process pool; ray: one Ray task per log (pip install 'akfs-log[ray]').")
@click.option("--workers", type=click.IntRange(1), default=None,
              help="Parallel logs (default: the CPU count; for a new local Ray, its CPUs).")
@click.option("--ray-address", default=None,
              help="Join this Ray cluster (auto, ray://HOST:10001, HOST:6379); default: start a "
                   "local Ray.")
@click.option("--resume", is_flag=True,
              help="Skip logs whose output is complete and whose input is unchanged.")
@click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]), default="zstd",
              show_default=True, help="MCAP chunk compression.")
@click.option("--chunk-size", type=click.IntRange(1024, 1 << 30), default=4 << 20,
              show_default=True, help="MCAP chunk size in bytes.")
@selector_options
@source_options
@strategy_options
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def batch(inputs, out_dir: Path, keyframes_only: bool, engine: str, workers: int | None,
          ray_address: str | None, resume: bool, compression: str, chunk_size: int, quiet: bool,
          **kwargs) -> None:
    """Process many logs (files, folders, glob patterns), each exactly as `process` would.
    One bad log does not stop the others; the exit code is 1 if any failed."""
    from .app.batch import Job, find_logs, output_paths, run_batch
    from .selection.strategies import make_selector

    config = config_from(kwargs)
    name, params = strategy_params(kwargs)
    make_selector(name, config, **params)  # bad parameters fail now, not in every worker
    target_kfcr = kwargs.pop("target_kfcr")
    source_options = {k: kwargs.pop(k) for k in SOURCE_OPTION_NAMES}
    source_options = {k: v for k, v in source_options.items() if v is not None}
    source_options["allow_truncated"] = kwargs.pop("allow_truncated")
    logs = find_logs(inputs)
    outs = output_paths(logs, out_dir)
    jobs = [Job(str(log), str(out), source_options, name, params, config.as_dict(),
                keyframes_only, compression, chunk_size, target_kfcr)
            for log, out in zip(logs, outs)]
    start = time.perf_counter()
    frames = 0
    with progress_bar(quiet) as progress:
        task = progress.add_task(f"batch ({engine})", total=len(jobs), rate="", keyframes="-")

        def report(line: dict) -> None:
            nonlocal frames
            if line["status"] == "ok":
                frames += line.get("frames") or 0
            rate = f"{frames / (time.perf_counter() - start):.1f} fr/s"
            progress.update(task, advance=1, rate=rate)
            status = line["status"]
            detail = (f"{line['frames']} frames, {line['keyframes']} keyframes, "
                      f"{line['seconds']:.1f} s" if status != "failed" else line["error"])
            style = {"ok": "green", "skipped": "cyan", "failed": "red"}[status]
            console.print(Text.assemble((f"{status:>7} ", style), f"{line['input']}: {detail}"),
                          soft_wrap=True, highlight=False)

        results = run_batch(jobs, out_dir, engine, workers, ray_address, resume, report)
    failed = [r for r in results if r["status"] == "failed"]
    seconds = time.perf_counter() - start
    stdout.print(f"{len(results) - len(failed)} of {len(results)} logs done in {seconds:.1f} s "
                 f"({len(results) / max(seconds, 1e-9):.2f} logs/s, {frames / max(seconds, 1e-9):.1f} "
                 f"frames/s); manifest: {out_dir / 'manifest.jsonl'}", highlight=False)
    if failed:
        for r in failed:
            console.print(Text.assemble(("failed: ", "bold red"), f"{r['input']}: {r['error']}"),
                          soft_wrap=True, highlight=False)
        sys.exit(1)
