"""The process-wide plumbing of one command run, beside :mod:`.entry` (the console script's first
handlers) and :mod:`.errors` (what a signal raises): the handlers that make Ctrl-C and SIGTERM
unwind, a quiet hook for the exceptions Python cannot raise, a closed stdout pipe, and library
log records as one line each, once per command.

Imports nothing of akfs_log but :mod:`.errors`; no click or rich (the CLI hands in how a line is
shown).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from .errors import Terminated, interrupt_handler

# SIGPIPE's exit code, as a shell reports a tool that a closed pipe ended (128 + 13)
CLOSED_PIPE_EXIT = 141


def unwinding_signals() -> None:
    """From here on Ctrl-C and SIGTERM raise (KeyboardInterrupt, Terminated), so that the
    command unwinds and removes its temporaries; before (the console script's handlers, while
    options are parsed) they exit at once with their code and one line."""
    Terminated.received = None  # (tests run many commands in one process)
    if threading.current_thread() is not threading.main_thread():
        return
    for sig, handler in ((signal.SIGTERM, Terminated.handler), (signal.SIGINT, interrupt_handler)):
        if signal.getsignal(sig) is not signal.SIG_IGN:  # an ignored signal stays ignored
            signal.signal(sig, handler)


@contextmanager
def held_signals() -> Iterator[None]:
    """SIGINT and SIGTERM wait (blocked) until the block is done, then arrive: for a few steps
    that must happen together (an output moved into place and its manifest line)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def until_stopped() -> None:
    """Waits for Ctrl-C or SIGTERM (``view --serve-web`` serving) and raises its exception."""
    stop = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, stop)
    try:
        got = signal.sigwait(stop)
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stop)
    raise KeyboardInterrupt if got == signal.SIGINT else Terminated()


def quiet_signals(unraisable: Any) -> None:
    """``sys.unraisablehook``: Python prints an exception it cannot raise (one in a weakref
    callback or a closing generator) as "Exception ignored ... Traceback": for Ctrl-C and
    SIGTERM that is no news, they are remembered and raised again
    (:func:`~akfs_log.errors.check_signals`); a closed pipe is no news either."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt | Terminated | BrokenPipeError):
        return
    sys.__unraisablehook__(unraisable)


def stdout_closed() -> None:
    """After a ``BrokenPipeError`` on stdout (``akfs-log inspect X | head -1``): what is still
    buffered, and anything written at exit, goes nowhere instead of raising again at shutdown,
    as Python's documentation of SIGPIPE advises. The caller exits :data:`CLOSED_PIPE_EXIT`."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a descriptor (a test's capture): nothing held
        pass


class OnceEach(logging.Handler):
    """Library warnings as one ``warning:`` line, notes (INFO) as ``note:``, shown by ``show(kind,
    text)``; each once per command (a source opened for each pass says the same again)."""

    def __init__(self, show: Callable[[str, str], None], text: Callable[[str], str]) -> None:
        super().__init__()
        self.show, self.text = show, text
        self.said: set[tuple[int, str]] = set()

    def emit(self, record: logging.LogRecord) -> None:
        text = self.text(record.getMessage())
        if (record.levelno, text) in self.said:
            return
        self.said.add((record.levelno, text))
        self.show("warning" if record.levelno >= logging.WARNING else "note", text)


def install_log_lines(handler: OnceEach) -> None:
    """``handler`` as the one line-writer of akfs_log's loggers (however often a command runs in
    one process, as tests do), at INFO."""
    root = logging.getLogger("akfs_log")
    root.handlers = [h for h in root.handlers if not isinstance(h, OnceEach)] + [handler]
    root.setLevel(logging.INFO)
    warnings.showwarning = _warning_line  # numpy's RuntimeWarnings too: a line, not source code


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one ``warning:`` line (once), without the source line Python shows."""
    logging.getLogger("akfs_log").warning("%s: %s", category.__name__, message)
