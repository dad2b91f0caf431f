"""End-to-end ``process`` throughput and memory on 640x480 logs, against decode-only passes.

Run: ``python tests/bench/bench_process.py [--frames 1000] [--long 3000] [--only a,b,c,d]`` (or
``pytest -m bench -s tests/bench``). Prints figures; asserts nothing. Every pass runs in a fresh
interpreter (after one warm-up run that fills numba's cache), timed from before ``import`` to
exit, so start-up counts; peak RSS is the child's own ``VmHWM``. Each run writes a new output,
and the last one is removed and synced before the next run starts.

Logs (the synthetic ``walking`` scene, ``--frames`` rendered once and repeated for longer logs):

* ``png``: what ``convert`` writes: PNG colour, raw 16-bit depth, zstd chunks.
* ``ros2``: a ROS 2 MCAP written by rosbags (``sensor_msgs/Image`` ``rgb8`` colour, ``16UC1``
  depth, uncompressed chunks, as ``ros2 bag record`` writes by default).

Every row and decode-only pass runs ``--repeat`` times (3), in rounds; each prints its best run
(the least disturbed by the shared machine), the median and every run.

Rows: (a) ``png`` with the default strategy, (b) the same with ``--annotations-only``, (c)
``ros2`` with the default strategy, (d) ``png`` with ``--strategy adaptive``; each against a
decode-only pass of its log on one thread and on two (every image decoded, nothing else).
Then start-up (``process`` on a 10-frame log), and peak RSS at ``--frames`` and ``--long``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rendered(frames: int):
    from akfs_log.synthetic import render_frames

    return [r.frame for r in render_frames("walking", frames=frames, size=(640, 480), seed=0)]


def repeated(base, frames: int):
    """``base`` repeated (shifted in time) to ``frames`` frames."""
    import dataclasses

    period = base[-1].timestamp_ns - base[0].timestamp_ns + 33_333_333
    for i in range(frames):
        f = base[i % len(base)]
        shift = (i // len(base)) * period
        yield dataclasses.replace(f, index=i, timestamp_ns=f.timestamp_ns + shift)


def make_png_log(path: Path, frames) -> None:
    from akfs_log.sinks.mcap_frames import FrameMcapWriter

    with open(path, "wb") as stream:
        writer = FrameMcapWriter(stream, "zstd", 4 << 20)
        for f in frames:
            writer.write(f)
        writer.finish()


def make_ros2_log(path: Path, frames) -> Path:
    sys.path.insert(0, str(ROOT))
    import roswriters as rw
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        # rosbags' MCAP storage writes uncompressed chunks, as rosbag2's default does
        rw.write_all(writer, msgs, rw.robot_messages(list(frames), msgs))
    return next(path.glob("*.mcap"))


CHILD = r"""
import json, os, sys, time
start = time.perf_counter()
mode, log, out, threads = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
try:  # as the akfs-log script starts (its malloc settings)
    from akfs_log.entry import tune_malloc
    tune_malloc()
except ImportError:  # an older tree, before/after
    pass
if mode == "decode":
    from akfs_log.converters import open_source
    from akfs_log.converters.interface import source as base
    base.DECODE_THREADS = threads
    frames = sum(1 for _ in open_source(log))
else:
    from akfs_log.cli import main
    args = ["process", log, out, "--quiet", "--force", "--summary", out + ".json"]
    args += mode.split()[1:]
    try:
        main(args)
    except SystemExit as exc:
        assert exc.code == 0, exc.code
    frames = json.load(open(out + ".json"))["frames"]
seconds = time.perf_counter() - start
cpu = sum(os.times()[:2])  # user + system, every thread of this process
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"frames": frames, "seconds": seconds, "cpu": cpu, "peak_rss_mb": hwm / 1024}))
"""


def child(
    mode: str,
    log: Path,
    out: Path,
    threads: int = 2,
    code: str | None = None,
    tree: Path | None = None,
) -> dict:
    """One pass in a fresh interpreter (``code``: another child script taking the same
    arguments; ``tree``: another checkout's akfs-log, first on its path); wall time includes its
    start-up."""
    env = None if tree is None else {**os.environ, "PYTHONPATH": str(tree)}
    result = subprocess.run(
        [sys.executable, "-c", code or CHILD, mode, str(log), str(out), str(threads)],
        capture_output=True,
        text=True,
        env=env,
    )
    if result.returncode != 0:
        raise RuntimeError(f"{mode} on {log}: {result.stderr.strip()[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def settle(path: Path) -> None:
    """Removes an output and writes the kernel's dirty pages out, untimed: the next run must not
    wait for this one's writeback (which an output written over the last one's does)."""
    path.unlink(missing_ok=True)
    os.sync()


def rate(r: dict) -> float:
    return r["frames"] / r["seconds"]


def spread(values: list[float], unit: str = "", digits: int = 2, best=min) -> str:
    """``values`` as the benchmarks print them: the best (``min`` or ``max``), the median, every
    run in order."""
    every = " / ".join(f"{v:.{digits}f}" for v in values)
    return (
        f"{best(values):.{digits}f}{unit} best, median {statistics.median(values):.{digits}f}"
        f" (every run {every})"
    )


def versus(new: list[float], old: list[float]) -> str:
    """Two trees' runs of one figure as a ratio: best to best, median to median."""
    median = statistics.median(new) / statistics.median(old)
    return f"best {min(new) / min(old):.2f}, median {median:.2f}"


