"""A run's scratch folder in the temp folder (TMPDIR): ``akfs-run-<pid>-*``, made when first
needed (a file-compressed bag's inflated copy lives there), removed at exit and after a signal
(:data:`~akfs_log.errors.TEMPORARIES`), and, where a run was killed before it could remove it
(SIGKILL, the kernel's out-of-memory killer), by the next run of any command
(:func:`remove_stale_runs`, as each command starts).

May import akfs_log.errors only (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
from pathlib import Path

from .errors import TEMPORARIES
from .signals import held_signals

PREFIX = "akfs-run-"
MARKER = ".akfs-run"  # in every scratch folder: what proves a folder of that name is ours
# an inflated copy of earlier versions, straight in TMPDIR (no marker: the name is all there is)
LEGACY_PREFIX = "akfs-inflated-"

_FOLDER: list[Path] = []


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (this one included): whose temporaries are not
    yet another run's to remove."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run_folder() -> Path:
    """This process's scratch folder, made on first use."""
    if _FOLDER and _FOLDER[0].is_dir():
        return _FOLDER[0]
    with held_signals():  # made, marked and noted together: a Ctrl-C between them left a
        # folder that nothing removes (no marker: never taken for a dead run's)
        folder = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{os.getpid()}-"))
        TEMPORARIES.add(str(folder))  # (before the console script's os._exit after a signal)
        (folder / MARKER).write_text("akfs-log scratch folder\n")
        atexit.register(shutil.rmtree, folder, True)
        _FOLDER[:] = [folder]
    return folder


def remove_stale_runs() -> list[Path]:
    """Removes the scratch folders of runs that are gone; returns them. A folder is removed
    only if its pid is no process's and it is a folder (not a link) that holds :data:`MARKER`
    (or bears the legacy name); nothing else in TMPDIR is touched."""
    removed: list[Path] = []
    try:
        entries = list(Path(tempfile.gettempdir()).iterdir())
    except OSError:
        return removed
    for entry in entries:
        found = re.match(rf"(?:{PREFIX}|{LEGACY_PREFIX})(\d+)-", entry.name)
        if found is None or pid_alive(int(found[1])):
            continue
        if entry.is_symlink() or not entry.is_dir():
            continue
        if entry.name.startswith(PREFIX) and not (entry / MARKER).is_file():
            continue
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed
