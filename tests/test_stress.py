"""The signal loop (issue 38): commands interrupted at random moments beside a CPU load, each
ending within 5 s with its exit code and one line. ``pytest -m stress -s`` (minutes; not in the
default run). AKFS_STRESS_RUNS sets the number of interrupted runs (200).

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

pytestmark = pytest.mark.stress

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
    ]


def test_200_interrupted_runs_under_load_each_end_within_5_s_with_one_line(tmp_path):
    wanted = int(os.environ.get("AKFS_STRESS_RUNS", "200"))
    commands = _commands(tmp_path)
    rng = random.Random(38)
    load = _load(os.cpu_count() or 2)
    interrupted, finished, wrong = 0, 0, []
    try:
        while interrupted < wanted:
            args = rng.choice(commands)
            sig = rng.choice([signal.SIGINT, signal.SIGTERM])
            delay = rng.uniform(0.15, 2.0)  # (before ~0.1 s: Python's own start-up, see below)
            outcome = _interrupted_run(args, sig, delay)
            if outcome == "":
                outcome = _unannounced(tmp_path, batch=args[0] == "batch")
            left = _clean(tmp_path)
            if outcome is None:  # it finished first (or as the signal came): not counted
                finished += 1
                continue
            interrupted += 1
            if outcome or left:
                wrong.append(f"{args[0]} {sig.name} at {delay:.2f} s: {outcome} {left}")
    finally:
        for busy in load:
            busy.kill()
            busy.wait()
    print(f"\n{interrupted} interrupted runs, {finished} finished first, {len(wrong)} wrong")
    if EXIT_TIMES:
        times = sorted(EXIT_TIMES)
        print(f"signal to exit: median {times[len(times) // 2]:.2f} s, max {times[-1]:.2f} s")
    assert not wrong, "\n".join(wrong)


EXIT_TIMES: list[float] = []  # seconds from the signal to the exit, of the interrupted runs


def _interrupted_run(args: list[str], sig: signal.Signals, delay: float) -> str | None:
    """One run with ``sig`` to its process group after ``delay``: None if it succeeded first,
    "" if it ended as it should, else what was wrong."""
    child = subprocess.Popen(
        [sys.executable, "-m", "akfs_log", *args, "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
        start_new_session=True,  # a terminal's Ctrl-C goes to the whole process group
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
    if child.returncode == 0 and not said:
        return None  # the signal came as it ended: a success (its output tested elsewhere)
    EXIT_TIMES.append(took)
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
