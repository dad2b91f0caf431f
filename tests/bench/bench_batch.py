"""Batch throughput with 1 vs 2 local workers (logs/s and frames/s).

Run: ``python tests/bench/bench_batch.py [--logs 4 --frames 120]`` (or ``pytest -m bench -s
tests/bench``). Eight 320x240 synthetic logs by default; prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main(logs: int = 8, frames: int = 120) -> dict:
    from click.testing import CliRunner

    from akfs_log.cli import main as cli

    def run(*args):
        result = CliRunner().invoke(cli, [str(a) for a in args])
        assert result.exit_code in (0, 1), result.output
        return result

    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(logs):
            run(
                "synth",
                tmp / "logs" / f"log{i}",
                "--frames",
                frames,
                "--size",
                "320x240",
                "--seed",
                i,
                "--quiet",
            )
        run("process", tmp / "logs" / "log0", tmp / "warm.mcap", "--quiet")  # JIT cache
        for workers in (1, 2):
            start = time.perf_counter()
            run(
                "batch",
                tmp / "logs",
                "--out-dir",
                tmp / f"out{workers}",
                "--workers",
                workers,
                "--quiet",
            )
            seconds = time.perf_counter() - start
            figures[workers] = seconds
            print(
                f"{workers} worker(s): {logs} logs x {frames} frames in {seconds:.1f} s = "
                f"{logs / seconds:.2f} logs/s, {logs * frames / seconds:.1f} frames/s",
                flush=True,
            )
    print(f"speed-up 2 vs 1 workers: {figures[1] / figures[2]:.2f}x")
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--logs", type=int, default=8)
    parser.add_argument("--frames", type=int, default=120)
    args = parser.parse_args()
    main(args.logs, args.frames)
