"""A roofline of the default strategy's analysis: its pair scoring (pass 1's ``BatchScorer.maps``:
warp, z-buffer, SSIM statistics and blur, cost map) in ns a pixel-pair, beside what one core of
this machine can do, measured in the same run: a STREAM-like copy (bytes a second, numpy's and a
numba loop's) and a pure-FMA loop (float32 multiply-adds a second, on SIMD lanes, in L1).

    python tests/bench/roofline.py [--frames 300] [--runs 3]

One numba thread (NUMBA_NUM_THREADS=1, the analysis's blur helper thread too is timed in wall
time on one core's worth of work); the walking scene at 640x480 cycled (``bench_offline.stream``),
held in memory, analysed at the default width (64 px: 64x48 = 3072 pixels a pair). Prints best /
median / every run; asserts nothing.

The work a pixel-pair does, counted from the kernel (``selection/fused.py``): the projection
(~25 flops: three rows of a 4x4 transform, two divisions, rounding), the scatter and its
z-buffer test (~2), the SSIM inputs (3 products), the 11+11-tap separable Gaussian over 3
channels (132 flops: a multiply and an add a tap), the SSIM of one pixel (~20) and the cost
(~6): about 190 flops. Its memory traffic outside the caches' hot rows: the depth read (4 B),
the target index and depth written and read (8 + 8 B, twice), the warp and z-buffer written and
read (4 + 8 B, twice), the mask (1 B), the frame's gray, mean and second moment read (12 B), the
SSIM and cost maps written (8 B): about 70 B. The statistics and their blurs live in rings of 32
rows (``SLOTS``), in L1 at the analysis width. At ~2.7 flops a byte, from L2 the bound is
compute.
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import spread

FLOPS_PER_PIXEL_PAIR = 190
BYTES_PER_PIXEL_PAIR = 70


def copy_rates() -> dict[str, float]:
    """GB/s of a copy (bytes read + written) with numpy, of 256 MiB (DRAM) and of 256 KiB (L2)."""
    from akfs_log.jit import njit

    @njit(nogil=True, fastmath=True)
    def copy(src, dst, reps):
        for _ in range(reps):
            for i in range(src.size):
                dst[i] = src[i]

    out = {}
    for name, size, reps in (("DRAM", 64 << 20, 4), ("L2", 64 << 10, 4000)):
        src = np.random.rand(size).astype(np.float32)
        dst = np.empty_like(src)
        copy(src[:16], dst[:16], 1)
        best_np, best_nb = np.inf, np.inf
        for _ in range(5):
            start = time.perf_counter()
            for _ in range(reps):
                np.copyto(dst, src)
            best_np = min(best_np, time.perf_counter() - start)
            start = time.perf_counter()
            copy(src, dst, reps)
            best_nb = min(best_nb, time.perf_counter() - start)
        moved = 2 * src.nbytes * reps
        out[f"numpy copy {name} GB/s"] = moved / best_np / 1e9
        out[f"numba copy {name} GB/s"] = moved / best_nb / 1e9
    return out


def fma_rate() -> float:
    """GFLOP/s of float32 multiply-adds on one core: 16 independent lanes of 8 accumulators in
    L1, the loop vectorised by LLVM (fastmath)."""
    from akfs_log.jit import njit

    @njit(nogil=True, fastmath=True)
    def fma(acc, b, c, reps):
        for _ in range(reps):
            for i in range(acc.size):
                acc[i] = acc[i] * b + c
        return acc.sum()

    acc = np.ones(2048, np.float32)  # 8 KiB: in L1
    b, c = np.float32(0.999999), np.float32(1e-7)
    fma(acc, b, c, 1)
    reps = 200_000
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        fma(acc, b, c, reps)
        best = min(best, time.perf_counter() - start)
    return 2 * acc.size * reps / best / 1e9


def child(frames: int) -> None:
    from bench_offline import stream

    from akfs_log.selection.offline import scoring
    from akfs_log.selection.registry import make_selector

    held = list(stream(frames))
    make_selector("optimal").analyse(held[:40], None, 40)  # compiled, warm
    spent, pairs, pixels = [0.0], [0], [0]
    maps = scoring.BatchScorer.maps

    def timed(self, window, batch):
        start = time.perf_counter()
        out = maps(self, window, batch)
        spent[0] += time.perf_counter() - start
        pairs[0] += len(batch)
        pixels[0] += len(batch) * window.gray[0].size
        return out

    scoring.BatchScorer.maps = timed  # type: ignore[method-assign]
    selector = make_selector("optimal")
    start = time.perf_counter()
    selector.analyse(iter(held), None, frames)
    whole = time.perf_counter() - start
    print(json.dumps({"ns_per_pixel_pair": spent[0] / pixels[0] * 1e9,
                      "pairs_per_frame": pairs[0] / frames,
                      "scoring_ms": spent[0] / frames * 1e3,
                      "analysis_ms": whole / frames * 1e3}))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--child", action="store_true")
    args = parser.parse_args()
    if args.child:
        child(args.frames)
        return
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    runs = []
    for _ in range(args.runs):
        command = [sys.executable, __file__, "--frames", str(args.frames), "--child"]
        done = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    rates = [copy_rates() for _ in range(args.runs)]
    flops = [fma_rate() for _ in range(args.runs)]
    ns = [r["ns_per_pixel_pair"] for r in runs]
    print(f"pairs a frame: {statistics.median(r['pairs_per_frame'] for r in runs):.1f}; scoring "
          f"{spread([r['scoring_ms'] for r in runs], ' ms')} a frame, of the analysis's "
          f"{spread([r['analysis_ms'] for r in runs], ' ms')}")  # fmt: skip
    print(f"pair scoring: {spread(ns, ' ns')} a pixel-pair")
    for key in rates[0]:
        print(f"{key}: {spread([r[key] for r in rates], '', 1, best=max)}")
    print(f"float32 FMA GFLOP/s (one core, L1): {spread(flops, '', 1, best=max)}")
    peak_flops, l2 = max(flops), max(r["numba copy L2 GB/s"] for r in rates)
    compute_ns = FLOPS_PER_PIXEL_PAIR / peak_flops
    memory_ns = BYTES_PER_PIXEL_PAIR / l2
    best = min(ns)
    bound = max(compute_ns, memory_ns)
    print(f"roofline a pixel-pair (~{FLOPS_PER_PIXEL_PAIR} flops, ~{BYTES_PER_PIXEL_PAIR} B): "
          f"compute {compute_ns:.2f} ns at the FMA peak, memory {memory_ns:.2f} ns at the L2 "
          f"copy rate; measured {best:.1f} ns = {best / bound:.0f}x the bound")  # fmt: skip


if __name__ == "__main__":
    main()
