"""Writes an evaluation's results: results.csv, results.json and a Markdown report with the
tables and the win counts (the plots: plots.py).

May import synthetic, selection, converters and the frame model; matplotlib and open3d lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import TypeGuard

import numpy as np

from .metrics import COLUMNS

# metric -> True when higher is better
BETTER_HIGH = {
    "dropped_l1": False,
    "dropped_psnr": True,
    "uncovered": False,
    "accuracy": False,
    "completeness": False,
    "chamfer": False,
    "normal_consistency": True,
    "coverage": True,
    "dynamic_coverage": True,
    "dynamic_gap": False,
    "dynamic_psnr": True,
}


def _fmt(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.4g}"
    return str(value)


def write_tables(rows: list[dict], out: Path) -> None:
    """results.csv (the columns of :data:`COLUMNS`) and results.json (every field, strict JSON:
    a NaN or infinite figure is ``null``, which jq, JavaScript and pandas all read) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    text = json.dumps(_strict(rows), indent=2, allow_nan=False)
    (out / "results.json").write_text(text + "\n")


def _strict(value: object) -> object:
    """``value`` as strict JSON holds it: numpy scalars as numbers, non-finite floats as None."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# the report's columns (the CSV has all)
TABLE = ("strategy", "keyframes", "kfcr", "pooled_psnr", "pooled_psnr_nearer",
         "dropped_l1_full", "uncovered", "tsdf_fscore", "tsdf_chamfer", "tsdf_fscore_all",
         "dropped_psnr", "chamfer", "coverage", "dynamic_coverage", "dynamic_gap", "dynamic_psnr",
         "keyframe_phases",
         "worst_frame_cost", "uniform_keyframes_at_worst", "ms_per_frame")  # fmt: skip
# what the win counts and the rate-distortion plots show: metric -> (label, higher is better)
HEADLINE = {
    "pooled_psnr": ("pooled dropped-frame PSNR (dB)", True),
    "pooled_psnr_nearer": ("the same, each pixel from the nearer keyframe in time", True),
    "tsdf_fscore": ("TSDF F-score at 2 cm", True),
    "dropped_l1_full": ("dropped-frame L1, uncovered counted", False),
    "uncovered": ("uncovered fraction", False),
    "dynamic_coverage": ("dynamic coverage", True),
    "dynamic_gap": ("time to a keyframe showing what moves (s)", False),
    "dynamic_psnr": ("moving objects' PSNR, one keyframe a region (dB)", True),
}
BASELINE = "uniform"
TIE = 1e-9


def finite(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and math.isfinite(value)


def beats(mine: float, theirs: float, high: bool) -> bool:
    """Whether ``mine`` is better than ``theirs`` by more than a tie (higher or lower is
    better)."""
    return (mine - theirs > TIE) if high else (theirs - mine > TIE)


def wins(rows: list[dict], metric: str, high: bool) -> dict[tuple[str, str], tuple[int, int]]:
    """(budget, strategy) -> (sequences where it beats uniform on ``metric``, sequences compared).
    A sequence counts where both reached the budget and both values are finite; a tie is no
    win."""
    base = {(r["sequence"], r["budget"]): r for r in rows if r["strategy"] == BASELINE}
    out: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in rows:
        b = base.get((r["sequence"], r["budget"]))
        if r["strategy"] == BASELINE or b is None or not (r["reachable"] and b["reachable"]):
            continue
        mine, theirs = r.get(metric), b.get(metric)
        if not finite(mine) or not finite(theirs):
            continue
        count = out[(r["budget"], r["strategy"])]
        count[1] += 1
        count[0] += beats(mine, theirs, high)
    return {k: (v[0], v[1]) for k, v in out.items()}


def _row(values) -> str:
    return "| " + " | ".join(values) + " |"


def markdown(
    rows: list[dict],
    plots: list[Path],
    report: Path,
    command: str,
    target: str,
    default: str | None = None,
) -> str:
    rel = lambda p: Path(os.path.relpath(p, report.parent)).as_posix()  # noqa: E731
    budgets = list(dict.fromkeys(r["budget"] for r in rows))
    strategies = [s for s in dict.fromkeys(r["strategy"] for r in rows) if s != BASELINE]
    sequences = list(dict.fromkeys(r["sequence"] for r in rows))
    lines = [
        "# Results",
        "",
        f"Generated by `{command}` (budgets: {target}). Do not edit: re-run the command. "
        f"Commentary: {_commentary(rel)}. Every strategy "
        "is matched to each budget's keyframe count; a row more than one keyframe away is "
        "*unreachable* (its count is shown) and left out of the win counts.",
        "",
    ]
    if any(r["strategy"] == BASELINE for r in rows):
        lines += [f"## Wins against `{BASELINE}`", ""]
        lines += ["Sequences where each strategy beats every-n-th-frame selection at the same "
                  "keyframe count (wins / sequences compared; a tie is no win):", ""]  # fmt: skip
        header = ["metric", "budget", *[f"`{s}`" for s in strategies]]
        lines += [_row(header), "|" + "---|" * len(header)]
        for metric, (label, high) in HEADLINE.items():
            counts = wins(rows, metric, high)
            for budget in budgets:
                cells = [f"{counts[(budget, s)][0]}/{counts[(budget, s)][1]}"
                         if (budget, s) in counts else "–" for s in strategies]  # fmt: skip
                lines.append(_row([label, budget, *cells]))
        lines.append("")
        if default is not None and default in strategies:
            lines += _losses(rows, default)
    for seq in sequences:
        lines += [f"## {seq}", ""]
        for budget in budgets:
            items = [r for r in rows if r["sequence"] == seq and r["budget"] == budget]
            if not items:
                continue
            lines += [f"{budget} ({items[0]['target']} keyframes of {items[0]['frames']}):", ""]
            lines += [_row(TABLE), "|" + "---|" * len(TABLE)]
            for r in items:
                cells = [_fmt(r.get(c)) for c in TABLE]
                if not r["reachable"]:
                    cells[1] = f"{r['keyframes']} (unreachable)"
                lines.append(_row(cells))
            lines.append("")
    lines += ["## Plots", ""]
    lines += [f"![{p.stem}]({rel(p)})" for p in plots]
    return "\n".join(lines) + "\n"


def _losses(rows: list[dict], default: str) -> list[str]:
    """Every sequence and budget where ``default`` does not beat uniform, and by how much."""
    base = {(r["sequence"], r["budget"]): r for r in rows if r["strategy"] == BASELINE}
    head = [f"Where `{default}` (the default) does not beat `{BASELINE}`:", ""]
    lines = list(head)
    for metric, (label, high) in HEADLINE.items():
        for r in rows:
            b = base.get((r["sequence"], r["budget"]))
            if r["strategy"] != default or b is None:
                continue
            mine, theirs = r.get(metric), b.get(metric)
            if not finite(mine) or not finite(theirs):
                continue
            better = beats(mine, theirs, high)
            if not better or not r["reachable"]:
                why = "" if r["reachable"] else f" (unreachable: {r['keyframes']} keyframes)"
                lines.append(f"- {r['sequence']}, {r['budget']}, {label}: {_fmt(mine)} vs "
                             f"{_fmt(theirs)} ({_fmt(mine - theirs)}){why}")  # fmt: skip
    if lines == head:
        lines.append("- nowhere")
    return [*lines, ""]


def _commentary(rel: Callable[[Path], str]) -> str:
    """A link to docs/EVALUATION.md (``rel``: a path as the report links it) where akfs-log runs
    from a checkout, else where to find it."""
    docs = Path(__file__).resolve().parents[2] / "docs" / "EVALUATION.md"
    if docs.is_file():
        return f"[EVALUATION.md]({rel(docs)})"
    return "docs/EVALUATION.md in the akfs-log repository"
