"""How noisy the suite's metrics are, and how sharp the kept frames are (figures for
docs/EVALUATION.md; prints, asserts nothing).

Run: ``python tests/bench/eval_noise.py`` (needs ``akfs-log[eval]``), about five minutes;
``python tests/bench/eval_noise.py SCENE ...``: only the TSDF noise of those scenes.

* TSDF F-score noise: uniform selection shifted by 0..n/K-1 frames (equally good choices) on
  ``static``, ``lights`` and ``corridor``, at KFCR 90 and 95: the mean, std and range of its
  F-score. Differences between strategies below that are not a result.
* Pooled PSNR noise: the same shifted uniform selections on every suite scene, at KFCR 90 and 95,
  under both judges (each pixel from the better neighbouring keyframe, and from the nearer in
  time): the std and range of pooled dropped-frame PSNR over the offsets.
* Sharpness on ``blur-turns``: the variance of the Laplacian of the keyframes each strategy keeps,
  as the mean percentile among all frames of the sequence.
"""

from __future__ import annotations

import numpy as np


def tsdf_noise(scenes=(("static", 90), ("lights", 120), ("corridor", 150))) -> None:
    from akfs_log.evaluation import tsdf
    from akfs_log.evaluation.metrics import truth_points
    from akfs_log.synthetic import render_frames

    for scene, n in scenes:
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


def psnr_noise() -> None:
    from akfs_log.evaluation.metrics import SUITE_FRAMES, SUITE_SIZE, prediction_errors
    from akfs_log.synthetic import SCENES, SUITE, render_frames

    for scene in SUITE:
        try:
            n = min(SUITE_FRAMES, SCENES[scene][1])
            frames = [r.frame for r in render_frames(scene, frames=n, size=SUITE_SIZE)]
        except Exception as exc:  # e.g. tum-fr1-xyz without its trajectory files
            print(f"{scene}: not rendered ({exc})")
            continue
        for kfcr in (90, 95):
            count = round(n * (100 - kfcr) / 100)
            step = n / count
            best, nearer = [], []
            for offset in range(int(step)):
                kept = sorted({min(n - 1, int(np.ceil(i * step)) + offset) for i in range(count)})
                m = prediction_errors(frames, kept)
                best.append(m["pooled_psnr"])
                nearer.append(m["pooled_psnr_nearer"])
            print(f"{scene}, KFCR {kfcr} ({count} keyframes), uniform over {len(best)} offsets: "
                  f"pooled PSNR std {np.std(best):.2f} range {np.ptp(best):.2f} dB; "
                  f"nearer judge std {np.std(nearer):.2f} range {np.ptp(nearer):.2f} dB",
                  flush=True)  # fmt: skip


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
    import sys

    if sys.argv[1:]:  # only the TSDF noise of the scenes named (150 frames each)
        tsdf_noise([(name, 150) for name in sys.argv[1:]])
        sys.exit()
    psnr_noise()
    tsdf_noise()
    sharpness()
