"""Typed exceptions of akfs-log.

Library code raises these with messages a user can act on; only the CLI turns them into exit
codes (:class:`InputError` and :class:`ConfigError` -> 2, :class:`ProcessingError` -> 1).

Imports nothing of akfs_log: every layer may import it.
"""

from __future__ import annotations

import signal


class AkfsError(Exception):
    """Base class of every error akfs-log raises on purpose."""

    exit_code = 1


class ConfigError(AkfsError, ValueError):
    """A parameter or option has a value that cannot work (bad usage)."""

    exit_code = 2


class InputError(AkfsError, ValueError):
    """The input data is missing, malformed or inconsistent (bad input)."""

    exit_code = 2


class RoleError(InputError):
    """A readable log lacks what a role needs (colour or depth images, camera info, poses), or
    has several candidates: ``inspect`` still describes it, ``process`` cannot run on it."""


class ProcessingError(AkfsError, RuntimeError):
    """Valid input could not be processed (a failure of the run, not of the user)."""

    exit_code = 1


# Native objects whose finalizers would wait forever (a Rerun recording whose file writer died):
# kept alive here, and the console script ends with os._exit once the command has said why.
STUCK: list[object] = []

# Temporary folders a converter made for a log (a file-compressed bag's inflated copy), and the
# temporaries of outputs: atexit or the code that made them removes them; a command that a
# signal ends goes by os._exit while the interrupt's traceback still holds their owners, so the
# console script (and a signal's deadline, signals._deadline) removes these first.
TEMPORARIES: set[str] = set()


def remove_temporaries() -> None:
    """Removes what :data:`TEMPORARIES` names that is still there (a folder with what it holds;
    never through a link)."""
    import contextlib
    import os
    import shutil

    for path in sorted(TEMPORARIES):
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
        elif os.path.lexists(path):
            with contextlib.suppress(OSError):
                os.unlink(path)


class Terminated(BaseException):
    """SIGTERM (a timeout, a service stop, a preemption): unwinds like Ctrl-C, so every
    temporary file is removed on the way; the CLI exits 143."""

    received: int | None = None  # the last SIGINT (2) or SIGTERM (15) a handler raised for

    @classmethod
    def handler(cls, signum: int, frame: object) -> None:
        """The SIGTERM handler that raises it (and remembers it, see :func:`check_signals`)."""
        cls.received = signum
        raise cls


def interrupt_handler(signum: int, frame: object) -> None:
    """The SIGINT handler: KeyboardInterrupt, remembered as :meth:`Terminated.handler` does."""
    Terminated.received = signum
    raise KeyboardInterrupt


def received_signal() -> BaseException | None:
    """The exception of the last signal a handler raised for (KeyboardInterrupt or
    :class:`Terminated`), or None if none came."""
    if Terminated.received is None:
        return None
    return KeyboardInterrupt() if Terminated.received == signal.SIGINT else Terminated()


def check_signals() -> None:
    """Raises again a signal's exception that something swallowed (an exception raised while a
    generator closes is only printed as "ignored"): called before an output is renamed into
    place, so that an interrupted run never ends in a complete-looking output."""
    exc = received_signal()
    if exc is not None:
        raise exc


def described(exc: BaseException, debug_hint: str = "") -> tuple[str, int]:
    """What ended a command, in one line, and its exit code: akfs-log's typed errors their own
    message and code, an OS error its file and reason (1), Ctrl-C 130, SIGTERM 143; anything
    else is a bug (1; ``debug_hint`` says how to see where). The CLI prints it; ``batch``
    writes it in a log's manifest line."""
    if isinstance(exc, AkfsError):
        return str(exc), exc.exit_code
    if isinstance(exc, KeyboardInterrupt | Terminated):
        return ("interrupted", 130) if isinstance(exc, KeyboardInterrupt) else ("terminated", 143)
    if isinstance(exc, OSError):
        return (f"{exc.filename}: " if exc.filename else "") + str(exc.strerror or exc), 1
    return f"unexpected {type(exc).__name__}: {exc} (a bug{debug_hint})", 1
