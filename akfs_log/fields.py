"""Spec fields that document themselves: the help text a field carries is what the command line
shows for its option, so each default and its meaning are written once, beside each other.

May import akfs_log.errors only: every layer above may import it (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import field
from typing import Any


def option(default: Any, help: str, **extra: Any) -> Any:
    """A dataclass field with ``default`` and ``metadata`` = ``{"help": help, **extra}``.

    Extra keys the CLI reads: ``choices``, ``required``, ``flag_value``, ``metavar`` and
    ``flag``; the option's flag is ``flag`` if given, else the field's name (``--field-name``).
    """
    return field(default=default, metadata={"help": help, **extra})
