"""What a cheaper analysis would cost the selection (issue 39's plan change): the default strategy
at analysis widths 64 (the default), 48 and 32 px against uniform, at exactly equal counts (KFCR
90 and 95) on the suite's scenes, each judged by the pooled dropped-frame PSNR (each pixel from
the better neighbouring keyframe) and the mean |error| over every pixel. ``bench_analysis_cpu.py``
gives what each width costs a frame. (With a budget the band is 5 x the mean gap whatever
``max_gap_frames`` says, so the band is not varied here.) Prints a table; asserts nothing.

Run: ``python tests/bench/analysis_width_eval.py [--frames 150] [SCENE ...]``, about two minutes
for the ten scenes on two cores.
"""

from __future__ import annotations

import argparse

WIDTHS = (64, 48, 32)


def main() -> None:
    from akfs_log.evaluation.metrics import prediction_errors, suite_sequences
    from akfs_log.selection.budget import calibrate
    from akfs_log.selection.metrics import to_gray

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("scenes", nargs="*")
    args = parser.parse_args()
    print("(pooled PSNR dB / mean |error| of every pixel)")
    print("| scene | KFCR | keyframes | uniform | " + " | ".join(f"optimal w{w}" for w in WIDTHS)
          + " |")  # fmt: skip
    print("| --- " * (4 + len(WIDTHS)) + "|")
    for seq in suite_sequences(frames=args.frames, scenes=args.scenes or None):
        grays = [to_gray(f.rgb) for f in seq.frames]
        for kfcr in (90, 95):
            count = max(2, round(len(seq.frames) * (100 - kfcr) / 100))
            cells = []
            runs = [("uniform", {})] + [("optimal", {"width": w}) for w in WIDTHS]
            for name, params in runs:
                kept = calibrate(name, seq.frames, count, params=params).result.keyframe_indices
                if len(kept) != count:
                    raise SystemExit(f"{seq.name}: {name} {params} kept {len(kept)}, not {count}")
                e = prediction_errors(seq.frames, kept, grays)
                cells.append(f"{e['pooled_psnr']:.2f} / {e['dropped_l1_full']:.4f}")
            print(f"| {seq.name} | {kfcr} | {count} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
