"""Safe outputs: never on an input, never a foreign folder replaced, never a partial file.

* :func:`check_paths` refuses an output that equals, contains or lies inside an input (resolved
  paths, symlinks followed, hard links by ``os.path.samefile``), that equals another output, or
  that exists without ``force``; ``force`` replaces a file, but a folder only if akfs-log wrote
  it (it holds the :data:`MARKER` file).
* :func:`atomic_file` / :func:`atomic_dir` write beside the target under a temporary name and
  rename into place on success; on any exception (Ctrl-C and SIGTERM included) the temporary is
  removed. Temporary names carry the writer's pid, so a later run for the same output removes
  the ones a killed run left behind.
* Temporaries left by a killed run are removed only when akfs-log can tell they are its own: the
  name's pid is not alive, the path is no input of this run (:func:`check_paths` records them),
  and a folder holds the :data:`MARKER` file.
* An output is a regular file or an akfs-log folder: a FIFO, device or socket at its path is
  refused, ``force`` or not.
* Without ``force``, a file output is claimed at the end by a hard link, which fails if the path
  appeared meanwhile: of two runs writing one output at once, the second fails instead of
  replacing the first's.
* Outputs get the permissions the umask gives (``mkstemp`` would make them private).
* The folder an output is written in must exist (a missing one is an error, exit 1); an output
  folder itself is created.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import errno
import glob
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from ..errors import TEMPORARIES, ConfigError, ProcessingError, check_signals
from ..scratch import pid_alive
from ..signals import defer_signals, held_signals

_INPUTS: set[Path] = set()  # this process's inputs, resolved: never removed as stale temporaries
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}
MARKER = ".akfs-log"  # in every folder akfs-log writes; its content names the command
TEMP = ".akfs-tmp"  # in every temporary name: .<output name>.akfs-tmp-<pid>-<random><suffix>


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _same(a: Path, b: Path) -> bool:
    if _resolved(a) == _resolved(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _inside(inner: Path, outer: Path) -> bool:
    inner, outer = _resolved(inner), _resolved(outer)
    return inner != outer and inner.is_relative_to(outer)


MAX_WALK = 200_000  # entries of an input folder looked at for symlinks at most


def _linked_from(folder: Path) -> list[Path]:
    """What the symlinks inside an input folder point to (a bag's storage file, a TUM folder's
    groundtruth.txt): inputs too, which no output may land on, whatever ``force`` says."""
    found: list[Path] = []
    stack, seen = [folder], 0
    while stack and seen < MAX_WALK:
        try:
            entries = list(os.scandir(stack.pop()))
        except OSError:
            continue
        for entry in entries:
            seen += 1
            if entry.is_symlink():
                found.append(_resolved(Path(entry.path)))
            elif entry.is_dir(follow_symlinks=False):
                stack.append(Path(entry.path))
    return found


def check_paths(
    outputs: Mapping[str, Path | None],
    inputs: Iterable[Path | str | None],
    force: bool = False,
    replaceable: Iterable[str] = (),
) -> None:
    """Refuses outputs (label -> path; None: not asked for) that would land on an input or on
    each other, or that exist without ``force`` (see the module doc); outputs labelled in
    ``replaceable`` may exist (a recording, a results folder written into). Labels name the
    outputs in messages (a spec field in backquotes, or ``OUT``)."""
    free = set(replaceable)
    given = {label: Path(p) for label, p in outputs.items() if p is not None}
    ins = [Path(p) for p in inputs if p is not None]
    ins += [target for p in ins if p.is_dir() for target in _linked_from(p)]
    _INPUTS.update(_resolved(p) for p in ins)
    for label, out in given.items():
        for inp in ins:
            if _same(out, inp):
                raise ConfigError(f"{label} {out} is the input; choose another path")
            if _inside(out, inp):
                raise ConfigError(
                    f"{label} {out} is inside the input {inp}; choose a path outside it"
                )
            if _inside(inp, out):
                raise ConfigError(
                    f"{label} {out} contains the input {inp}: writing there could "
                    "overwrite an input; choose another path"
                )
        for other, path in given.items():
            if other != label and (_same(out, path) or _inside(out, path)):
                raise ConfigError(
                    f"{label} {out} and {other} {path} are the same path; give each output its own"
                )
        if label not in free:
            _check_existing(label, out, force)
        if not out.parent.is_dir():  # like any writing tool: the folder it writes in must exist
            raise ProcessingError(f"cannot write {out}: the folder {out.parent} does not exist")


def _check_existing(label: str, out: Path, force: bool) -> None:
    if not out.exists() and not out.is_symlink():
        return
    mode = out.stat().st_mode if out.exists() else stat.S_IFREG  # (a dangling symlink: a file)
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        kind = "FIFO" if stat.S_ISFIFO(mode) else "device or socket"
        raise ConfigError(
            f"{label} {out} is a {kind}, not a regular file; akfs-log writes only files and "
            "folders: choose another path"
        )
    if not force:
        raise ConfigError(f"{label} {out} already exists; pass `force` to replace it")
    if out.is_dir() and not (out / MARKER).is_file():
        raise ConfigError(
            f"{label} {out} is a folder akfs-log did not write (no {MARKER} in it); "
            "`force` replaces only akfs-log's own folders: remove it yourself or "
            "choose another path"
        )


def check_folder(label: str, folder: Path, force: bool) -> None:
    """An output folder for a command that writes several files into it may be new, or one
    akfs-log made (its :data:`MARKER`); an existing folder akfs-log did not make needs ``force``
    (its other files are kept)."""
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{label} {folder} is a file, not a folder; choose another path")
    if folder.is_dir() and not (folder / MARKER).is_file() and not force:
        raise ConfigError(
            f"{label} {folder} is a folder akfs-log did not make (no {MARKER} in it); pass "
            "`force` to write into it, or choose another path"
        )


def claim_folder(label: str, folder: Path, force: bool, origin: str) -> None:
    """:func:`check_folder`, then the folder made (with the :data:`MARKER`) if it is new."""
    check_folder(label, folder, force)
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
        if not (folder / MARKER).is_file():
            (folder / MARKER).write_text(origin + "\n")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_name(out: Path) -> str:
    return f".{out.name}{TEMP}-{os.getpid()}-"


def _remove(path: Path) -> None:
    """A temporary file or folder, gone (whichever it is)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def remove_stale(*outs: Path) -> None:
    """Removes temporaries of ``outs`` that a run which is no longer alive left behind; each
    folder is listed once, however many of the outputs it holds (a batch's thousands)."""
    by_folder: dict[Path, set[str]] = {}
    for out in outs:
        by_folder.setdefault(out.parent if str(out.parent) else Path("."), set()).add(out.name)
    marker = re.compile(re.escape(TEMP) + r"-(\d+)-")
    for parent, names in by_folder.items():
        if not parent.is_dir():
            continue
        for entry in parent.iterdir():
            found = entry.name.startswith(".") and marker.search(entry.name)
            if not found or entry.name[1 : found.start()] not in names:
                continue  # no temporary, or one of another output
            if not pid_alive(int(found.group(1))) and _own_temporary(entry):
                _remove(entry)


