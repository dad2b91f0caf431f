"""What estimated poses cost the selection: each suite scene selected by the default strategy
at KFCR 90 and 95 with the renderer's true poses and with RGB-D odometry's estimate, both
selections judged with the true poses (pooled dropped-frame PSNR, each pixel from the better
neighbouring keyframe). Figures for docs/EVALUATION.md, "Estimated poses"; prints, asserts
nothing.

Run: ``python tests/bench/odometry_psnr.py [SCENE ...]`` (needs ``akfs-log[odometry]``), about
five minutes for the ten scenes on two cores.
"""

from __future__ import annotations

import sys

from odometry_rpe import tracked_suite  # (this folder: the same scenes, tracked the same way)


def keyframes_of(frames, kfcr: float) -> list[int]:
    from akfs_log.app.select import build_selector
    from akfs_log.selection.registry import StrategySpec

    selector, _ = build_selector(StrategySpec(target_kfcr=kfcr), lambda: frames)
    return [d.frame_index for _, d in selector.decisions(frames) if d.is_keyframe]


def main(names: list[str]) -> None:
    from akfs_log.evaluation.metrics import prediction_errors

    print("| scene | KFCR | true poses (dB) | estimated poses (dB) | loss (dB) |")
    print("| --- | --- | --- | --- | --- |")
    for name, truth, estimated, _ in tracked_suite(names):
        for kfcr in (90.0, 95.0):
            judged = []
            for frames in (truth, estimated):
                kept = keyframes_of(frames, kfcr)
                judged.append(prediction_errors(truth, kept)["pooled_psnr"])
            print(
                f"| {name} | {kfcr:g} | {judged[0]:.2f} | {judged[1]:.2f} | "
                f"{judged[0] - judged[1]:+.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main(sys.argv[1:])
