"""The CLI surface of the core and the installed package's layout."""

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from akfs_log.cli import main


def test_help_lists_the_commands():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    assert "demo" in result.output


def test_demo_prints_a_selection_summary(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # demo writes demo-out/ where it runs
    result = CliRunner().invoke(main, ["demo", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "keyframes" in result.output and "KFCR" in result.output
    assert "walking_160x120" in result.output  # the shipped sample


def test_bad_option_value_exits_2_without_traceback(tmp_path):
    # outside the source tree, so `-m akfs_log` runs the installed package
    result = subprocess.run(
        [sys.executable, "-m", "akfs_log", "demo", "--theta0", "-1"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 2
    assert "theta0" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_converters_is_a_subpackage_and_no_top_level_module_is_installed(tmp_path):
    # run outside the source tree, so only what is installed can be found
    code = (
        "import importlib.util, akfs_log.converters as c; "
        "print(importlib.util.find_spec('converters') is None, c.__name__)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert result.stdout.split() == ["True", "akfs_log.converters"]


def test_the_source_tree_imports_like_the_installed_package(tmp_path):
    """A Ray worker started in the repository imports akfs_log from the source tree, where
    converters/ and samples/ sit beside akfs_log/ rather than inside it."""
    root = Path(__file__).resolve().parents[1]
    code = (
        f"import sys; sys.path.insert(0, {str(root)!r}); import akfs_log, akfs_log.converters, "
        "akfs_log.samples; print(akfs_log.converters.open_source.__module__, "
        "akfs_log.samples.sample_path().name)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert result.stdout.split() == ["akfs_log.converters", "walking_160x120"]


def test_the_first_run_says_it_compiles_the_kernels(tmp_path, caplog, monkeypatch):
    """The note shows while numba's cache has no entry for a kernel module, then never again."""
    import logging

    from akfs_log.jit import note_first_compile

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    module = tmp_path / "kernels.py"
    module.write_text("")
    with caplog.at_level(logging.INFO, logger="akfs_log"):
        note_first_compile(str(module))
        assert [r.message for r in caplog.records] == [
            "compiling kernels, first run only (numba caches them for the next runs)"
        ]
        caplog.clear()
        (tmp_path / "__pycache__").mkdir()
        (tmp_path / "__pycache__" / "kernels._gray_into-28.py311.nbi").write_bytes(b"")
        note_first_compile(str(module))
        assert caplog.records == []


def test_the_summary_breaks_keyframes_down_by_reason(tmp_path):
    import json

    from akfs_log.samples import sample_path

    summary = tmp_path / "s.json"
    result = CliRunner().invoke(
        main,
        ["process", str(sample_path()), str(tmp_path / "o.mcap"), "--quiet",
         "--strategy", "adaptive+", "--max-gap-frames", "10", "--summary", str(summary)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads(summary.read_text())
    reasons = data["keyframes_by_reason"]
    assert sum(reasons.values()) == data["keyframes"] and reasons["first"] == 1
    assert reasons.get("max-gap", 0) > 0
    shown = ", ".join(f"{k}: {v}" for k, v in reasons.items())
    assert f"{data['keyframes']} ({shown})" in result.output


def test_piped_tables_are_not_padded_past_their_text(tmp_path):
    """inspect's rows were padded to the widest one (~300 characters a line through a pipe)."""
    from akfs_log.samples import sample_path

    result = CliRunner().invoke(main, ["inspect", str(sample_path())])
    assert result.exit_code == 0, result.output
    rows = result.output.splitlines()
    assert len(rows) > 5 and all(row == row.rstrip() for row in rows), rows
    assert rows[1].split() == ["format", "tum"]  # the columns still line up
    assert len({row.index(row.split()[1]) for row in rows[1:5]}) == 1  # format path size pairs


@pytest.mark.parametrize(
    ("sig", "code", "said"), [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")]
)
def test_an_error_that_a_signal_turned_into_ends_as_the_signal(monkeypatch, sig, code, said):
    """A signal's exception can surface as another: Ctrl-C while numba compiles a kernel came
    out as "unexpected RuntimeError: no compiled object yet for <Library '_project_all'>", exit
    1 (2 of 3 tries at 1.7 s into `process` with no kernel cache). After a signal, whatever ends
    the command, it ends as that signal: its line and code. Without one, the error is the error."""
    import signal

    import click

    from akfs_log.cli import Command
    from akfs_log.errors import Terminated

    monkeypatch.setattr(Terminated, "received", None)
    raised = {"signal": True}

    @click.command(cls=Command)
    def compiling():
        if raised["signal"]:
            Terminated.received = getattr(signal, sig)  # as the handlers record it
        raise RuntimeError("no compiled object yet for <Library '_project_all'>")

    result = CliRunner().invoke(compiling, [])
    assert (result.exit_code, result.output) == (code, f"error: {said}\n")
    raised["signal"] = False
    result = CliRunner().invoke(compiling, [])
    assert result.exit_code == 1 and "unexpected RuntimeError: no compiled object" in result.output


@pytest.mark.parametrize(("sig", "code", "said"), [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "terminated")])  # fmt: skip
def test_a_second_signal_while_a_command_ends_changes_nothing(monkeypatch, sig, code, said):
    """``timeout`` forwards the SIGINT its process group got, so a command can get the same
    signal twice, the second while it is saying why it ended; that one escaped the handler as
    a traceback. Once a command is ending, a signal is noted, not raised: one line, one code."""
    import os
    import signal

    import click

    from akfs_log import errors
    from akfs_log.cli import Command

    described = errors.described

    def again(exc, hint=""):
        os.kill(os.getpid(), getattr(signal, sig))  # the second one, as the line is made
        return described(exc, hint)

    monkeypatch.setattr(errors, "described", again)

    @click.command(cls=Command)
    def slow():
        os.kill(os.getpid(), getattr(signal, sig))
        signal.pause()  # (the first one raises here)

    result = CliRunner().invoke(slow, [])
    assert (result.exit_code, result.output) == (code, f"error: {said}\n"), result.exception


_STUBBORN = """
import sys, time, click
from akfs_log.cli import Command
from akfs_log.errors import TEMPORARIES

@click.command(cls=Command)
def stubborn():
    TEMPORARIES.add(sys.argv[1])
    print("ready", flush=True)
    try:
        while True:
            time.sleep(0.05)
    except BaseException:  # a library that swallows it and goes on, or a native call
        time.sleep(60)

stubborn(sys.argv[2:])
"""


@pytest.mark.parametrize(("sig", "code", "said"), [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "terminated")])  # fmt: skip
def test_a_signal_that_is_swallowed_still_ends_the_command_within_its_grace(
    tmp_path, sig, code, said
):
    """`eval` once ran on after a Ctrl-C until it was killed: a signal's exception can be
    swallowed, or come while the main thread waits where Python cannot raise it. The first
    signal sets a deadline: the process ends within GRACE_S, its temporaries removed."""
    import signal
    import subprocess
    import sys
    import time

    from helpers import default_signals

    from akfs_log.signals import GRACE_S

    temporary = tmp_path / ".o.mcap.akfs-tmp-1-x.part"
    temporary.write_bytes(b"partial")
    child = subprocess.Popen([sys.executable, "-c", _STUBBORN, str(temporary)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=default_signals)  # fmt: skip
    assert child.stdout is not None and child.stdout.readline() == "ready\n"
    child.send_signal(getattr(signal, sig))
    sent = time.monotonic()
    try:
        _, err = child.communicate(timeout=GRACE_S + 20)
    finally:
        child.kill()
    assert child.returncode == code and err == f"error: {said}\n", err
    assert GRACE_S - 0.5 < time.monotonic() - sent < GRACE_S + 10
    assert not temporary.exists()


def test_a_signal_while_open3d_initialises_is_the_signal_not_a_missing_extra(monkeypatch):
    """Ctrl-C during `import open3d` (seconds of pybind11 initialisation) came out as
    ImportError "initialization failed" caused by the KeyboardInterrupt, and eval warned
    "TSDF metrics left out: open3d cannot be imported" before its "error: interrupted"."""
    import builtins

    from akfs_log import optional
    from akfs_log.errors import Terminated

    real = builtins.__import__

    for signal_exc in (KeyboardInterrupt(), Terminated()):

        def interrupted(name, *args, exc=signal_exc, **kwargs):
            if name == "open3d":
                raise ImportError("initialization failed") from exc
            return real(name, *args, **kwargs)

        monkeypatch.setattr(builtins, "__import__", interrupted)
        with pytest.raises(type(signal_exc)):
            optional.open3d("eval")
    monkeypatch.setattr(builtins, "__import__", real)


def test_the_time_spent_compiling_kernels_is_said_apart_from_the_frame_rate():
    """The first run after an install said "25.4 s wall (4.7 frames/s)" for 120 frames, most of
    it numba compiling; the frames per second now leave the compile time out and say it."""
    import dataclasses
    import time

    from akfs_log.app.summary import ProcessSummary
    from akfs_log.jit import compile_seconds, njit

    start = time.perf_counter()

    @njit()  # not cached: compiled here, now
    def twice(x):
        return 2 * x

    assert twice(21) == 42
    compiled = compile_seconds(start)
    assert 0 < compiled < time.perf_counter() - start
    assert compile_seconds(time.perf_counter()) == 0.0  # none since
    summary = ProcessSummary("in", "out", "optimal", 120, 12, 90.0, {}, 11.5, 102.2, 1, 1, False,
                             compile_seconds=10.3)  # fmt: skip
    rows = dict(summary.describe())
    assert rows["wall time"] == (
        "11.50 s, 10.3 s of it compiling kernels (first run only; 102.2 frames/s without it)"
    )
    warm = dataclasses.replace(summary, wall_seconds=1.1, frames_per_second=108.8,
                               compile_seconds=0.0)  # fmt: skip
    assert dict(warm.describe())["wall time"] == "1.10 s (108.8 frames/s)"


_ARENAS = """
import os, threading, ctypes
from akfs_log.entry import tune_malloc
tune_malloc()
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
def size():
    return int([l for l in open("/proc/self/status") if l.startswith("VmSize")][0].split()[1])
threading.stack_size(1 << 20)  # 1 MiB a thread's stack, whatever ulimit -s says
before = size()
go, done = threading.Barrier(17), []
def work():
    go.wait()  # all alive at once: each takes an arena of its own where it may
    done.append(libc.malloc(64))
    go.wait()
threads = [threading.Thread(target=work) for _ in range(16)]
for t in threads: t.start()
go.wait(); go.wait()
print(size() - before)
for t in threads: t.join()
"""


def test_malloc_keeps_one_arena_a_core():
    """glibc gave each allocating thread an arena of 64 MiB of address space, up to 8 a core:
    a video run reached 1.35 GB and, under a 1 GiB address-space limit, 1 run in 12 could not
    start a thread. 16 threads that allocate at once now add at most one arena a core."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"}
    done = subprocess.run([sys.executable, "-c", _ARENAS], capture_output=True, text=True,
                          env=env, check=True)  # fmt: skip
    grown_kib = int(done.stdout.strip())
    stacks_kib = 16 * 1024  # the threads' stacks, 1 MiB each
    assert grown_kib <= stacks_kib + (os.cpu_count() or 1) * 64 * 1024 + 16 * 1024, grown_kib


def test_a_signal_during_an_import_is_delivered_once_the_import_is_done(tmp_path, monkeypatch):
    """A SIGTERM that came while C code imported a module (cv2 importing numpy) raised inside
    that import, and the C code printed it with a traceback before akfs-log's one line. A
    signal that lands inside an import is sent again once it is done: the module is whole, and
    the signal still ends the command."""
    import signal
    import sys
    import time

    from akfs_log import signals

    (tmp_path / "akfs_slow_module.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGINT)\ndone = True\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    old, old_term = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        signals.unwinding_signals()
        with pytest.raises(KeyboardInterrupt):
            import akfs_slow_module  # noqa: F401

            time.sleep(2)
        assert sys.modules["akfs_slow_module"].done
    finally:
        signals.command_ended()
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
        sys.modules.pop("akfs_slow_module", None)


_HALF_BUILT = """
import signal, sys
from akfs_log import cli  # noqa: F401  (installs the hook as the console script does)
from akfs_log.signals import quiet_signals
sys.unraisablehook = quiet_signals
class Handle:
    def __init__(self):
        if len(sys.argv) > 1:
            signal.raise_signal(signal.SIGTERM)
        self.handle = 1
    def __del__(self):
        self.handle
from akfs_log import signals
signals.unwinding_signals()
try:
    Handle()
except BaseException as exc:
    print(type(exc).__name__)
    exc = None
import gc; gc.collect()
class Broken:
    def __del__(self):
        raise AttributeError("not about a signal")
"""


@pytest.mark.parametrize("signalled", [False, True])
def test_an_object_a_signal_left_half_built_fails_in_its_del_quietly(signalled):
    """A SIGTERM inside llvmlite's PassBuilder.__init__ (numba compiling) left it without its
    handle; its __del__ then printed "Exception ignored ... Traceback" after the one line. Once
    a signal has come, what Python cannot raise is its consequence, not news; before one, such
    an exception is still shown (a real defect must not go quiet)."""
    import subprocess
    import sys

    script = _HALF_BUILT + ("" if signalled else "Broken()\n")
    args = [sys.executable, "-c", script] + (["signal"] if signalled else [])
    done = subprocess.run(args, capture_output=True, text=True, timeout=60)
    if signalled:
        assert done.stdout.strip() == "Terminated", done
        assert done.stderr == "", done.stderr
    else:
        assert "Exception ignored" in done.stderr and "not about a signal" in done.stderr, done


@pytest.mark.parametrize("maker", ["mkstemp", "mkdtemp"])
def test_a_signal_just_after_a_temporary_is_made_finds_it_noted_for_removal(tmp_path, monkeypatch,
                                                                            maker):  # fmt: skip
    """A Ctrl-C that landed between making an output's temporary and noting it (1 convert in
    a CI run of the stress test) left `.out.mcap.akfs-tmp-<pid>-<random>.part` behind: the
    exit after a signal removes only what is noted. The two now happen with the signal held,
    so whatever is made is noted first."""
    import signal
    import tempfile

    from akfs_log import signals
    from akfs_log.errors import TEMPORARIES, remove_temporaries
    from akfs_log.sinks import atomic

    real = getattr(tempfile, maker)

    def made_then_interrupted(*args, **kwargs):
        made = real(*args, **kwargs)
        signal.raise_signal(signal.SIGINT)  # the Ctrl-C lands here, the temporary made
        return made

    monkeypatch.setattr(tempfile, maker, made_then_interrupted)
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        signals.unwinding_signals()
        with pytest.raises(KeyboardInterrupt):
            if maker == "mkstemp":
                with atomic.atomic_file(tmp_path / "out.mcap"):
                    pass
            else:
                with atomic.atomic_dir(tmp_path / "out"):
                    pass
        left = list(tmp_path.iterdir())
        assert all(str(p) in TEMPORARIES for p in left), left
        remove_temporaries()  # what the console script does before it exits 130
        assert list(tmp_path.iterdir()) == []
    finally:
        signals.command_ended()
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])


def test_a_signal_just_after_the_scratch_folder_is_made_finds_it_marked_and_noted(
    tmp_path, monkeypatch
):
    """The run's scratch folder (TMPDIR/akfs-run-<pid>-*) is made, marked and noted with the
    signals held: a Ctrl-C between them left a folder without its marker, which no later run
    takes for a dead run's and removes."""
    import signal
    import tempfile

    from akfs_log import scratch, signals
    from akfs_log.errors import TEMPORARIES

    real = tempfile.mkdtemp

    def made_then_interrupted(*args, **kwargs):
        made = real(*args, **kwargs)
        signal.raise_signal(signal.SIGINT)
        return made

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(tempfile, "mkdtemp", made_then_interrupted)
    monkeypatch.setattr(scratch, "_FOLDER", [])
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        signals.unwinding_signals()
        with pytest.raises(KeyboardInterrupt):
            scratch.run_folder()
        (folder,) = tmp_path.iterdir()
        assert str(folder) in TEMPORARIES and (folder / scratch.MARKER).is_file()
    finally:
        signals.command_ended()
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])
