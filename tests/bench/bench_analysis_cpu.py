"""The CPU the default strategy's analysis (pass 1, no budget: the band is ``max_gap_frames``
wide) costs a 640x480 frame, with nothing to decode: the floor of what ``process`` adds to a
decode-only pass (issue 39), and how it scales with the analysis ``width`` and the band.

Run: ``python tests/bench/bench_analysis_cpu.py [--frames 300] [--runs 3] [--old PATH]``
(``--old``: another checkout, e.g. a ``git worktree`` of the commit before: the default setting
of both trees, each run right after the other, and the ratio). Each setting runs in
a fresh process on one numba thread (what ``process`` gives the analysis beside its decoders)
over the walking scene cycled (``bench_offline.stream``), held in memory; CPU is user + system of
every thread of the process during the analysis (the SSIM blur's helper thread included). Prints
best / median / every run; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import spread, versus

SETTINGS = [  # (width, max_gap_frames); the first is the default
    (64, 30),
    (48, 30),
    (32, 30),
    (64, 20),
    (64, 15),
]


def child(frames: int, width: int, gap: int) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_offline import stream

    from akfs_log.selection.registry import make_selector

    held = list(stream(frames))
    make_selector("optimal", width=width, max_gap_frames=gap).analyse(held[:40], None, 40)
    selector = make_selector("optimal", width=width, max_gap_frames=gap)
    cpu, wall = sum(os.times()[:2]), time.perf_counter()
    selector.analyse(iter(held), None, frames)
    cpu, wall = sum(os.times()[:2]) - cpu, time.perf_counter() - wall
    print(json.dumps({"cpu": cpu / frames * 1000, "wall": wall / frames * 1000}))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--child", nargs=2, type=int, default=None)
    parser.add_argument("--old", type=Path, default=None, help="another checkout, beside")
    args = parser.parse_args()
    if args.child:
        child(args.frames, *args.child)
        return
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    here = Path(__file__).resolve().parents[2]
    trees = {"this tree": here} | ({"old": args.old.resolve()} if args.old else {})
    settings = SETTINGS[:1] if args.old else SETTINGS
    runs: dict[tuple[str, int, int], list[dict]] = {}
    for _ in range(args.runs):  # in rounds: a slow spell of the VM hits every setting
        for width, gap in settings:
            for name, tree in trees.items():
                command = [sys.executable, str(tree / "tests" / "bench" / Path(__file__).name)]
                command += ["--frames", str(args.frames), "--child", str(width), str(gap)]
                tree_env = {**env, "PYTHONPATH": str(tree)}
                done = subprocess.run(command, capture_output=True, text=True, check=True,
                                      env=tree_env)  # fmt: skip
                got = json.loads(done.stdout.strip().splitlines()[-1])
                runs.setdefault((name, width, gap), []).append(got)
    for (name, width, gap), got in runs.items():
        cpu = spread([r["cpu"] for r in got], " ms")
        wall = statistics.median(r["wall"] for r in got)
        print(f"{name}: width {width}, max_gap_frames {gap}: CPU a frame {cpu}; "
              f"wall median {wall:.2f} ms")  # fmt: skip
    if args.old:
        new, old = ([r["cpu"] for r in runs[(k, *SETTINGS[0])]] for k in ("this tree", "old"))
        print(f"this tree / old, CPU a frame: {versus(new, old)}")


if __name__ == "__main__":
    main()
