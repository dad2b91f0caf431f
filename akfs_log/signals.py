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
from contextlib import contextmanager, suppress
from typing import Any

from .errors import Terminated, interrupt_handler, remove_temporaries

# SIGPIPE's exit code, as a shell reports a tool that a closed pipe ended (128 + 13)
CLOSED_PIPE_EXIT = 141


def unwinding_signals() -> None:
    """From here on Ctrl-C and SIGTERM raise (KeyboardInterrupt, Terminated), so that the
    command unwinds and removes its temporaries; before (the console script's handlers, while
    options are parsed) they exit at once with their code and one line. The first also sets a
    deadline (:func:`_deadline`)."""
    Terminated.received = None  # (tests run many commands in one process)
    if threading.current_thread() is not threading.main_thread():
        return
    for sig, handler in ((signal.SIGTERM, Terminated.handler), (signal.SIGINT, interrupt_handler)):
        if signal.getsignal(sig) is not signal.SIG_IGN:  # an ignored signal stays ignored
            signal.signal(sig, _with_deadline(handler))
    _ENDED.clear()
    _COMMAND.set()


GRACE_S = 4.0  # from a signal to the end of the process at the latest


def _with_deadline(handler: Callable[[int, object], None]) -> Callable[[int, object], None]:
    def handle(signum: int, frame: Any) -> None:
        _start_deadline(signum)
        if _importing(frame):  # raised inside an import that C code runs (cv2's of numpy), the
            # exception is printed by that code with its traceback (1 SIGTERM at 0.1-0.35 s in
            # a CI run): the signal comes again once the import is done
            threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum)).start()
            return
        handler(signum, frame)

    return handle


REDELIVER_S = 0.02


def _importing(frame: Any) -> bool:
    """Whether ``frame`` runs inside an import (importlib's frames below it)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


_DEADLINE: list[threading.Thread] = []
_ENDED = threading.Event()  # the command that a deadline watches has ended


def _start_deadline(signum: int) -> None:
    if not _DEADLINE or not _DEADLINE[-1].is_alive():
        _DEADLINE[:] = [threading.Thread(target=_deadline, args=(signum,), daemon=True,
                                         name="akfs-deadline")]  # fmt: skip
        _DEADLINE[0].start()


def _deadline(signum: int) -> None:
    """The command a signal came to must end within :data:`GRACE_S`: where it has not (the
    signal's exception swallowed by a library, the main thread in a native call or waiting on
    a lock that the interrupted code held), the process ends here, as the command would have:
    its temporaries removed (:data:`~akfs_log.errors.TEMPORARIES`), one line, 130 or 143."""
    if _ENDED.wait(GRACE_S):
        return  # it ended (a test runs the next command in this process)
    remove_temporaries()
    interrupted = signum == signal.SIGINT
    with suppress(OSError):
        os.write(_STDERR[-1], b"error: interrupted\n" if interrupted else b"error: terminated\n")
    os._exit(130 if interrupted else 143)


_STDERR = [2]  # where the deadline's line goes: the terminal's stderr, past any filter of fd 2


@contextmanager
def stderr_at(fd: int) -> Iterator[None]:
    """While the block runs, the user's stderr is ``fd`` (fd 2 goes through a filter)."""
    _STDERR.append(fd)
    try:
        yield
    finally:
        _STDERR.pop()


_NOTED: list[int] = []  # signals that came while they were held or deferred
_COMMAND = threading.Event()  # set while a CLI command runs with the unwinding handlers


def _note(signum: int, frame: object) -> None:
    _NOTED.append(signum)


def _noting(sig: int) -> bool:
    """Installs :func:`_note` for ``sig`` unless it is ignored; whether it did."""
    if signal.getsignal(sig) in (signal.SIG_IGN, None):
        return False
    signal.signal(sig, _note)
    return True


@contextmanager
def held_signals() -> Iterator[None]:
    """SIGINT and SIGTERM are noted, not raised, while the block runs (a few steps that must
    happen together: an output moved into place and its manifest line); one that came is
    raised after it, by the handler that was there. (A Python handler, not a signal mask: a
    mask is per thread, and the kernel hands a process's signal to any thread not masking it.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before: dict[int, Any] = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    held = [sig for sig in before if _noting(sig)]
    mark = len(_NOTED)
    try:
        yield
    finally:
        for sig in held:
            signal.signal(sig, before[sig])
        came = _NOTED[mark:]
        del _NOTED[mark:]
        handler = before.get(came[0]) if came else None
        if callable(handler):
            handler(came[0], None)


def defer_signals() -> None:
    """From here to the command's end SIGINT and SIGTERM are noted, not raised: called as a
    command's outputs go into place, its last step. A signal then would end a finished command
    as interrupted (exit 130/143 with the output in place); it is too late, the command ends as
    it succeeded. Only inside a CLI command (a library caller's handlers are its own)."""
    if _COMMAND.is_set() and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            _noting(sig)


def command_ended() -> None:
    """The end of deferring (what was noted is dropped). The noting handlers stay until the
    next command installs its own, or the console script ignores both signals at its end
    (entry._finished): put back now, a signal in between would end a finished command."""
    _COMMAND.clear()
    _NOTED.clear()
    _ENDED.set()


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
    (:func:`~akfs_log.errors.check_signals`); a closed pipe is no news either. Nor is anything
    unraisable once a signal has come: an object the signal interrupted half-built fails in its
    ``__del__`` (llvmlite's PassBuilder without its handle, 1 SIGTERM in a CI run)."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt | Terminated | BrokenPipeError):
        return
    if Terminated.received is not None:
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
