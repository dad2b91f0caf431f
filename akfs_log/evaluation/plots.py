"""The evaluation's plots (matplotlib, imported lazily): rate-distortion curves of the headline
metrics per sequence and the adaptive threshold's trace.

Drawing only: what the plots show is decided in report.py. Not mutation-tested (docs/TESTING.md):
a colour, a size or a label changed is not a bug a test should pin; the files are checked to be
written and the figures are looked at.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..selection.registry import DEFAULT_STRATEGY
from .report import BASELINE, HEADLINE, finite


def plot(rows: list[dict], traces: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = [p for p in [_suite(plt, rows, out)] if p is not None]
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    for metric, (label, _) in HEADLINE.items():
        # a panel for each sequence the metric applies to (dynamic ones only for what moves)
        sequences = list(dict.fromkeys(r["sequence"] for r in rows if finite(r.get(metric))))
        if not sequences:
            continue
        cols = min(4, len(sequences))
        grid_rows = math.ceil(len(sequences) / cols)
        fig, axes = plt.subplots(
            grid_rows, cols, figsize=(3.2 * cols, 2.6 * grid_rows), squeeze=False
        )
        for ax, seq in zip(axes.flat, sequences, strict=False):
            for strategy in strategies:
                points = sorted(
                    (r["kfcr"], r[metric])
                    for r in rows
                    if r["sequence"] == seq and r["strategy"] == strategy
                    and r["reachable"] and finite(r.get(metric))
                )  # fmt: skip
                if points:
                    ax.plot(*zip(*points, strict=True), marker="o", ms=3, lw=1, label=strategy)
            ax.set_title(seq, fontsize=9)
            ax.set_xlabel("KFCR (%)", fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(sequences) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=6)  # every panel has lines: its sequence has figures
        fig.suptitle(label, fontsize=10)
        fig.tight_layout()
        path = out / f"rd_{metric}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    for name, trace in traces.items():
        fig, ax = plt.subplots(figsize=(7, 2.6))
        idx = [t[0] for t in trace]
        ax.plot(idx, [t[1] for t in trace], label="error e_t", lw=1)
        ax.plot(idx, [t[2] for t in trace], label="threshold θ", lw=1)
        kf = [t[0] for t in trace if t[3]]
        ax.vlines(kf, 0, 0.02, colors="k", lw=1, label="keyframes")
        ax.set_xlabel("frame")
        ax.set_title(f"{name}: adaptive at the first budget", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"trace_{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    return files


def _suite(plt, rows: list[dict], out: Path) -> Path | None:
    """The default against every n-th frame over the whole run: each sequence's pooled
    dropped-frame PSNR at each budget (thin), and their mean over the sequences (thick); None
    where the run has not both."""
    shown = (DEFAULT_STRATEGY, BASELINE)
    sequences = list(dict.fromkeys(r["sequence"] for r in rows))
    by = {(r["strategy"], r["sequence"], r["budget"]): r for r in rows
          if r["reachable"] and finite(r.get("pooled_psnr"))}  # fmt: skip
    budgets = [b for b in dict.fromkeys(r["budget"] for r in rows)
               if all((s, q, b) in by for s in shown for q in sequences)]  # fmt: skip
    if not sequences or len(budgets) < 2:
        return None
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    for strategy, colour in zip(shown, ("tab:blue", "tab:red"), strict=True):
        label = (
            f"{strategy} (the default)"
            if strategy == DEFAULT_STRATEGY
            else f"{strategy} (every n-th frame)"
        )
        for seq in sequences:
            points = [(by[strategy, seq, b]["kfcr"], by[strategy, seq, b]["pooled_psnr"])
                      for b in budgets]  # fmt: skip
            ax.plot(*zip(*points, strict=True), color=colour, lw=0.6, alpha=0.3)
        mean = [
            (sum(by[strategy, q, b]["kfcr"] for q in sequences) / len(sequences),
             sum(by[strategy, q, b]["pooled_psnr"] for q in sequences) / len(sequences))
            for b in budgets
        ]  # fmt: skip
        ax.plot(*zip(*mean, strict=True), color=colour, lw=2.2, marker="o", ms=4, label=label)
    ax.set_xlabel("KFCR (% of frames dropped)", fontsize=8)
    ax.set_ylabel("pooled dropped-frame PSNR (dB)", fontsize=8)
    ax.set_title(f"{len(sequences)} sequences (thin), their mean (thick)", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "suite_pooled_psnr.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
