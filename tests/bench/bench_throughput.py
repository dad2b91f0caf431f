"""Issue 39's benchmark: for each input kind, ``process`` at the defaults and with
``--annotations-only`` against a decode-only pass on two threads, in one run, and (``--old
PATH``) another checkout beside this one.

Run: ``git worktree add --detach /tmp/old <commit>`` then ``python tests/bench/bench_throughput.py
[--old /tmp/old] [--frames 1000] [--repeat 3] [--kinds png,ros2,realsense,video] [--logs DIR]``
(``--logs``: where the logs are made once and kept; default a temporary folder). Prints figures
and a Markdown table; asserts nothing. ~15 min with ``--old`` and the four kinds.

Logs, 1000 frames of 640x480 of the synthetic ``walking`` scene:

* ``png``: what ``convert`` writes (PNG colour, raw 16-bit depth, zstd chunks; 150 rendered
  frames repeated, as ``bench_process.py`` makes it);
* ``ros2``: raw ``rgb8`` and ``16UC1`` ``sensor_msgs/Image``, written by rosbags (uncompressed
  chunks, as ``ros2 bag record`` writes by default);
* ``realsense``: ``akfs-log synth --layout realsense``: image_transport's ``jpeg`` colour and
  ``compressedDepth png`` aligned depth;
* ``video``: ``akfs-log synth --layout foxglove-h264``: H.264 colour in
  ``foxglove.CompressedVideo``, raw depth, written by the Foxglove SDK.

Every pass is a fresh interpreter timed from before its imports (``bench_process.CHILD``: the
start-up counts); each tree runs every kind once to fill its numba cache first. The passes run
in rounds (a slow spell of the shared VM hits every row), each tree's right after the other's;
every row prints its best run, the median and every run, CPU (user + system of every thread)
per frame, and the ratio to decode-only (best to best, median to median). Then start-up:
``process`` on a 10-frame 640x480 log, five runs a tree, and the floor any start-up with numba
kernels has (:func:`startup_floor`).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import (
    child,
    cpu_ms,
    make_png_log,
    make_ros2_log,
    rate,
    rendered,
    repeated,
    settle,
    spread,
)

HERE = Path(__file__).resolve().parents[2]
MODES = {  # row: the child's mode
    "decode-only, two threads": "decode",
    "process, defaults": "process",
    "process --annotations-only": "process --annotations-only",
}


def make_logs(folder: Path, kinds: list[str], frames: int) -> dict[str, Path]:
    """Each kind's log in ``folder`` (kept: made only where missing), and the 10-frame one."""
    import bench_realsense
    import bench_video

    folder.mkdir(parents=True, exist_ok=True)
    logs = {
        "png": folder / "png.mcap",
        "ros2": folder / "ros2" / "ros2.mcap",
        "realsense": folder / "realsense.mcap",
        "video": folder / "video.mcap",
        "small": folder / "small.mcap",
    }
    base = None
    for kind in [*kinds, "small"]:
        if logs[kind].exists():
            continue
        start = time.perf_counter()
        if kind in ("png", "ros2", "small"):
            base = base or rendered(min(frames, 150))
        if kind == "png":
            make_png_log(logs[kind], repeated(base, frames))
        elif kind == "small":
            make_png_log(logs[kind], repeated(base, 10))
        elif kind == "ros2":
            logs[kind] = make_ros2_log(folder / "ros2", repeated(base, frames))
        elif kind == "realsense":
            bench_realsense.make_log(logs[kind], frames)
        else:
            bench_video.make_log(logs[kind], frames)
        size = logs[kind].stat().st_size / 2**20
        print(f"made {kind} ({size:.0f} MiB) in {time.perf_counter() - start:.0f} s", flush=True)
    return logs


