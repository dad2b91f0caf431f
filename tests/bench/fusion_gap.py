"""Views against fusion: the default strategy with its longest gap bounded (``max_gap_s``)
against uniform at exactly equal counts on the suite's scenes, at KFCR 80, 90 and 95, each row
with the pooled dropped-frame PSNR (eval's judge) and the TSDF F-score at 2 cm (Open3D; needs the
`eval` extra and libusb-1.0). ``max_gap_s`` is given in mean gaps of each budget (1.5: at most one
and a half times the gap of evenly spread keyframes), so one setting reads across budgets.
Prints a Markdown table; asserts nothing.

Run: ``python tests/bench/fusion_gap.py [--spreads 1.5,2] [--kfcr 80,90,95] [SCENE ...]``.
"""

from __future__ import annotations

import argparse


def main() -> None:
    from akfs_log.evaluation.metrics import suite_sequences
    from akfs_log.selection.budget import calibrate
    from akfs_log.selection.registry import StrategySpec

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spreads", default="1.25,1.5,2")
    parser.add_argument("--kfcr", default="80,90,95")
    parser.add_argument("scenes", nargs="*")
    args = parser.parse_args()
    spreads = [float(s) for s in args.spreads.split(",")]
    kfcrs = [float(k) for k in args.kfcr.split(",")]
    head = ["scene", "KFCR", "K", "uniform"] + ["default"] + [f"max gap {s:g} x" for s in spreads]
    print("(pooled PSNR dB / TSDF F-score)")
    print("| " + " | ".join(head) + " |")
    print("|" + " --- |" * len(head))
    for seq in suite_sequences(scenes=args.scenes or None):
        frames = seq.frames
        span = (frames[-1].timestamp_ns - frames[0].timestamp_ns) / 1e9
        for kfcr in kfcrs:
            count = StrategySpec(target_kfcr=kfcr).target(len(frames))  # as eval counts it
            mean_gap_s = span / count
            runs = [("uniform", {}), ("optimal", {})]
            runs += [("optimal", {"max_gap_s": s * mean_gap_s}) for s in spreads]
            cells = []
            for name, params in runs:
                calibrated = calibrate(name, frames, count, params=params)
                if calibrated.result.keyframes != count:
                    raise SystemExit(f"{seq.name}: {name} {params} missed the count {count}")
                row = seq.evaluate(calibrated)
                cells.append(f"{row['pooled_psnr']:.2f} / {row['tsdf_fscore']:.4f}")
            print(f"| {seq.name} | {kfcr:g} | {count} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
