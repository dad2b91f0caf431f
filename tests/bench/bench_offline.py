"""The offline strategy's cost: its analysis pass per 640x480 frame beside the adaptive selector,
and its peak memory at 1000 and 3000 frames (each size in a fresh process).

Run: ``python tests/bench/bench_offline.py`` (or ``pytest -m bench -s tests/bench``). The frames
cycle through 60 rendered ones (forwards, then backwards, so the motion stays continuous), so a
long log costs no rendering and no memory of its own. Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import replace

POOL = 60


def stream(count: int, size=(640, 480)):
    from akfs_log.synthetic import render_frames

    pool = [r.frame for r in render_frames("walking", frames=POOL, size=size, seed=0)]
    cycle = pool + pool[-2:0:-1]
    step = pool[1].timestamp_ns - pool[0].timestamp_ns
    for i in range(count):
        yield replace(cycle[i % len(cycle)], index=i, timestamp_ns=pool[0].timestamp_ns + i * step)


def measure(count: int) -> dict:
    from akfs_log.selection.registry import make_selector

    list(make_selector("optimal").analyse(stream(40), 4, 40).keyframes)  # JIT warm-up
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    selector = make_selector("optimal")
    start = time.perf_counter()
    plan = selector.analyse(stream(count), max(1, count // 10), count)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    adaptive = make_selector("adaptive+")
    frames = list(stream(60))
    adaptive.run(frames[:5])
    start = time.perf_counter()
    adaptive.run(frames)
    adaptive_ms = (time.perf_counter() - start) / len(frames) * 1000
    return {
        "frames": count,
        "keyframes": len(plan.keyframes),
        "gap": plan.gap,
        "analysis_ms_per_frame": seconds / count * 1000,
        "adaptive_plus_ms_per_frame": adaptive_ms,
        "peak_rss_mib": peak / 1024,
        "rss_before_mib": before / 1024,
    }


def main(sizes=(1000, 3000)) -> list[dict]:
    results = []
    for count in sizes:
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(count)],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        results.append(r)
        print(
            f"optimal, {r['frames']} frames 640x480 (KFCR 90, band {r['gap']}): analysis "
            f"{r['analysis_ms_per_frame']:.2f} ms/frame (adaptive+ selector: "
            f"{r['adaptive_plus_ms_per_frame']:.2f} ms/frame), peak RSS {r['peak_rss_mib']:.0f} "
            f"MiB ({r['rss_before_mib']:.0f} MiB before the analysis)",
            flush=True,
        )
    if len(results) == 2:
        print(f"peak RSS {results[1]['frames']} vs {results[0]['frames']} frames: "
              f"{results[1]['peak_rss_mib'] / results[0]['peak_rss_mib']:.3f}x")  # fmt: skip
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", type=int, help="measure one size in this process (JSON out)")
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one)))
    else:
        main()
