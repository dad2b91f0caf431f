"""The one progress interface of long library calls; the CLI renders it (a rich bar).

A call reports ``begin(label, total)`` once, then ``step(...)`` per unit of work (a frame, a
log, a strategy). The default reports nothing.

May import akfs_log.errors only: every layer above may import it (docs/ARCHITECTURE.md).
"""

from __future__ import annotations


class Progress:
    """Does nothing; subclass it to show progress."""

    def begin(self, label: str, total: int | None = None) -> None:
        """A new task of ``total`` steps (None: unknown) begins."""

    def step(self, steps: int = 1, *, keyframe: bool = False, label: str | None = None) -> None:
        """``steps`` more are done; ``keyframe``: the step kept a keyframe; ``label`` replaces
        the task's label."""


NO_PROGRESS = Progress()
