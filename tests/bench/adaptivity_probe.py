"""Issue 24's probe: what the default strategy's plans would gain from (a) a wider band (SPREAD
times the mean gap: 1.25 today, 5, 10) and (b) the objective's per-pixel rule "the better of the
two keyframes" (per-pixel min) instead of "the nearer in time where it sees"; judged by eval's
pooled dropped-frame PSNR (nearer rule) and by a per-pixel-best judge, against evenly spaced
keyframes at the same count, with the keyframes' phases.

Run: ``python tests/bench/adaptivity_probe.py [SCENE]`` (~30 s for stop-and-go). Prints figures;
asserts nothing. It swaps the band-sum kernel for a plain per-pixel-min one (an experiment, not the
product's code path).
"""

import math
import sys

import numpy as np
from numba import njit, prange

import akfs_log.selection.offline.table as table_module
from akfs_log.evaluation.metrics import prediction_errors
from akfs_log.selection.metrics import to_gray
from akfs_log.selection.offline.programme import plan
from akfs_log.selection.warp import Warper
from akfs_log.synthetic import render_frames


@njit(cache=False, nogil=True, parallel=True)
def accumulate_min(i, before, nb, after, na, gap, uncovered, seg, tail, head):
    p = before.shape[1]
    for t in prange(nb):
        g = t + 1
        a = i - g
        bm = before[g - 1]
        s = 0.0
        for k in range(p):
            x = bm[k]
            s += x if x >= 0.0 else uncovered
        tail[a, g] = s / p
        for h in range(1, min(na, gap - g) + 1):
            am = after[h - 1]
            tot = 0.0
            for k in range(p):
                x = bm[k]
                y = am[k]
                x = x if x >= 0.0 else uncovered
                y = y if y >= 0.0 else uncovered
                tot += x if x < y else y
            seg[a, g + h] += tot / p
    for h in range(1, na + 1):
        if i + h <= gap:
            am = after[h - 1]
            s = 0.0
            for k in range(p):
                y = am[k]
                s += y if y >= 0.0 else uncovered
            head[i + h] += s / p


def best_judge(frames, keyframes, grays):
    """Pooled PSNR, each pixel from the better (lower error) of the two neighbours seeing it."""
    kf = sorted(keyframes)
    kfs = set(kf)
    a, b = Warper(), Warper()
    sq = 0.0
    n = 0
    for i, f in enumerate(frames):
        if i in kfs:
            continue
        src = ([max(k for k in kf if k < i)] if any(k < i for k in kf) else []) + (
            [min(k for k in kf if k > i)] if any(k > i for k in kf) else []
        )
        src.sort(key=lambda k: (abs(k - i), k))
        best = np.full(grays[i].shape, np.inf)
        for w, k in zip((a, b), src, strict=False):
            key = frames[k]
            w.warp(
                grays[k], np.ascontiguousarray(key.depth), key.camera, key.pose, f.camera, f.pose
            )
            e = np.where(w.mask, (w.warped - grays[i]) ** 2, np.inf)
            best = np.minimum(best, e)
        fill = (grays[src[0]] - grays[i]) ** 2
        best = np.where(np.isfinite(best), best, fill)
        sq += float(best.sum())
        n += best.size
    return 10 * math.log10(1 / (sq / n))


scene = sys.argv[1] if len(sys.argv) > 1 else "stop-and-go"
R = list(render_frames(scene, frames=150, size=(256, 192)))
frames = [r.frame for r in R]
phases = [r.phase for r in R]
N = len(frames)
grays = [to_gray(f.rgb) for f in frames]
orig = table_module._accumulate
for rule in ("nearer", "min"):
    table_module._accumulate = orig if rule == "nearer" else accumulate_min
    for K in (15, 8):
        uni = [round(i * N / K) for i in range(K)]
        pu, bu = prediction_errors(frames, uni)["pooled_psnr"], best_judge(frames, uni, grays)
        for spread in (1.25, 5.0, 10.0):
            gap = min(N - 1, max(2, int(np.ceil(spread * N / K))))
            table = table_module.CostTable(frames, gap, 64, 0.7, 0.3, 0.25)
            p = plan(table, K, 0.15, gap=gap)
            kf = list(p.keyframes)
            po, bo = prediction_errors(frames, kf)["pooled_psnr"], best_judge(frames, kf, grays)
            ph = {}
            for k in kf:
                ph[phases[k]] = ph.get(phases[k], 0) + 1
            print(
                f"{scene} rule {rule} K={K} spread {spread}: eval {po - pu:+.2f} dB, "
                f"best-judge {bo - bu:+.2f} dB; phases {ph}",
                flush=True,
            )
