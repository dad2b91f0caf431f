"""``process`` throughput on a RealSense-shaped log recorded through image_transport: 1000 frames
of 640x480, ``rgb8; jpeg compressed bgr8`` colour (quality 90) and ``16UC1; compressedDepth png``
aligned depth, a ROS 2 MCAP as ``akfs-log synth --layout realsense`` writes it (rosbags' MCAP
storage: uncompressed chunks, as ``ros2 bag record`` writes by default).

Run: ``python tests/bench/bench_realsense.py [--frames 1000] [--repeat 3] [--log PATH]`` (or
``pytest -m bench -s tests/bench``). Prints figures; asserts nothing. Each pass runs in a fresh
interpreter, timed from before its imports (start-up included), as ``bench_process.py`` runs its
rows, in rounds; each row prints its best run, the median and every run:

* decode-only on one thread and on two: every colour and depth image decoded at full size;
* (a) ``process`` with the default strategy (its analysis reads JPEG colour at 1/8 in the DCT);
* (b) the same with the JPEG decoded at full size (what (a) saves).

Target of issue 23: (a) >= 100 frames/s on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import CHILD, child, cpu_ms, rate, settle

FULL_JPEG = CHILD.replace(
    "    from akfs_log.cli import main\n",
    "    from akfs_log.cli import main\n"
    "    from akfs_log.converters.roslike.stream import RosLikeSource\n"
    "    RosLikeSource._reduction = lambda self, rgb: 1  # (b): JPEG at full size\n",
)


def make_log(path: Path, frames: int) -> Path:
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.drivers import DriverLog, write_driver_log

    renderer = Renderer(build_scene("walking", frames), kinect_camera(640, 480), seed=0)
    return write_driver_log(renderer, path, DriverLog("realsense", "16UC1", 90), 0, force=True)


def summary(name: str, runs: list[dict]) -> str:
    rates = [rate(r) for r in runs]
    best = max(runs, key=rate)
    return (
        f"{name}: {max(rates):.1f} frames/s (median {statistics.median(rates):.1f}, all "
        + " / ".join(f"{x:.1f}" for x in rates)
        + f"; {best['seconds']:.1f} s wall, start-up included; CPU {cpu_ms(best):.1f} ms per frame;"
        f" peak RSS {best['peak_rss_mb']:.0f} MB)"
    )


def prepared_log(
    argv: list[str] | None, name: str, make, what: str
) -> tuple[argparse.Namespace, Path, Path]:
    """``(arguments, the log, the output path)``: ``--frames``, ``--repeat``, ``--log`` parsed,
    and the log made by ``make(path, frames)`` unless it exists (what it is: ``what``)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--log", type=Path, default=None, help="reuse (or keep) the log here")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix=f"akfs-bench-{Path(name).stem}-"))
    atexit.register(shutil.rmtree, tmp, True)  # its output, and the log unless --log kept it
    log = args.log or tmp / name
    if not log.exists():
        start = time.perf_counter()
        make(log, args.frames)
        size = log.stat().st_size / 2**20
        print(
            f"made {args.frames}-frame 640x480 {what} ({size:.0f} MiB) in "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )
    os.sync()
    return args, log, tmp / "out.mcap"


def main(argv: list[str] | None = None) -> None:
    args, log, out = prepared_log(argv, "realsense.mcap", make_log, "RealSense log")
    rows: dict[str, list[dict]] = {
        "decode-only, one thread": [],
        "decode-only, two threads": [],
        "(a) process, default strategy": [],
        "(b) the same, JPEG decoded at full size": [],
    }
    child("process", log, out)  # warm-up: numba's cache, the page cache
    settle(out)
    for _ in range(args.repeat):
        rows["decode-only, one thread"].append(child("decode", log, out, 1))
        rows["decode-only, two threads"].append(child("decode", log, out, 2))
        for name, code in (
            ("(a) process, default strategy", None),
            ("(b) the same, JPEG decoded at full size", FULL_JPEG),
        ):
            rows[name].append(child("process", log, out, code=code))
            settle(out)
    for name, runs in rows.items():
        print(summary(name, runs), flush=True)


if __name__ == "__main__":
    main()
