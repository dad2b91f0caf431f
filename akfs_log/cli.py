"""The ``akfs-log`` command line. The only place that turns errors into exit codes.

Exit codes: 0 success, 1 processing failure, 2 bad usage or bad input.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from . import __version__
from .errors import AkfsError
from .selector import AdaptiveSelector, SelectionResult, SelectorConfig

console = Console(stderr=True)
out = Console()

_DEFAULTS = SelectorConfig()


def selector_options(command: Callable) -> Callable:
    """The selector parameters, shared by every command that selects."""
    options = [
        click.option("--alpha", type=float, default=_DEFAULTS.alpha, show_default=True,
                     help="Weight of the photometric (L1) error."),
        click.option("--beta", type=float, default=_DEFAULTS.beta, show_default=True,
                     help="Weight of the SSIM error."),
        click.option("--window", type=int, default=_DEFAULTS.window, show_default=True,
                     help="W: number of recent errors in the sliding window."),
        click.option("--k", "k", type=float, default=_DEFAULTS.k, show_default=True,
                     help="Sensitivity: theta = max(theta0, mean + k * std)."),
        click.option("--decay", type=float, default=_DEFAULTS.decay, show_default=True,
                     help="gamma: post-selection decay factor."),
        click.option("--decay-mode", type=click.Choice(["refractory", "paper"]),
                     default=_DEFAULTS.decay_mode, show_default=True,
                     help="'refractory' (authors' code) or 'paper' (Eq. 7 read literally)."),
        click.option("--theta0", type=float, default=_DEFAULTS.theta0, show_default=True,
                     help="Base threshold."),
        click.option("--theta-init", type=float, default=_DEFAULTS.theta_init, show_default=True,
                     help="Threshold at the start of the warm-up."),
        click.option("--scale", type=float, default=_DEFAULTS.scale, show_default=True,
                     help="Processing scale; 1.0 is exact, 0.5 runs the math at half size."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def config_from(kwargs: dict) -> SelectorConfig:
    """Pops the selector options out of a command's kwargs."""
    return SelectorConfig(**{name: kwargs.pop(name) for name in SelectorConfig.field_names()})


def handle_errors(command: Callable) -> Callable:
    """Turns akfs-log's typed errors into one red line and an exit code (no traceback)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except AkfsError as exc:
            console.print(f"[bold red]error:[/] {exc}", highlight=False)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]")
            sys.exit(130)

    return wrapper


def progress_bar(quiet: bool = False) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"), TextColumn("kf {task.fields[keyframes]}"),
        TimeRemainingColumn(), console=console, disable=quiet or not console.is_terminal,
    )


def print_summary(result: SelectionResult, seconds: float, title: str) -> None:
    table = Table(title=title, show_header=False)
    table.add_row("frames", str(result.frames))
    table.add_row("keyframes", str(result.keyframes))
    table.add_row("KFCR", f"{result.kfcr:.1f} %")
    table.add_row("wall time", f"{seconds:.2f} s ({result.frames / max(seconds, 1e-9):.1f} frames/s)")
    indices = result.keyframe_indices
    shown = ", ".join(map(str, indices[:30])) + (" …" if len(indices) > 30 else "")
    table.add_row("keyframe indices", shown)
    out.print(table)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="akfs-log")
def main() -> None:
    """Compress and explain RGB-D robot logs by adaptive keyframe selection."""


@main.command()
@selector_options
@click.option("--frames", type=click.IntRange(2, 10000), default=120, show_default=True,
              help="Number of synthetic frames to render.")
@click.option("--scene", default="walking", show_default=True, help="Synthetic scene to render.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def demo(frames: int, scene: str, quiet: bool, **kwargs) -> None:
    """Run the adaptive selector on a synthetic RGB-D sequence and print the selection."""
    from .synthetic import render_frames

    config = config_from(kwargs)
    selector = AdaptiveSelector(config)
    rendered = render_frames(scene, frames=frames, size=(320, 240), seed=0)
    selector.reset()
    decisions = []
    start = time.perf_counter()
    with progress_bar(quiet) as progress:
        task = progress.add_task(f"demo: {scene}", total=frames, rate="", keyframes=0)
        for i, item in enumerate(rendered, start=1):
            decision = selector.update(item.frame)
            decisions.append(decision)
            rate = f"{i / (time.perf_counter() - start):.1f} fr/s"
            progress.update(task, advance=1, rate=rate,
                            keyframes=sum(d.is_keyframe for d in decisions))
    print_summary(SelectionResult(decisions), time.perf_counter() - start,
                  f"akfs-log demo: synthetic scene '{scene}' (rendered on the fly)")
