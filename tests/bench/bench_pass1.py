"""Pass 1 of the default strategy (its analysis), per 640x480 frame, at KFCR 90 and 95, for this
tree and (``--old PATH``) another checkout beside it in the same run: the runs alternate, each in
a fresh process (best / median / every run; this VM drifts 20-30 %).

Run: ``git worktree add /tmp/old <commit>`` then ``python tests/bench/bench_pass1.py --old
/tmp/old [--frames 300] [--runs 5]``. The frames (the walking scene cycled, as
bench_offline.py streams them) are rendered once per process and held in memory: the figures
are the analysis alone, no decoding. Prints figures, asserts nothing.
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

HERE = Path(__file__).resolve().parents[2]


def child(frames: int) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_offline import stream

    import akfs_log
    from akfs_log.selection.registry import make_selector

    held = list(stream(frames))
    make_selector("optimal").analyse(held[:40], 4, 40)  # the kernels compiled or loaded
    out: dict[str, object] = {"from": akfs_log.__file__}
    for kfcr in (90, 95):
        selector = make_selector("optimal")
        start = time.perf_counter()
        selector.analyse(iter(held), round(frames * (100 - kfcr) / 100), frames)
        out[str(kfcr)] = (time.perf_counter() - start) / frames * 1000
    print(json.dumps(out))


def run(tree: Path, frames: int) -> dict[str, float]:
    """One child process with ``tree`` first on the import path (it must import that tree)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    command = [sys.executable, __file__, "--child", "--frames", str(frames)]
    done = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not result.pop("from").startswith(str(tree)):
        raise SystemExit(f"the child did not import akfs_log from {tree}")
    return {k: float(v) for k, v in result.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--old", type=Path)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--child", action="store_true")
    args = parser.parse_args()
    if args.child:
        child(args.frames)
        return
    trees = {"new": HERE} | ({"old": args.old.resolve()} if args.old else {})
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for _ in range(args.runs):
        for name, tree in trees.items():
            runs[name].append(run(tree, args.frames))
    for kfcr in ("90", "95"):
        for name in trees:
            got = [r[kfcr] for r in runs[name]]
            every = " / ".join(f"{x:.2f}" for x in got)
            print(f"pass 1 at KFCR {kfcr}, {name} tree: best {min(got):.2f} ms per frame, median "
                  f"{statistics.median(got):.2f} (every run {every})")  # fmt: skip


if __name__ == "__main__":
    main()
