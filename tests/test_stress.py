"""The signal loop: commands (process, export, convert, batch, eval) interrupted at random
moments beside a CPU load, each ending within 5 s with its exit code and one line, no traceback,
no output kept and nothing left behind (temporaries beside the outputs, scratch folders in its
own TMPDIR). ``pytest -m stress -s`` (minutes; not in the default run): AKFS_STRESS_RUNS sets
the number of interrupted runs (200). A short version (12 runs) is in the default run.

Once, in a fresh clone's full test run on a loaded machine, ``process`` did not exit within
60 s of a SIGINT. A run that does not end in time is dumped with py-spy (where installed), so
that the failure says where it waited, then killed.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import default_signals

from akfs_log.samples import sample_path

SAID = {signal.SIGINT: (130, "error: interrupted"), signal.SIGTERM: (143, "error: terminated")}


def _load(cores: int) -> list[subprocess.Popen]:
    """One busy process a core, at the same priority as the runs."""
    spin = "while True: pass"
    return [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(cores)]


def _dump(pid: int) -> str:
    spy = shutil.which("py-spy")
    if not spy:
        return "(py-spy not installed)"
    found = subprocess.run(
        [spy, "dump", "--pid", str(pid), "--native"], capture_output=True, text=True, timeout=60
    )
    return found.stdout + found.stderr


def _commands(root: Path) -> list[list[str]]:
    """process, export, convert and batch, each on the shipped sample (or its annotated copy)."""
    logs = root / "logs"
    shutil.copytree(sample_path(), logs / "seq0")
    shutil.copytree(sample_path(), logs / "seq1")
    annotated = root / "annotated.mcap"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "akfs_log",
            "process",
            str(sample_path()),
            str(annotated),
            "--quiet",
        ],
        check=True,
        capture_output=True,
    )
    out = str(root / "out")
    return [
        ["process", str(sample_path()), out + ".mcap"],
        ["export", str(annotated), out, "--format", "nerfstudio"],
        ["convert", str(sample_path()), out + ".mcap"],
        ["batch", str(logs), "--out-dir", out, "--workers", "2"],
        ["eval", str(sample_path()), "--out", out, "--strategies", "uniform,optimal"],
    ]


@pytest.mark.stress
def test_200_interrupted_runs_under_load_each_end_within_5_s_with_one_line(tmp_path):
    _interrupted_runs(tmp_path, int(os.environ.get("AKFS_STRESS_RUNS", "200")), load=True)


def test_interrupted_runs_each_end_with_one_line_and_leave_nothing(tmp_path):
    """The stress test's short version: 12 runs, each command at least twice, no load."""
    _interrupted_runs(tmp_path, 12, load=False, seed=46, latest_s=1.2)


def _interrupted_runs(
    tmp_path, wanted: int, load: bool, seed: int = 38, latest_s: float = 2.0
) -> None:
    commands = _commands(tmp_path)
    rng = random.Random(seed)
    busy_cores = _load(os.cpu_count() or 2) if load else []
    temp = tmp_path / "tmp"  # the runs' TMPDIR: their scratch folders must not outlive them
    temp.mkdir()
    interrupted, finished, wrong = 0, 0, []
    by_command: dict[str, int] = {}
    try:
        while interrupted < wanted:
            args = (commands[interrupted % len(commands)] if not load and interrupted < 2 *
                    len(commands) else rng.choice(commands))  # fmt: skip
            sig = rng.choice([signal.SIGINT, signal.SIGTERM])
            delay = rng.uniform(0.15, latest_s)  # (before ~0.1 s: Python's own start-up)
            outcome = _interrupted_run(args, sig, delay, temp)
            if outcome == "":
                outcome = _unannounced(tmp_path, batch=args[0] == "batch")
            left = _clean(tmp_path) + sorted(p.name for p in temp.iterdir())
            if outcome is None:  # it finished first (or as the signal came): not counted
                finished += 1
                continue
            interrupted += 1
            by_command[args[0]] = by_command.get(args[0], 0) + 1
            if outcome or left:
                wrong.append(f"{args[0]} {sig.name} at {delay:.2f} s: {outcome} {left}")
            for entry in temp.iterdir():
                shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    finally:
        for busy in busy_cores:
            busy.kill()
            busy.wait()
    print(f"\n{interrupted} interrupted runs ({by_command}), {finished} finished first, "
          f"{len(wrong)} wrong")  # fmt: skip
    if EXIT_TIMES:
        times = sorted(EXIT_TIMES)
        slowest = ", ".join(f"{t:.2f} s ({what})" for t, what in times[-3:][::-1])
        print(f"signal to exit: median {times[len(times) // 2][0]:.2f} s; slowest {slowest}")
        EXIT_TIMES.clear()
    assert not wrong, "\n".join(wrong)


# seconds from the signal to the exit of the interrupted runs, with the command and signal
EXIT_TIMES: list[tuple[float, str]] = []


def _interrupted_run(args: list[str], sig: signal.Signals, delay: float, temp: Path) -> str | None:
    """One run with ``sig`` to its process group after ``delay``: None if it succeeded first,
    "" if it ended as it should, else what was wrong."""
    child = subprocess.Popen(
        [sys.executable, "-m", "akfs_log", *args, "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
        start_new_session=True,  # a terminal's Ctrl-C goes to the whole process group
        env=dict(os.environ, TMPDIR=str(temp)),
    )
    time.sleep(delay)
    if child.poll() is not None:
        child.communicate()
        return None
    os.killpg(child.pid, sig)
    sent = time.monotonic()
    try:
        _, stderr = child.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        where = _dump(child.pid)
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        return f"no exit within 5 s; py-spy:\n{where}"
    took = time.monotonic() - sent
    said = [x for x in stderr.splitlines() if x.strip()]
    said = [x for x in said if not x.startswith(("     ok ", "note: "))]  # batch's log lines
    if "Traceback" in stderr:
        return f"a traceback after {time.monotonic() - sent:.1f} s: {stderr[-2000:]}"
    if child.returncode == 0 and not said:
        return None  # the signal came as it ended: a success (its output tested elsewhere)
    EXIT_TIMES.append((took, f"{args[0]} {sig.name} at {delay:.2f} s"))
    code, line = SAID[sig]
    if child.returncode != code or said != [line]:
        return f"exit {child.returncode} after {took:.1f} s, said {said}"
    return ""


def _unannounced(root: Path, batch: bool) -> str:
    """After an interrupted run: its output must not be there; of a batch, only outputs that
    its manifest lists."""
    out = root / "out"
    if not batch:
        there = [p.name for p in (out, root / "out.mcap") if p.exists()]
        return f"output left: {there}" if there else ""
    listed = set()
    if (out / "manifest.jsonl").exists():
        lines = (out / "manifest.jsonl").read_text().splitlines()
        listed = {json.loads(x)["output"] for x in lines}
    present = {str(p) for p in out.rglob("*.mcap")} if out.exists() else set()
    return (
        f"outputs without a manifest line: {sorted(present - listed)}" if present - listed else ""
    )


def _clean(root: Path) -> list[str]:
    """Removes the run's output; returns the temporaries it left (there must be none)."""
    for name in ("out", "out.mcap"):
        path = root / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    return [p.name for p in root.iterdir() if ".akfs-tmp" in p.name]
