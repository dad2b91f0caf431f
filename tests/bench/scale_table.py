"""docs/PERFORMANCE.md's "Processing scale" table: the paper's selector (``adaptive``) at scale
1.0 and 0.5 on each scene's default length at 640x480, seed 0, and its time per frame at each
scale (frames decoded beforehand; best, median and every one of ``--repeat`` runs).

Run: ``python tests/bench/scale_table.py [--repeat 3]``. Prints Markdown rows; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

SCENES = ("walking", "elevator", "slow-pan", "fast-rotation", "lights", "static")


def main(repeat: int = 3) -> None:
    import numpy as np

    from akfs_log import AdaptiveSelector, SelectorConfig
    from akfs_log.synthetic import render_frames

    print("| scene | frames | keyframes at 1.0 | keyframes at 0.5 | same decision | "
          "mean abs error change |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- |")
    seconds = {1.0: [0.0] * repeat, 0.5: [0.0] * repeat}  # per run, over every scene
    total = 0
    for scene in SCENES:
        frames = [r.frame for r in render_frames(scene, size=(640, 480), seed=0)]
        results = {}
        for scale in (1.0, 0.5):
            AdaptiveSelector(SelectorConfig(scale=scale)).run(frames[:3])  # JIT warm-up
            for k in range(repeat):
                start = time.perf_counter()
                results[scale] = AdaptiveSelector(SelectorConfig(scale=scale)).run(frames)
                seconds[scale][k] += time.perf_counter() - start
        total += len(frames)
        full, half = results[1.0].decisions, results[0.5].decisions
        same = np.mean([a.is_keyframe == b.is_keyframe for a, b in zip(full, half, strict=True)])
        change = np.mean([abs(a.error - b.error) for a, b in zip(full, half, strict=True)])
        print(f"| {scene} | {len(frames)} | {results[1.0].keyframes} | {results[0.5].keyframes} | "
              f"{100 * same:.1f} % | {change:.4f} |")  # fmt: skip
    for scale, runs in seconds.items():
        ms = sorted(1e3 * r / total for r in runs)
        print(
            f"scale {scale}: {ms[0]:.2f} ms/frame best, median {ms[len(ms) // 2]:.2f}, "
            f"all {' / '.join(f'{1e3 * r / total:.2f}' for r in runs)} ({total} frames)"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    main(parser.parse_args().repeat)
