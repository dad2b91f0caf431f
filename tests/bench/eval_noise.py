"""How noisy the suite's metrics are, and how sharp the kept frames are (figures for
docs/EVALUATION.md; prints, asserts nothing).

Run: ``python tests/bench/eval_noise.py`` (needs ``akfs-log[eval]``), about two minutes.

* TSDF F-score noise: uniform selection shifted by 0..n/K-1 frames (equally good choices) on
  ``static``, ``lights`` and ``corridor``, at KFCR 90 and 95: the mean, std and range of its
  F-score. Differences between strategies below that are not a result.
* Sharpness on ``blur-turns``: the variance of the Laplacian of the keyframes each strategy keeps,
  as the mean percentile among all frames of the sequence.
"""

from __future__ import annotations

import numpy as np


def tsdf_noise() -> None:
    from akfs_log.evaluation import tsdf
    from akfs_log.evaluation.metrics import truth_points
    from akfs_log.synthetic import render_frames

    for scene, n in (("static", 90), ("lights", 120), ("corridor", 150)):
        rendered = list(render_frames(scene, frames=n, size=(256, 192)))
        frames = [r.frame for r in rendered]
        truth = tsdf.Reference(truth_points(rendered))
        for count in (n // 10, n // 20):
            step = n / count
            scores = []
            for offset in range(int(step)):
                kept = [min(n - 1, int(np.ceil(i * step)) + offset) for i in range(count)]
                fused = tsdf.fuse([frames[k] for k in kept])
                scores.append(tsdf.surface_metrics(fused, truth)["fscore"])
            print(f"{scene}, {count} keyframes: uniform's TSDF F-score over {len(scores)} offsets "
                  f"mean {np.mean(scores):.4f} std {np.std(scores):.4f} "
                  f"range {np.ptp(scores):.4f}", flush=True)  # fmt: skip


def sharpness() -> None:
    from akfs_log.selection.budget import calibrate
    from akfs_log.selection.offline.analysis import laplacian_variance
    from akfs_log.synthetic import render_frames

    frames = [r.frame for r in render_frames("blur-turns", frames=150, size=(256, 192))]
    sharp = np.array([laplacian_variance(f) for f in frames])
    for count in (15, 8):
        for name in ("optimal", "uniform", "adaptive+"):
            kept = calibrate(name, frames, count).result.keyframe_indices
            percentile = np.mean([(sharp < sharp[k]).mean() for k in kept])
            print(f"blur-turns, {count} keyframes, {name}: {len(kept)} kept at the "
                  f"{100 * percentile:.0f}th percentile of sharpness", flush=True)  # fmt: skip


if __name__ == "__main__":
    tsdf_noise()
    sharpness()
