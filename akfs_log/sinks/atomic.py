"""Atomic outputs: write to a temporary file beside the target, rename into place on success."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import ConfigError


def check_output(out: Path, inputs: list[Path], force: bool) -> None:
    """Refuses an output that is one of the inputs, or exists without ``force``."""
    out = Path(out)
    for inp in inputs:
        if out.exists() and Path(inp).exists() and out.resolve() == Path(inp).resolve():
            raise ConfigError(f"the output {out} is the input; choose another output path")
    if out.exists() and not force:
        raise ConfigError(f"{out} already exists; pass `force` to replace it")


@contextmanager
def atomic_file(out: Path) -> Iterator[Path]:
    """Yields a temporary path in ``out``'s folder; renamed to ``out`` if the block succeeds,
    removed if it raises (including KeyboardInterrupt)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(out: Path, force: bool = False) -> Iterator[Path]:
    """Yields a temporary folder beside ``out``; it replaces ``out`` if the block succeeds and is
    removed if it raises. An existing ``out`` needs ``force``."""
    import shutil

    out = Path(out)
    if out.exists() and not force:
        raise ConfigError(f"{out} already exists; pass `force` to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
