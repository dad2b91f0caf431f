"""What restricting the band's long segments to a grid costs in plan quality (docs/EVALUATION.md,
"The band"): for each band, the default strategy against uniform at the same count on every
suite scene at KFCR 90 and 95, pooled PSNR under the judge (and under the nearer-in-time rule),
with the keyframes per phase; then the median and worst scene per band.

Run: ``python tests/bench/band_split.py [SPREAD:FREE_SPREAD:GRID_SPREAD ...]`` (in mean gaps;
default ``5:5:0 5:1.25:0.25 5:1.25:0.4``: every pair scored, the default, a coarser grid), about
a minute a band. It sets the selector's module constants for the run (``GRID_SPREAD`` 0: a grid
of every frame). Prints figures, asserts nothing.
"""

from __future__ import annotations

import statistics
import sys

import akfs_log.selection.offline.selector as selector_module
from akfs_log.evaluation.metrics import SUITE_FRAMES, SUITE_SIZE, keyframe_phases, prediction_errors
from akfs_log.selection.budget import calibrate
from akfs_log.synthetic import SCENES, SUITE, render_frames


def main(splits: list[str]) -> None:
    gains: dict[tuple[str, int], list[tuple[str, float]]] = {}
    for scene in SUITE:
        rendered = list(
            render_frames(scene, frames=min(SUITE_FRAMES, SCENES[scene][1]), size=SUITE_SIZE)
        )
        frames, phases = [r.frame for r in rendered], [r.phase for r in rendered]
        for kfcr in (90, 95):
            count = round(len(frames) * (100 - kfcr) / 100)
            uniform = prediction_errors(
                frames, calibrate("uniform", frames, count).result.keyframe_indices
            )
            for split in splits:
                spread, free, grid = (float(x) for x in split.split(":"))
                selector_module.SPREAD, selector_module.FREE_SPREAD = spread, free
                selector_module.GRID_SPREAD = grid
                kept = calibrate("optimal", frames, count).result.keyframe_indices
                mine = prediction_errors(frames, kept)
                gain = mine["pooled_psnr"] - uniform["pooled_psnr"]
                nearer = mine["pooled_psnr_nearer"] - uniform["pooled_psnr_nearer"]
                gains.setdefault((split, kfcr), []).append((scene, gain))
                print(f"{scene}, KFCR {kfcr}, split {split}: {gain:+.2f} dB ({nearer:+.2f} dB "
                      f"nearer); {keyframe_phases(phases, kept)}", flush=True)  # fmt: skip
    for (split, kfcr), items in gains.items():
        worst = min(items, key=lambda item: item[1])
        median = statistics.median(g for _, g in items)
        print(f"split {split}, KFCR {kfcr}: median {median:+.2f} dB, "
              f"worst {worst[0]} {worst[1]:+.2f} dB")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:] or ["5:5:0", "5:1.25:0.25", "5:1.25:0.4"])
