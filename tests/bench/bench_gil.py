"""How much a reading thread in the same process slows the default strategy's analysis.

Run: ``python tests/bench/bench_gil.py [--frames 300]``. Prints figures; asserts nothing.

The analysis (``CostTable``, the band costs of ``optimal`` with the defaults) runs on 64-px
frames already in memory, three times each: alone, then beside a thread that reads a 640x480
log over and over through the converter (which decodes on its two threads), as ``process``
reads ahead while it analyses: a PNG-colour MCAP (its decoding mostly releases the GIL, and
keeps both cores busy) and a raw ROS 2 MCAP (its reading is mostly Python and copies under the
GIL, about one core). Per frame: wall time and the analysing thread's own CPU time. Where the
wall time grows and the CPU time does not, the analysis waits: for a core, or (raw ROS 2, with
a core to spare) for the GIL.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from bench_process import make_png_log, make_ros2_log, rendered, repeated


def table(frames):
    """The band costs as ``process`` computes them with the defaults (no budget: the band is
    ``max_gap_frames`` wide, 2 x 30 pairs per frame)."""
    from akfs_log import SelectorConfig, StrategySpec
    from akfs_log.selection.offline.table import CostTable

    p, c = StrategySpec().resolved(), SelectorConfig()
    return CostTable(
        frames, int(p["max_gap_frames"]), int(p["width"]), c.alpha, c.beta, p["uncovered"]
    )


def analyse(frames, label: str) -> None:
    for _ in range(3):
        cpu, wall = time.thread_time(), time.perf_counter()
        table(frames)
        wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
        n = len(frames)
        print(
            f"{label}: {wall / n * 1000:.2f} ms per frame wall, "
            f"{cpu / n * 1000:.2f} ms CPU of the analysing thread",
            flush=True,
        )


def beside(log: Path, frames, label: str) -> None:
    from akfs_log.converters import open_source

    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            for _ in open_source(log):
                if stop.is_set():
                    return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    time.sleep(1.0)  # the reader is under way
    try:
        analyse(frames, label)
    finally:
        stop.set()
        reader.join()


def main(frames: int = 300) -> None:
    import akfs_log.app  # noqa: F401  (the commands' thread settings)
    from akfs_log.selection.offline.analysis import analysis_frame

    base = rendered(frames)
    small = [analysis_frame(f, 64) for f in base]
    table(small[:40])  # kernels compiled or loaded
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "png.mcap"
        make_png_log(png, repeated(base, frames))
        ros2 = make_ros2_log(Path(tmp) / "ros2", repeated(base, frames))
        del base
        analyse(small, "analysis alone")
        beside(png, small, "beside a thread reading the PNG MCAP")
        beside(ros2, small, "beside a thread reading the raw ROS 2 MCAP")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300)
    main(parser.parse_args().frames)