def _own_temporary(entry: Path) -> bool:
    """Whether ``entry`` (named as a temporary of a dead run) is one akfs-log can prove it made:
    no input of this run and inside none; a file, not a link; a folder with :data:`MARKER`."""
    real = _resolved(entry)
    if any(real == inp or inp.is_relative_to(real) for inp in _INPUTS):
        return False
    if entry.is_symlink():
        return False
    if entry.is_dir():
        return (entry / MARKER).is_file() or (entry / "old" / MARKER).is_file()
    return entry.is_file()


@contextmanager
def writing(out: Path) -> Iterator[None]:
    """A full disk, a read-only or forbidden folder while writing ``out``: a ProcessingError
    that names ``out`` (not the temporary) and says why."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in WRITE_ERRNOS:
            raise
        raise ProcessingError(f"cannot write {out}: {exc.strerror}") from None


def temp_file(out: Path, suffix: str) -> Path:
    """A new empty temporary file beside ``out`` (the caller removes it); umask permissions."""
    try:
        with writing(out):
            out.parent.mkdir(parents=True, exist_ok=True)
            with held_signals():  # made and noted together: a Ctrl-C between the two left it
                fd, name = tempfile.mkstemp(prefix=_temp_name(out), suffix=suffix, dir=out.parent)
                TEMPORARIES.add(name)  # (removed at a signal's exit and by its deadline too)
    except OSError as exc:  # any reason a file cannot be made there (/proc, a special folder)
        raise ProcessingError(f"cannot write {out}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(name)


def _temp_dir(out: Path, folder: Path) -> Path:
    """A new temporary folder for ``out`` in ``folder``, removed by a signal's deadline too."""
    with held_signals():  # made and noted together (temp_file)
        name = tempfile.mkdtemp(prefix=_temp_name(out), dir=folder)
        TEMPORARIES.add(name)
    return Path(name)