FLOOR = r"""
import sys, time
start = time.perf_counter()
import numpy
numpy_done = time.perf_counter()
import akfs_log.jit  # numba, as akfs-log imports it
numba_done = time.perf_counter()
sys.path.insert(0, sys.argv[1])
import trivial
trivial.one(1)
print(numpy_done - start, numba_done - numpy_done, time.perf_counter() - numba_done)
"""


def startup_floor(folder: Path, runs: int = 5) -> None:
    """What any start-up with numba kernels costs before akfs-log's own work: the interpreter,
    numpy, numba imported as ``akfs_log.jit`` does, and one trivial cached kernel's first
    dispatch (numba's target context, its cache), each in a fresh interpreter."""
    import subprocess

    (folder / "trivial.py").write_text(
        "from akfs_log.jit import njit\n\n@njit(cache=True)\ndef one(x):\n    return x + 1\n"
    )
    subprocess.run([sys.executable, "-c", FLOOR, str(folder)], check=True, capture_output=True)
    parts = []
    for _ in range(runs):
        start = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-c", FLOOR, str(folder)], check=True, capture_output=True, text=True
        )
        parts.append([*map(float, done.stdout.split()), time.perf_counter() - start])
    names = ("numpy", "numba", "first cached dispatch", "the whole interpreter")
    for i, name in enumerate(names):
        print(f"start-up floor, {name}: {spread([p[i] for p in parts], ' s', 3)}")


def figures(runs: list[dict]) -> tuple[float, float, str]:
    rates = [rate(r) for r in runs]
    return max(rates), statistics.median(rates), " / ".join(f"{x:.1f}" for x in rates)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--old", type=Path, default=None, help="another checkout, run beside")
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--kinds", default="png,ros2,realsense,video")
    parser.add_argument("--logs", type=Path, default=None, help="make the logs here and keep them")
    args = parser.parse_args(argv)
    kinds = args.kinds.split(",")
    trees = {"new": HERE} | ({"old": args.old.resolve()} if args.old else {})
    with tempfile.TemporaryDirectory(prefix="akfs-bench-throughput-") as tmp:
        logs = make_logs(args.logs or Path(tmp) / "logs", kinds, args.frames)
        out = Path(tmp) / "out.mcap"
        for tree in trees.values():  # numba's cache of each tree, each kind's kernels
            for kind in kinds:
                child("process", logs[kind], out, tree=tree)
                settle(out)
        runs: dict[tuple[str, str, str], list[dict]] = {}
        for _ in range(args.repeat):
            for kind in kinds:
                for row, mode in MODES.items():
                    for name, tree in trees.items():
                        runs.setdefault((kind, row, name), []).append(
                            child(mode, logs[kind], out, tree=tree)
                        )
                        settle(out)
        startup_floor(Path(tmp))
        startup: dict[str, list[float]] = {name: [] for name in trees}
        for _ in range(5):  # interleaved, as the rows are
            for name, tree in trees.items():
                startup[name].append(child("process", logs["small"], out, tree=tree)["seconds"])
    table = [
        "| log | tree | row | frames/s: best / median (every run) | CPU per frame (median) "
        "| ratio to decode-only: best / median |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for kind in kinds:
        for name in trees:
            decode = figures(runs[(kind, "decode-only, two threads", name)])
            for row in MODES:
                best, median, every = figures(runs[(kind, row, name)])
                cpu = statistics.median(cpu_ms(r) for r in runs[(kind, row, name)])
                ratio = (
                    f"{best / decode[0]:.2f} / {median / decode[1]:.2f}"
                    if row != "decode-only, two threads"
                    else ""
                )
                table.append(
                    f"| {kind} | {name} | {row} | {best:.1f} / {median:.1f} ({every}) | "
                    f"{cpu:.1f} ms | {ratio} |"
                )
    print("\n".join(table))
    for name, seconds in startup.items():
        print(f"start-up ({name}): process on a 10-frame 640x480 log {spread(seconds, ' s')}")


if __name__ == "__main__":
    main()
