"""``akfs-log eval``: strategies side by side at equal budgets, written as tables, plots and a
Markdown report (docs/EVALUATION.md).

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..converters import SourceOptions, open_source
from ..errors import ConfigError
from ..evaluation.metrics import Sequence3D, evaluate_all, suite_sequences
from ..progress import NO_PROGRESS, Progress
from ..selection.registry import DEFAULT_STRATEGY, StrategySpec, strategy
from ..sinks.atomic import atomic_file, check_folder, check_paths, staged_files
from .specs import EvalOptions

SHOWN = ("sequence", "budget", "strategy", "keyframes", "pooled_psnr", "uncovered", "tsdf_fscore",
         "dynamic_coverage", "dynamic_gap", "ms_per_frame")  # fmt: skip  # the columns eval prints


@dataclass(frozen=True)
class EvalReport:
    rows: list[dict]
    plots: list[Path]
    report: Path
    budget: str  # in words
    notes: tuple[str, ...] = ()  # what a user should know of the figures (said after them)


def budget_text(budget: StrategySpec, kfcrs: Sequence[float] = ()) -> str:
    if kfcrs:
        return "KFCR " + ", ".join(f"{k:g}" for k in kfcrs) + " %"
    if budget.target_kfcr is not None:
        return f"KFCR {budget.target_kfcr:g} %"
    if budget.keyframes is not None:
        return f"{budget.keyframes} keyframes"
    return "each strategy's defaults"


def evaluate(
    inputs: Sequence[Path],
    options: EvalOptions,
    budget: StrategySpec | None = None,
    source: SourceOptions | None = None,
    command: str = "akfs-log eval",
    progress: Progress = NO_PROGRESS,
) -> EvalReport:
    """Evaluates ``options.strategies`` on ``inputs`` (and the suite) at ``budget``'s keyframe
    count (and paper parameters) and writes results.csv, results.json, plots and the report
    (default OUT/RESULTS.md). ``command`` is quoted in the report as the way to regenerate it."""
    from ..evaluation.plots import plot
    from ..evaluation.report import markdown, write_tables

    if not inputs and not options.suite:
        raise ConfigError("give INPUT logs or `suite` synthetic")
    if options.out is None:
        raise ConfigError("`out` is required")
    for name in options.names:
        strategy(name)
    if options.scene_names:
        from ..synthetic.scenes import SUITE

        unknown = [n for n in options.scene_names if n not in SUITE]
        if unknown:
            raise ConfigError(
                f"unknown scene {unknown[0]!r} in `scenes`; choose from {', '.join(SUITE)}"
            )
    seen: dict[Path, Path] = {}
    for path in map(Path, inputs):  # one log twice: two rows of one name, said as neither
        real = path.resolve()
        if real in seen:
            raise ConfigError(f"{path}: given twice (also as {seen[real]}); give each INPUT once")
        seen[real] = path
    outputs = {"`out`": options.out, "`report`": options.report}
    check_paths(outputs, inputs, replaceable=outputs)
    budget = budget or StrategySpec()
    source = source or SourceOptions()

    def sequences() -> Iterator[Sequence3D]:
        for path in inputs:
            yield Sequence3D(Path(path).name, list(open_source(path, source)), None, options.voxel)
        if options.suite:
            yield from suite_sequences(
                options.suite_frames, voxel=options.voxel, scenes=options.scene_names
            )

    budgets = [
        dataclasses.replace(budget, target_kfcr=k, keyframes=None) for k in options.budgets
    ] or [budget]
    rows, traces = evaluate_all(sequences(), options.names, budgets, progress)
    out_dir = options.out
    report = options.report or out_dir / "RESULTS.md"
    text = budget_text(budget, options.budgets)
    check_folder("`out`", out_dir, options.force)
    with staged_files(out_dir) as staging:  # all files appear together, or none
        write_tables(rows, staging)
        plots = [out_dir / p.name for p in plot(rows, traces, staging)]
        for old in out_dir.glob("rd_*.png"):  # an earlier run's plots of other metrics
            if old not in plots:
                old.unlink()
        with atomic_file(report) as tmp_report:
            tmp_report.write_text(markdown(rows, plots, report, command, text, DEFAULT_STRATEGY))
    notes: tuple[str, ...] = ()
    if inputs:
        names = ", ".join(Path(p).name for p in inputs)
        notes = (
            f"dynamic_coverage, dynamic_gap and dynamic_psnr need a synthetic scene (its masks of "
            f"what moves): left empty for {names}",
        )
    return EvalReport(rows, plots, report, text, notes)