def cpu_ms(r: dict) -> float:
    """CPU time (user + system, all threads, start-up included) per frame: on 2 cores, N
    frames/s leaves at most 2000 / N ms of it per frame."""
    return r["cpu"] / r["frames"] * 1000


ROWS = {  # name: (log, process options)
    "a": ("png", ""),
    "b": ("png", "--annotations-only"),
    "c": ("ros2", ""),
    "d": ("png", "--strategy adaptive"),
}
LABELS = {
    "a": "(a) PNG + raw depth MCAP, default strategy",
    "b": "(b) same, --annotations-only",
    "c": "(c) ROS 2 MCAP, raw rgb8, default strategy",
    "d": "(d) PNG + raw depth MCAP, --strategy adaptive",
}


def selector_ms(frames) -> None:
    """The exact selector (``adaptive``, scale 1.0) per 640x480 frame already in memory, and the
    float64 NumPy/SciPy oracle of the tests on the first 10 of them, in this process."""
    sys.path.insert(0, str(ROOT))
    import oracle

    from akfs_log import AdaptiveSelector, SelectorConfig

    selector = AdaptiveSelector(SelectorConfig())
    selector.run(frames[:5])  # compiled or loaded from the cache
    best = float("inf")
    for _ in range(3):
        selector.reset()
        t = time.perf_counter()
        for frame in frames:
            selector.update(frame)
        best = min(best, (time.perf_counter() - t) / len(frames) * 1000)
    t = time.perf_counter()
    oracle.select(frames[:10])
    slow = (time.perf_counter() - t) / 10 * 1000
    print(
        f"exact selector: {best:.2f} ms/frame (best of 3 over {len(frames)}); oracle {slow:.0f} ms"
    )


def main(frames: int = 1000, long: int = 3000, only: str = "abcd", repeat: int = 3) -> dict:
    figures: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        base = rendered(frames)
        logs = {"png": tmp / "png.mcap"}
        make_png_log(logs["png"], repeated(base, frames))
        if "c" in only:
            logs["ros2"] = make_ros2_log(tmp / "ros2", repeated(base, frames))
        small = tmp / "small.mcap"
        make_png_log(small, repeated(base[:10], 10))
        os.sync()  # the new logs' writeback is not to slow the runs below
        sizes = ", ".join(f"{k} {v.stat().st_size / 2**20:.0f} MiB" for k, v in logs.items())
        print(f"made {frames}-frame 640x480 logs ({sizes}) in {time.perf_counter() - t:.0f} s")
        child("process", small, tmp / "warm.mcap")  # fills numba's cache: later runs load it
        decode: dict[str, list[tuple[dict, dict]]] = {}
        runs: dict[str, list[dict]] = {row: [] for row in only}
        for _ in range(repeat):  # in rounds, so that a slow spell of the machine hits every row
            for name in sorted({ROWS[r][0] for r in only}):
                one, two = (child("decode", logs[name], tmp / "x", threads=n) for n in (1, 2))
                decode.setdefault(name, []).append((one, two))
            for row in only:
                name, options = ROWS[row]
                out = tmp / f"out-{row}.mcap"
                runs[row].append(child(f"process {options}".strip(), logs[name], out))
                settle(out)
        for name, pairs in decode.items():
            one = min((p[0] for p in pairs), key=lambda r: r["seconds"])
            two = min((p[1] for p in pairs), key=lambda r: r["seconds"])
            decode[name] = [(one, two)]
            print(
                f"decode-only {name}: {rate(one):.1f} frames/s on one thread, {rate(two):.1f} on "
                f"two ({one['seconds']:.1f} / {two['seconds']:.1f} s; CPU {cpu_ms(one):.1f} / "
                f"{cpu_ms(two):.1f} ms per frame)",
                flush=True,
            )
        for row in only:
            name = ROWS[row][0]
            ordered = sorted(runs[row], key=lambda r: r["seconds"])
            r = ordered[0]
            one, two = decode[name][0]
            figures[row] = r
            median = rate(ordered[len(ordered) // 2])
            every = " / ".join(f"{rate(x):.1f}" for x in runs[row])
            print(
                f"{LABELS[row]}: {rate(r):.1f} frames/s (median {median:.1f}, all {every}; "
                f"{r['seconds']:.1f} s wall, start-up included), "
                f"{r['seconds'] / one['seconds']:.2f}x decode-only on one thread, "
                f"{r['seconds'] / two['seconds']:.2f}x on two; CPU "
                f"{cpu_ms(r):.1f} ms per frame; peak RSS {r['peak_rss_mb']:.0f} MB",
                flush=True,
            )
        selector_ms(base[:120])
        startup = min(child("process", small, tmp / "s.mcap")["seconds"] for _ in range(3))
        figures["startup"] = startup
        print(f"start-up: process on a 10-frame log takes {startup:.2f} s wall (best of 3)")
        if long:
            logs["png"].unlink()
            make_png_log(logs["png"], repeated(base, long))
            os.sync()
            r = child("process", logs["png"], tmp / "out-long.mcap")
            a = figures.get("a", {}).get("peak_rss_mb")
            figures["long"] = r
            change = f" ({100 * (r['peak_rss_mb'] / a - 1):+.1f} % vs {frames})" if a else ""
            print(
                f"{long} frames, default strategy: {rate(r):.1f} frames/s, peak RSS "
                f"{r['peak_rss_mb']:.0f} MB{change}"
            )
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--long", type=int, default=3000)
    parser.add_argument("--only", default="abcd")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    main(args.frames, args.long, args.only.replace(",", ""), args.repeat)
