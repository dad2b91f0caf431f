"""The first run on a fresh install (issue 47): ``akfs-log demo`` with an empty numba cache, the
seconds it spends compiling kernels (its summary's ``compile_seconds``) and its wall time, for
this tree and (``--old PATH``) another checkout beside it, in rounds (a slow spell of the VM hits
both trees).

Run: ``git worktree add --detach /tmp/old <commit>`` then ``python tests/bench/first_run.py
[--old /tmp/old] [--rounds 3]``. Each run is a fresh interpreter with its own empty
``NUMBA_CACHE_DIR`` and output folder. Prints best / median / every run, and the new tree's
compile time over the old's (best to best, median to median); asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import spread, versus

HERE = Path(__file__).resolve().parents[2]


def first_run(tree: Path) -> dict[str, float]:
    """One ``akfs-log demo`` of ``tree`` on an empty numba cache."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_CACHE_DIR": f"{tmp}/numba"}
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "akfs_log", "demo", "--quiet"], cwd=tmp, env=env,
                       check=True, capture_output=True)  # fmt: skip
        wall = time.perf_counter() - start
        summary = json.loads((Path(tmp) / "demo-out" / "summary.json").read_text())
    return {"compile": float(summary["compile_seconds"]), "wall": wall}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--old", type=Path, default=None, help="another checkout, run beside")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    trees = {"new": HERE} | ({"old": args.old.resolve()} if args.old else {})
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for _ in range(args.rounds):
        for name, tree in trees.items():
            runs[name].append(first_run(tree))
    for name, got in runs.items():
        print(f"{name}: compiling {spread([r['compile'] for r in got], ' s')}; "
              f"wall {spread([r['wall'] for r in got], ' s')}")  # fmt: skip
    if "old" in runs:
        new, old = ([r["compile"] for r in runs[k]] for k in ("new", "old"))
        print(f"new / old compile time: {versus(new, old)}")


if __name__ == "__main__":
    main()
