"""What the command line shows: one-line messages, the progress bar and tables on the terminal
(rich), a library message's `field` as the running command's flag. Used by :mod:`akfs_log.cli`
only; with it, the only module that imports click and rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import re
import sys

import click
from rich import box
from rich import progress as rp
from rich.console import Console
from rich.table import Table
from rich.text import Text

from .app.text import printable
from .progress import Progress

console, stdout = Console(stderr=True), Console(width=None if sys.stdout.isatty() else 1 << 12)


def user_text(message: str) -> str:
    """A library message with each `field` shown as the running command's flag for it."""
    ctx = click.get_current_context(silent=True)
    table = {p.name: p.opts[0] for p in (ctx.command.params if ctx else []) if p.opts}
    return re.sub(r"`(\w+)`", lambda m: table.get(m.group(1), m.group(0)), message)


def line(head: str, style: str, text: str = "") -> None:
    text = printable(text)  # a topic name's escape codes or newlines: shown, not obeyed
    console.print(Text.assemble((head, style), text), soft_wrap=True, highlight=False)


class Bar(rp.Progress, Progress):
    """The library's progress as a rich bar on stderr (none when quiet or not a terminal)."""

    def __init__(self, quiet: bool) -> None:
        columns = [rp.TextColumn("[bold]{task.description}"), rp.BarColumn()]
        columns += [rp.MofNCompleteColumn(), rp.TextColumn("kf {task.fields[kf]}")]
        columns += [rp.TimeElapsedColumn(), rp.TimeRemainingColumn()]
        super().__init__(*columns, console=console, disable=quiet or not console.is_terminal)
        self.task, self.kf = self.add_task("", total=None, kf=0), 0

    def begin(self, label: str, total: int | None = None) -> None:
        self.kf = 0
        self.reset(self.task, total=total, description=label, kf=0)

    def step(self, steps: int = 1, *, keyframe: bool = False, label: str | None = None) -> None:
        self.kf += keyframe
        self.update(self.task, advance=steps, kf=self.kf, description=label)


def log_line(kind: str, text: str) -> None:
    line(f"{kind}: ", "yellow" if kind == "warning" else "cyan", text)


def say(text: str) -> None:
    stdout.print(printable(text), highlight=False, soft_wrap=True)


def table(title: str, rows: list[tuple], header: tuple[str, ...] | None = None) -> None:
    plain = not stdout.is_terminal  # a pipe or a file: plain text, nothing cut or wrapped
    t = Table(*(header or ("", "")), title=None if plain else title, box=None if plain else
              box.SQUARE, show_header=header is not None)  # fmt: skip
    for row in rows:
        t.add_row(
            *[
                Text(f"{v:.4g}" if isinstance(v, float) else user_text(printable(str(v))))
                for v in row
            ]
        )
    if not plain:
        stdout.print(t)
        return
    with stdout.capture() as captured:  # columns aligned, but no line padded past its text
        stdout.print(title, t, sep="\n")
    sys.stdout.write("".join(ln.rstrip() + "\n" for ln in captured.get().splitlines()))
