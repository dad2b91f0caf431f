"""What a run needs, as frozen specs: the command line builds them, library calls take them.

* :class:`~akfs_log.converters.SourceOptions`: how to read the input (topics, intrinsics, ...).
* :class:`~akfs_log.selection.registry.StrategySpec`: which strategy, its parameters, the
  paper's parameters (:class:`~akfs_log.selection.base.SelectorConfig`), an optional budget;
  :class:`StrategyOptions` is its flat, one-field-per-option form.
* :class:`OutputOptions`: where and how the annotated MCAP is written.
* :class:`RecordingOptions`: the Rerun recording, if any.
* :class:`SynthSpec`, :class:`EvalOptions`, :class:`BatchOptions`: the other commands' options.

Every field carries its help (:func:`akfs_log.fields.option`). Errors name the spec field in
backquotes (`` `theta0` ``); the CLI shows its flag instead. Nothing here imports the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from ..converters.interface.options import SourceOptions
from ..errors import ConfigError
from ..fields import option
from ..selection.base import SelectorConfig
from ..selection.registry import DEFAULT_STRATEGY, STRATEGIES, StrategySpec

KEEP = "input"  # --compression: the input's own chunk compression
COMPRESSIONS = (KEEP, "zstd", "lz4", "none")
CHUNK_SIZE = 4 << 20
EXPORT_FORMATS = ("tum", "nerfstudio", "colmap", "csv")  # export --format (docs/OUTPUT.md)
SUITES = ("synthetic",)
# the layouts of `synth --layout` besides tum: akfs_log.synthetic.drivers.LAYOUTS describes each
# (not imported here: it loads the renderer; a test holds the two equal)
DRIVER_LAYOUTS = ("realsense", "realsense-raw", "realsense-unaligned", "usb-yuyv", "ros2-h264",
                  "ros2-ffmpeg", "foxglove-h264", "foxglove-h265")  # fmt: skip
ENGINES = ("local", "ray")
NOT_RANGE = tuple(f.name for f in fields(SourceOptions) if f.name not in ("start", "end"))
# export reads an annotated MCAP: the time range, which camera of several, and the units of its
# 16-bit depth (where process was told them, its record says them: docs/OUTPUT.md)
EXPORT_SKIPS = tuple(name for name in NOT_RANGE if name not in ("camera", "depth_scale"))
_GUARDS = STRATEGIES["adaptive+"].params
_COMPARED = ",".join(name for name, s in STRATEGIES.items() if s.compared)
_BUDGET = "Keyframe budget: set the strategy's main parameter by search to"


@dataclass(frozen=True)
class StrategyOptions:
    """The options that make a :class:`StrategySpec` (with a :class:`SelectorConfig`)."""

    strategy: str = option(
        DEFAULT_STRATEGY,
        "Selection strategy: "
        + "; ".join(f"{n} = {s.help}" for n, s in STRATEGIES.items() if s.compared)
        + " (docs/EVALUATION.md).",
        choices=tuple(STRATEGIES),
    )
    min_overlap: float | None = option(
        None, f"adaptive+: keyframe below this co-visible fraction [{_GUARDS['min_overlap']}]."
    )
    max_gap_s: float | None = option(
        None,
        f"adaptive+: keyframe after this many seconds [{_GUARDS['max_gap_s']}]; optimal: the "
        "longest gap it plans, budget or not (for fusing depth: docs/EVALUATION.md) [none].",
    )
    max_gap_frames: int | None = option(
        None,
        "adaptive+: keyframe after this many frames; optimal: the longest gap it plans "
        f"[{STRATEGIES['optimal'].params['max_gap_frames']}, raised to fit a small budget].",
    )
    price: float | None = option(
        None,
        "optimal, without a budget: the cost one keyframe must save (summed per-frame error) "
        f"[{STRATEGIES['optimal'].params['price']}].",
    )
    max_frame_error: float | None = option(
        None,
        "optimal, instead of a budget: keep the fewest keyframes with which no dropped frame's "
        "predicted error (the paper's error per pixel, each pixel from the better of its two "
        "keyframes) exceeds this.",
    )
    change: float | None = option(
        None,
        "optimal: where a dropped frame's two keyframes disagree about a pixel by more than this "
        "(the scene changed between them: a door, a person), that region is explained by one "
        "keyframe as a whole, not a mosaic of both (inf: every pixel from the better) "
        f"[{STRATEGIES['optimal'].params['change']}].",
    )
    hold: float | None = option(
        None,
        "optimal, with --change: what each pixel of a dropped frame's changed region costs per "
        "frame to its nearer keyframe, and each it still misses (spreads keyframes through "
        f"motion) [{STRATEGIES['optimal'].params['hold']}].",
    )
    target_kfcr: float | None = option(None, f"{_BUDGET} drop this percentage of frames.")
    keyframes: int | None = option(None, f"{_BUDGET} keep this many keyframes.")

    GUARDS = ("min_overlap", "max_gap_s", "max_gap_frames", "price", "max_frame_error", "change",
              "hold")  # fmt: skip

    def spec(self, config: SelectorConfig) -> StrategySpec:
        params = {k: v for k in self.GUARDS if (v := getattr(self, k)) is not None}
        return StrategySpec(self.strategy, params, config, self.keyframes, self.target_kfcr)


@dataclass(frozen=True)
class OutputOptions:
    """The annotated MCAP a run writes."""

    path: Path
    keyframes_only: bool = option(
        False, "Drop the colour, depth and camera-info messages of non-keyframes."
    )
    compression: str = option(
        KEEP,
        "MCAP chunk compression: `input` keeps the input MCAP's (its chunks are copied as they "
        "are; zstd for a folder or a bag), or zstd, lz4, none (chunks re-compressed).",
        choices=COMPRESSIONS,
    )
    chunk_size: int = option(CHUNK_SIZE, "MCAP chunk size in bytes (of re-written chunks).")
    annotations_only: bool = option(
        False,
        "Write only the /akfs/* channels and the metadata (no copy of the input): open it beside "
        "the input in Foxglove or Rerun.",
    )
    summary: Path | None = option(None, "Also write the summary as JSON (with keyframe indices).")
    force: bool = option(False, "Replace the output if it exists.")

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise ConfigError(
                f"`compression` must be one of {', '.join(COMPRESSIONS)}, got {self.compression!r}"
            )
        if self.keyframes_only and self.annotations_only:
            raise ConfigError("`keyframes_only` and `annotations_only` exclude each other")
        if not 1024 <= self.chunk_size <= 1 << 30:
            raise ConfigError(f"`chunk_size` must be within 1024..{1 << 30}, got {self.chunk_size}")


@dataclass(frozen=True)
class RecordingOptions:
    """A Rerun recording of every decision (nothing of Rerun is imported without one)."""

    rrd: Path | None = option(None, "Save a Rerun recording of every decision to this .rrd file.")
    spawn: bool = option(False, "Open a Rerun viewer and stream to it.")
    connect: str | None = option(
        None,
        "Stream to a running Rerun viewer (default address, or rerun+http://HOST:PORT/proxy).",
        flag_value="default",
        metavar="[URL]",
    )
    rrd_scale: float = option(0.5, "Image scale in the recording.")
    rrd_points: bool = option(
        True, "Log each keyframe's coloured point cloud (the scene in the 3D view)."
    )
    serve_web: bool = option(
        False,
        "Serve Rerun's web viewer (http://localhost:9090, works over SSH with the ports "
        "forwarded) and keep serving until Ctrl-C.",
    )
    host: str = option(
        "127.0.0.1",
        "The address --serve-web listens on: this machine only by default; 0.0.0.0 for every "
        "interface (anyone who reaches it sees the recording).",
    )

    @property
    def enabled(self) -> bool:
        return bool(self.rrd or self.spawn or self.connect or self.serve_web)

    @property
    def where(self) -> str:
        return str(self.rrd) if self.rrd else "the viewer"


@dataclass(frozen=True)
class SynthSpec:
    """A synthetic scene to render (docs/SYNTHETIC.md)."""

    scene: str = option(
        "walking",
        "static, slow-pan, fast-rotation, walking, lights, elevator, corridor, tum-fr1-xyz, "
        "stop-and-go, blur-turns, or trajectory (with a trajectory file).",
    )
    frames: int | None = option(None, "Number of frames (default: the scene's own length).")
    size: str = option("640x480", "Image size WxH.")
    seed: int = option(0, "Noise seed.")
    noise: bool = option(True, "Image and depth noise.")
    motion_blur: bool = option(False, "Blur proportional to image motion.")
    trajectory_dir: Path | None = option(
        None, "Folder of other freiburg1_xyz trajectories (tum-fr1-xyz; default: the shipped ones)."
    )
    trajectory: Path | None = option(
        None, "TUM trajectory file to render along (trajectory scene)."
    )
    stamps: Path | None = option(
        None, "TUM file whose stamps are the frame times (trajectory scene; default 30 Hz)."
    )
    layout: str = option(
        "tum",
        "tum (a TUM folder), or a camera driver's log: realsense (JPEG + compressedDepth), "
        "realsense-raw, realsense-unaligned (depth from its own camera), usb-yuyv, video-coded "
        "colour: ros2-h264, ros2-ffmpeg, foxglove-h264, foxglove-h265 (the Foxglove SDK); OUT "
        "ending in .mcap is ROS 2, in .bag ROS 1 (docs/SYNTHETIC.md).",
        choices=("tum", *DRIVER_LAYOUTS),
    )
    depth_encoding: str = option(
        "16UC1",
        "compressedDepth of the realsense layout: 16UC1 or 32FC1.",
        choices=("16UC1", "32FC1"),
    )
    jpeg_quality: int = option(90, "JPEG quality of the realsense layout's colour.")

    def __post_init__(self) -> None:
        w, h = self.width_height
        if not (8 <= w <= 4096 and 8 <= h <= 4096):
            raise ConfigError(f"`size`: each side must be within 8..4096, got {self.size!r}")
        if self.frames is not None and not 1 <= self.frames <= 100000:
            raise ConfigError(f"`frames` must be within 1..100000, got {self.frames}")
        if self.trajectory_dir is not None and self.scene != "tum-fr1-xyz":
            raise ConfigError("`trajectory_dir` only applies to scene tum-fr1-xyz")
        if (self.trajectory is not None or self.stamps is not None) and self.scene != "trajectory":
            raise ConfigError("`trajectory` and `stamps` only apply to scene trajectory")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"`jpeg_quality` must be within 1..100, got {self.jpeg_quality}")

    @property
    def width_height(self) -> tuple[int, int]:
        try:
            w, h = (int(v) for v in self.size.lower().split("x"))
        except ValueError:
            raise ConfigError(
                f"`size`: expected WIDTHxHEIGHT such as 640x480, got {self.size!r}"
            ) from None
        return w, h


@dataclass(frozen=True)
class EvalOptions:
    """What ``eval`` compares and where it writes (docs/EVALUATION.md)."""

    out: Path | None = option(
        None, "Folder for results.csv, results.json and plots.", required=True
    )
    suite: str | None = option(
        None, "Render the named synthetic scenes and evaluate on them.", choices=SUITES
    )
    strategies: str = option(_COMPARED, f"Comma-separated, of: {', '.join(STRATEGIES)}.")
    report: Path | None = option(None, "Markdown report path (default OUT/RESULTS.md).")
    suite_frames: int = option(150, "Frames per synthetic scene (at most its default length).")
    scenes: str | None = option(None, "Comma-separated scenes of the suite (default: all).")
    kfcr: str | None = option(
        None,
        "Comma-separated KFCR budgets (%), e.g. 80,90,95,98: the rate-distortion run "
        "(default: the one budget of --target-kfcr or --keyframes).",
    )
    voxel: float = option(0.01, "Voxel size (m) of the 3D metrics.")
    force: bool = option(False, "Write into an existing OUT folder that akfs-log did not make.")

    def __post_init__(self) -> None:
        for value in self.budgets:
            if not 0 <= value < 100:
                raise ConfigError(f"`kfcr` values must be in [0, 100), got {value:g}")

    @property
    def names(self) -> list[str]:
        return [n.strip() for n in self.strategies.split(",") if n.strip()]

    @property
    def scene_names(self) -> list[str] | None:
        return [n.strip() for n in self.scenes.split(",") if n.strip()] if self.scenes else None

    @property
    def budgets(self) -> list[float]:
        try:
            return [float(v) for v in (self.kfcr or "").split(",") if v.strip()]
        except ValueError:
            raise ConfigError(
                f"`kfcr` must be numbers separated by commas: {self.kfcr!r}"
            ) from None


@dataclass(frozen=True)
class BatchOptions:
    """How ``batch`` runs its logs (docs/BATCH.md)."""

    out_dir: Path | None = option(
        None, "Where the outputs (mirroring the input names) and manifest.jsonl go.", required=True
    )
    engine: str = option(
        "local",
        "local: a process pool; ray: one Ray task per log (pip install 'akfs-log[ray]').",
        choices=ENGINES,
    )
    workers: int | None = option(
        None, "Parallel logs (default: the CPU count; for a new local Ray, its CPUs)."
    )
    ray_address: str | None = option(
        None, "Join this Ray cluster (auto, ray://HOST:10001, HOST:6379); default: a local Ray."
    )
    resume: bool = option(False, "Skip logs whose output is complete and input unchanged.")

    def __post_init__(self) -> None:
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"`workers` must be >= 1, got {self.workers}")


__all__ = [
    "COMPRESSIONS",
    "BatchOptions",
    "EvalOptions",
    "OutputOptions",
    "RecordingOptions",
    "SelectorConfig",
    "SourceOptions",
    "StrategyOptions",
    "StrategySpec",
    "SynthSpec",
]
