"""The ``akfs-log`` console script: SIGINT and SIGTERM handled from its first moment (one line,
exit 130 or 143, no traceback) while the command line is still importing, then :mod:`.cli`;
after a signal, or where a native library would wait forever at exit, the process ends at once.

May import the command line and :mod:`.errors` (lazily, after the handlers are set) and nothing
else of akfs_log; :mod:`.signals` holds the plumbing of a running command.
"""

from __future__ import annotations

import os
import signal
import sys
import threading


def _early(signum: int, frame: object) -> None:
    interrupted = signum == signal.SIGINT
    os.write(2, b"error: interrupted\n" if interrupted else b"error: terminated\n")
    os._exit(130 if interrupted else 143)


# OpenCV's own logger prints "[ WARN ]" lines beside akfs-log's one line: off, unless the user
# asks for them. (Rerun's Rust log is filtered by the CLI's stderr filter instead: with RUST_LOG
# off, Rerun 0.41's flush waits forever once its file writer has died of a full disk.)
QUIET_NATIVE_LOGS = {"OPENCV_LOG_LEVEL": "OFF"}

# glibc's malloc gives every buffer above its mmap threshold (128 KiB, rising with what is freed)
# pages of its own and returns the heap's top above its trim threshold: a frame's images, chunks
# and arrays (0.3-4 MiB each, made and freed a thousand times) then cost page faults, 4.4 s of
# system time of 14 s on the 1000-frame video log. Kept instead (docs/PERFORMANCE.md, "Memory
# allocation"); a MALLOC_* variable the user sets wins. (M_* numbers from glibc's malloc.h.)
# Each thread that allocates also gets an arena of its own, 64 MiB of address space, up to 8 a
# core: a video run reached 1.35 GB of it (VmPeak), and under a 1 GiB address-space limit 1 run
# in 12 could not start a thread (an unexpected RuntimeError, or an abort saying nothing). One
# arena a core: 844 MB, 12 of 12 runs, the same speed within the VM's noise.
MALLOC_OPTIONS = {
    "MALLOC_MMAP_THRESHOLD_": (-3, 64 << 20),  # M_MMAP_THRESHOLD
    "MALLOC_TRIM_THRESHOLD_": (-1, 512 << 20),  # M_TRIM_THRESHOLD
    "MALLOC_ARENA_MAX": (-8, os.cpu_count() or 1),  # M_ARENA_MAX
}


def tune_malloc() -> bool:
    """Sets :data:`MALLOC_OPTIONS` with glibc's ``mallopt`` (False where there is no glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # musl and other C libraries: no mallopt
        return False
    for variable, (option, value) in MALLOC_OPTIONS.items():
        if variable not in os.environ:
            mallopt(ctypes.c_int(option), ctypes.c_int(value))
    return True


def entry() -> None:
    tune_malloc()
    for name, value in QUIET_NATIVE_LOGS.items():
        os.environ.setdefault(name, value)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is not signal.SIG_IGN:  # nohup, a background job: ignored
                signal.signal(sig, _early)
    from .cli import main  # it sets the handlers that unwind and clean up
    from .errors import STUCK, remove_temporaries

    try:
        main()
    except SystemExit as exc:
        # after a signal, or where a native library would wait forever at exit (STUCK): at once,
        # before native threads end
        if exc.code in (130, 143) or STUCK:
            sys.stdout.flush(), sys.stderr.flush()
            remove_temporaries()  # (no atexit function runs)
            os._exit(exc.code if isinstance(exc.code, int) else 1)
        if exc.code in (0, None):
            _finished()
        raise


def _finished() -> None:
    """A command that succeeded ends here: its outputs are in place and said. Python's own
    shutdown (which gives SIGINT and SIGTERM back to the system's default, then tears modules
    down) would leave a window in which a signal kills the process, exit 130 or 143 without a
    line and the finished output left in place; so the signals are ignored from here, the
    atexit functions run, and the process ends at once."""
    import atexit

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (BrokenPipeError, OSError):  # a reader of stdout that has gone: as before, quietly
        pass
    atexit._run_exitfuncs()
    os._exit(0)
