"""Cost and size of the Rerun recording at the defaults on 640x480 frames.

Run: ``python tests/bench/bench_rerun.py [--frames 300]`` (or ``pytest -m bench -s tests/bench``).
Prints process wall time without and with ``--rrd`` and the recording's bytes per frame.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main(frames: int = 300) -> dict:
    from click.testing import CliRunner

    from akfs_log.cli import main as cli

    def run(*args):
        result = CliRunner().invoke(cli, [str(a) for a in args])
        assert result.exit_code == 0, result.output

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run("synth", tmp / "seq", "--scene", "walking", "--frames", frames, "--quiet")
        run("process", tmp / "seq", tmp / "warm.mcap", "--quiet")  # JIT and file cache warm-up
        timings = {}
        for label, extra in (("without", []), ("with --rrd", ["--rrd", tmp / "run.rrd"])):
            best = float("inf")
            for _ in range(2):
                start = time.perf_counter()
                run("process", tmp / "seq", tmp / "out.mcap", "--quiet", "--force", *extra)
                best = min(best, time.perf_counter() - start)
            timings[label] = best
        size = (tmp / "run.rrd").stat().st_size
    cost = timings["with --rrd"] / timings["without"] - 1
    print(
        f"process {frames} frames 640x480: {timings['without']:.2f} s without recording, "
        f"{timings['with --rrd']:.2f} s with --rrd (+{100 * cost:.0f} %); recording "
        f"{size / frames / 1024:.1f} KB per frame at --rrd-scale 0.5"
    )
    return {"timings": timings, "bytes_per_frame": size / frames, "cost": cost}


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300)
    main(parser.parse_args().frames)
