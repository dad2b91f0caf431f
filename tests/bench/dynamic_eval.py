"""What the changed-region rule does to the selection: the default strategy with its ``change``
bound swept (inf: each pixel from the better of two keyframes, the mosaic rule before) against
uniform at exactly equal counts on the suite's scenes, at KFCR 80, 90, 95 and 98. Each row is
judged by the judge of its own bound (the changed region from one keyframe as a whole) and by the
mosaic judge, with what eval counts of what moves (``dynamic_coverage``, ``dynamic_gap``,
``dynamic_psnr``) and where the keyframes land per phase. No TSDF (eval has it). Prints a
table; asserts nothing.

Run: ``python tests/bench/dynamic_eval.py [--frames 150] [--variants inf:0,0.1:0.02] [SCENE ...]``
(each variant ``change:hold``); about 40 s a scene and budget for five variants on two cores.
"""

from __future__ import annotations

import argparse
import math


def main() -> None:
    from akfs_log.evaluation.metrics import (
        ChangedRegions,
        dynamic_coverage,
        dynamic_gap,
        keyframe_phases,
        prediction_errors,
    )
    from akfs_log.selection.budget import calibrate
    from akfs_log.selection.metrics import to_gray
    from akfs_log.synthetic import SCENES, SUITE, render_frames

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--variants", default="inf:0,0.1:0,0.1:0.01,0.1:0.03")
    parser.add_argument("--kfcr", default="80,90,95,98")
    parser.add_argument("scenes", nargs="*")
    args = parser.parse_args()
    variants = [tuple(float(x) for x in v.split(":")) for v in args.variants.split(",")]
    changes = sorted({c for c, _ in variants} | {math.inf})
    kfcrs = [float(k) for k in args.kfcr.split(",")]
    print("| scene | KFCR | K | strategy | change:hold | PSNR own judge | PSNR mosaic judge | "
          "dyn cov | dyn gap s | dyn PSNR | phases |")  # fmt: skip
    print("|" + " --- |" * 11)
    for name in args.scenes or SUITE:
        frames_n = min(args.frames, SCENES[name][1])
        rendered = list(render_frames(name, frames=frames_n, size=(256, 192)))
        frames = [r.frame for r in rendered]
        moving = [r.moving_mask for r in rendered]
        dynamic = [bool(m.any()) for m in moving]
        phases = [r.phase for r in rendered]
        grays = [to_gray(f.rgb) for f in frames]
        judges = {c: ChangedRegions(frames, 64, c) for c in changes}
        for kfcr in kfcrs:
            count = max(2, round(len(frames) * (100 - kfcr) / 100))
            runs = [("uniform", (math.inf, 0.0))] + [("optimal", v) for v in variants]
            for strategy, (change, hold) in runs:
                params = {"change": change, "hold": hold} if strategy == "optimal" else {}
                kept = calibrate(strategy, frames, count, params=params).result.keyframe_indices
                if len(kept) != count:
                    raise SystemExit(f"{name}: {strategy} kept {len(kept)}, not {count}")
                own_changes = changes if strategy == "uniform" else [change]
                for judge in own_changes:
                    label = f"{judge:g}" if strategy == "uniform" else f"{change:g}:{hold:g}"
                    e = prediction_errors(frames, kept, grays, moving, judges[judge])
                    mosaic = prediction_errors(frames, kept, grays, None, judges[math.inf])
                    print(
                        f"| {name} | {kfcr:g} | {count} | {strategy} | {label} | "
                        f"{e['pooled_psnr']:.2f} | {mosaic['pooled_psnr']:.2f} | "
                        f"{dynamic_coverage(frames, kept, dynamic):.3f} | "
                        f"{dynamic_gap(frames, kept, dynamic):.3f} | {e['dynamic_psnr']:.2f} | "
                        f"{keyframe_phases(phases, kept)} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
