"""Native libraries (libpng inside OpenCV) print their own lines on file descriptor 2, beside
akfs-log's one-line error: route fd 2 through a pipe and drop those lines.

Everything else passes through as it arrives (a progress bar's partial lines included); only a
pending line that may still turn into ``libpng ...`` is held until its newline.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

NOISE = (b"libpng warning: ", b"libpng error: ")


def _keep(data: bytes, out: int, pending: bytes) -> bytes:
    """Writes the lines of ``pending + data`` that are not noise to ``out``; returns what must
    wait for more."""
    pending += data
    kept = []
    while (nl := pending.find(b"\n")) >= 0:
        line, pending = pending[: nl + 1], pending[nl + 1 :]
        if not line.startswith(NOISE):
            kept.append(line)
    if pending and not any(p.startswith(pending[: len(p)]) for p in NOISE):
        kept.append(pending)
        pending = b""
    if kept:
        os.write(out, b"".join(kept))
    return pending


@contextmanager
def without_native_noise() -> Iterator[None]:
    """While the block runs, fd 2 goes through a filter; a no-op where stderr has no fd (tests
    that capture it)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    read, write = os.pipe()
    os.dup2(write, fd)
    os.close(write)

    def pump() -> None:
        pending = b""
        while data := os.read(read, 65536):
            pending = _keep(data, saved, pending)
        if pending:
            os.write(saved, pending)
        os.close(read)

    thread = threading.Thread(target=pump, name="akfs-stderr", daemon=True)
    thread.start()
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, fd)  # the pipe's last writer is gone: the pump sees the end
        thread.join(timeout=5)
        os.close(saved)
