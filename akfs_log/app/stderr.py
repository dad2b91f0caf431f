"""Native libraries (libpng and libjpeg inside OpenCV, Rerun's Rust log) print their own lines
on file descriptor 2, beside akfs-log's one-line error: route fd 2 through a pipe and filter
those lines.

libpng's lines go: akfs-log reports an image it cannot decode itself, with the file or topic and
log time. So do the Rerun SDK's log lines (``<time>Z ERROR re_...: ...``: its file writer on a
full disk, whose failure akfs-log reports in its own words), unless ``RUST_LOG`` asks for them.
libjpeg's warnings (an image that decodes, but is damaged) become one ``warning:`` line for the
whole run, whatever the count. Everything else passes through as it arrives (a progress bar's
partial lines included); only a pending line that may still turn into one of those is held
until its newline.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import os
import re
import select
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from ..signals import held_signals, stderr_at

DROPPED = (b"libpng warning: ", b"libpng error: ")
# libjpeg(-turbo)'s warnings (jerror.h, JWRN_*): the image was decoded, with damage
JPEG_WARNINGS = (
    b"Corrupt JPEG data",
    b"Premature end of JPEG file",
    b"Invalid SOS parameters for sequential JPEG",
    b"Inconsistent progression sequence",
    b"Unknown Adobe color transform code",
    b"Warning: unknown JFIF revision number",
    b"Application transferred too many scanlines",
)
_HELD = DROPPED + JPEG_WARNINGS
# a line of Rerun's Rust log, once its colours are taken out: time stamp, level, a re_ module
_RERUN_LOG = re.compile(rb"\d{4}-\d\d-\d\dT[0-9:.]+Z\s+(ERROR|WARN|INFO|DEBUG|TRACE)\s+re_")
_COLOURS = re.compile(rb"\x1b\[[0-9;]*m")


class _Filter:
    """The lines written to fd 2, filtered (see the module's docstring)."""

    def __init__(self, out: int, rerun_log: bool = False) -> None:
        self.out = out
        self.pending = b""
        self.jpeg_warned = False
        self.rerun_log = rerun_log  # Rerun's log lines pass (the user set RUST_LOG)

    def feed(self, data: bytes) -> None:
        """Writes the lines of what is pending and ``data`` that pass; keeps what must wait."""
        pending = self.pending + data
        kept = []
        while (nl := pending.find(b"\n")) >= 0:
            line, pending = pending[: nl + 1], pending[nl + 1 :]
            kept.extend(self._passed(line))
        if pending and not any(p.startswith(pending[: len(p)]) for p in _HELD):
            kept.append(pending)
            pending = b""
        self.pending = pending
        if kept:
            os.write(self.out, b"".join(kept))

    def close(self) -> None:
        if self.pending:
            os.write(self.out, self.pending)
            self.pending = b""

    def _passed(self, line: bytes) -> list[bytes]:
        if line.startswith(DROPPED) or (
            not self.rerun_log and _RERUN_LOG.match(_COLOURS.sub(b"", line))
        ):
            return []
        if line.startswith(JPEG_WARNINGS):
            if self.jpeg_warned:
                return []
            self.jpeg_warned = True
            said = line.strip().decode("ascii", "replace")
            return [
                f"warning: a JPEG image is damaged (libjpeg: {said}); it was decoded as far as "
                "it goes, and later damaged JPEG images are not reported\n".encode()
            ]
        return [line]


@contextmanager
def without_native_noise() -> Iterator[None]:
    """While the block runs, fd 2 goes through a filter; a no-op where stderr has no fd (tests
    that capture it)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    saved = read = stop = stop_read = -1
    thread = None

    def pump() -> None:
        lines = _Filter(saved, rerun_log="RUST_LOG" in os.environ)
        while True:
            ready, _, _ = select.select([read, stop_read], [], [])
            if read in ready:
                if not (data := os.read(read, 65536)):
                    break  # every writer gone
                lines.feed(data)
            else:  # stopped: what is buffered is the last of ours, then the end (children,
                # batch's workers and multiprocessing's resource tracker, hold the pipe open:
                # no end of file would come)
                while select.select([read], [], [], 0)[0] and (data := os.read(read, 65536)):
                    lines.feed(data)
                break
        lines.close()
        os.close(read)

    try:
        # a signal between these steps left fd 2 on a pipe nobody read, and the command's one
        # line went into it (exit 130 and nothing said: 2 runs of 200 under load); held, it is
        # raised once the finally below can undo them
        with held_signals():
            sys.stderr.flush()
            saved = os.dup(fd)
            read, write = os.pipe()
            os.dup2(write, fd)
            os.close(write)
            stop_read, stop = os.pipe()
            thread = threading.Thread(target=pump, name="akfs-stderr", daemon=True)
            thread.start()
        with stderr_at(saved):  # a last line the pump would not live to pass on
            yield
    finally:
        with held_signals():  # fd 2 back, whatever comes meanwhile
            _restore(fd, saved, read, stop, stop_read, thread)


def _restore(fd: int, saved: int, read: int, stop: int, stop_read: int, thread) -> None:
    """fd 2 as it was before :func:`without_native_noise`, as far as it got."""
    sys.stderr.flush()
    if saved >= 0:
        os.dup2(saved, fd)
    if thread is not None:
        os.write(stop, b"x")  # (the pump may have seen the end already: nothing else wrote)
        thread.join(timeout=5)
    elif read >= 0:
        os.close(read)  # (the pump closes it)
    for descriptor in (stop, stop_read, saved):
        if descriptor >= 0:
            os.close(descriptor)