@contextmanager
def atomic_file(out: Path, replace: bool = True) -> Iterator[Path]:
    """Yields a temporary path in ``out``'s folder; renamed to ``out`` if the block succeeds,
    removed if it raises (including KeyboardInterrupt). Without ``replace``, ``out`` is claimed
    by a hard link that fails if it exists by then (another run took it meanwhile)."""
    out = Path(out)
    remove_stale(out)
    tmp = temp_file(out, ".part")
    try:
        with writing(out):
            yield tmp
            check_signals()  # a swallowed Ctrl-C or SIGTERM: no output
            defer_signals()  # from here a signal is too late (signals.defer_signals)
            if replace:
                os.replace(tmp, out)
            else:
                _claim(tmp, out)
    except BaseException:
        remove_own(out)  # this one, and any other this run made for out (a signal may come
        raise  # between a temporary's creation and the code that would remove it)


def _taken(out: Path) -> ConfigError:
    """The claim error: ``out`` appeared while this run wrote it."""
    return ConfigError(
        f"{out} was written by another run while this one worked; pass `force` to replace it"
    )


def _claim(tmp: Path, out: Path) -> None:
    """``tmp`` becomes ``out`` only if ``out`` does not exist (a hard link, then the temporary
    goes); where the file system has no hard links, a plain rename."""
    try:
        os.link(tmp, out)
    except FileExistsError:
        raise _taken(out) from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
            raise
        os.replace(tmp, out)
        return
    tmp.unlink()


def remove_own(out: Path) -> None:
    """Removes every temporary this process made for ``out``."""
    for entry in Path(out).parent.glob(glob.escape(_temp_name(Path(out))) + "*"):
        _remove(entry)


@contextmanager
def atomic_dir(out: Path, force: bool = False, marker: str = "akfs-log") -> Iterator[Path]:
    """Yields a temporary folder beside ``out`` (with the :data:`MARKER` file, holding
    ``marker``); it replaces ``out`` if the block succeeds and is removed if it raises. An
    existing ``out`` needs ``force`` and must be akfs-log's own folder."""
    out = Path(out)
    _check_existing("the output", out, force)
    with writing(out):
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(out)
        tmp = _temp_dir(out, out.parent)
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        with writing(out):
            (tmp / MARKER).write_text(marker + "\n")
            yield tmp
        check_signals()
        defer_signals()
        if out.exists() and not force:  # it was not there when this run began: another run's
            raise _taken(out)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=_temp_name(out), dir=out.parent))
            os.replace(out, old / "old")  # out is gone only once tmp is ready to take its place
            try:
                os.replace(tmp, out)
            except BaseException:
                os.replace(old / "old", out)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            try:
                os.rename(tmp, out)  # onto a folder made meanwhile (not empty: ours hold the
            except OSError as exc:  # marker) rename(2) fails: the claim of a file's hard link
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                    raise _taken(out) from None
                raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def staging_folder(folder: Path, name: str) -> Iterator[Path]:
    """Yields a new private folder inside ``folder`` (with :data:`MARKER`), for outputs that
    others write and that are moved out one by one (:func:`commit`); it goes, with whatever is
    left in it, however the block ends, and one a dead run left goes at the next start."""
    folder = Path(folder)
    with writing(folder):
        remove_stale(folder / name)
        tmp = _temp_dir(folder / name, folder)
        (tmp / MARKER).write_text("akfs-log staging\n")
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def commit(staged: Path, out: Path) -> None:
    """Moves the finished file ``staged`` to ``out`` in one step (replacing it); across file
    systems (``out``'s folder a mount point) by a copy to a temporary beside ``out``, renamed.
    Not :func:`atomic_file`: that defers signals for the rest of the command (its last step),
    and a batch commits one output after another. Any reason it cannot be done (a full disk, a
    file where the folder should be) is a ProcessingError that names ``out``."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(staged, out)
            return
        except OSError as exc:
            if exc.errno != errno.EXDEV:
                raise
        tmp = temp_file(out, ".part")
        try:
            shutil.copyfile(staged, tmp)
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
        staged.unlink()
    except OSError as exc:
        raise ProcessingError(f"cannot write {out}: {exc.strerror or exc}") from None


@contextmanager
def staged_files(folder: Path) -> Iterator[Path]:
    """Yields a temporary folder beside ``folder``; the files written into it are moved into
    ``folder`` (created if needed, other files in it kept) when the block succeeds, and dropped
    if it raises."""
    folder = Path(folder)
    with writing(folder):
        folder.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(folder)
        tmp = _temp_dir(folder, folder.parent)
        (tmp / MARKER).write_text("akfs-log staging\n")
    try:
        with writing(folder):
            yield tmp
            check_signals()
            defer_signals()
            folder.mkdir(exist_ok=True)  # files written with open() have umask permissions
            for entry in tmp.iterdir():
                if entry.name != MARKER or not (folder / MARKER).is_file():
                    os.replace(entry, folder / entry.name)  # the marker: a new folder's
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
