"""batch: local and Ray engines give what sequential process runs give; failures and resume."""

import json
import shutil
import signal
from pathlib import Path

import pytest
import roswriters as rw
from helpers import run
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Four small logs of two kinds: two TUM folders and two ROS 2 MCAP files (rosbags)."""
    root = tmp_path_factory.mktemp("fleet") / "logs"
    root.mkdir()
    for i, scene in enumerate(("walking", "elevator")):
        assert (
            run(
                "synth",
                root / f"tum{i}",
                "--scene",
                scene,
                "--frames",
                "25",
                "--size",
                "64x48",
                "--seed",
                i,
                "--quiet",
            ).exit_code
            == 0
        )
    for i in range(2):
        frames = [
            r.frame for r in render_frames("fast-rotation", frames=25, size=(64, 48), seed=10 + i)
        ]
        bag = rw.write_rosbag2(root / f"bag{i}", frames)
        next(bag.glob("*.mcap")).rename(root / f"ros{i}.mcap")
        for p in bag.iterdir():
            p.unlink()
        bag.rmdir()
    return root


def annotations(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        return [
            (ch.topic, m.log_time, m.data)
            for _, ch, m, msg in reader.iter_decoded_messages(
                topics=["/akfs/keyframe", "/akfs/error", "/akfs/threshold", "/akfs/mask"]
            )
        ]


def manifest(out):
    lines = []
    for raw in (out / "manifest.jsonl").read_text().splitlines():
        try:
            lines.append(json.loads(raw))
        except json.JSONDecodeError:
            assert raw.startswith('{"input": "cut')  # only the line the test cut itself
    return lines


@pytest.fixture(scope="module")
def sequential(logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("seq")
    names = {}
    for log in sorted(logs.iterdir()):
        target = out / (log.stem + ".mcap")
        assert run("process", log, target, "--quiet").exit_code == 0
        names[log.stem] = annotations(target)
    return names


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_engines_match_sequential_process_runs(tmp_path, logs, sequential, engine):
    out = tmp_path / "out"
    result = run("batch", logs, "--out-dir", out, "--engine", engine, "--workers", 2, "--quiet")
    assert result.exit_code == 0, result.output
    lines = manifest(out)
    assert len(lines) == 4 and all(line["status"] == "ok" for line in lines)
    for name, expected in sequential.items():
        assert annotations(out / f"{name}.mcap") == expected
    assert all(Path(line["output"]).parent == out for line in lines)


def test_a_corrupt_log_is_reported_and_the_others_succeed(tmp_path, logs):
    pile = tmp_path / "pile"
    pile.mkdir()
    for log in logs.iterdir():
        (pile / log.name).symlink_to(log, target_is_directory=log.is_dir())
    (pile / "corrupt.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    out = tmp_path / "out"
    result = run("batch", pile, "--out-dir", out, "--workers", 2, "--quiet")
    assert result.exit_code == 1
    lines = {Path(line["input"]).name: line for line in manifest(out)}
    assert lines["corrupt.mcap"]["status"] == "failed" and lines["corrupt.mcap"]["error"]
    assert sum(line["status"] == "ok" for line in lines.values()) == 4
    assert "failed: " in result.output and "corrupt.mcap" in result.output
    assert not (out / "corrupt.mcap").exists()


def test_resume_processes_only_what_is_missing(tmp_path, logs):
    out = tmp_path / "out"
    assert run("batch", logs, "--out-dir", out, "--workers", 2, "--quiet").exit_code == 0
    lines = manifest(out)
    # simulate an interruption after two logs: their lines and outputs remain, the rest do not
    kept, lost = lines[:2], lines[2:]
    (out / "manifest.jsonl").write_text(
        "".join(json.dumps(line) + "\n" for line in kept) + '{"input": "cut mid-li'
    )
    for line in lost:
        Path(line["output"]).unlink()
    before = {line["output"]: Path(line["output"]).stat().st_mtime_ns for line in kept}
    # what kill -9 leaves: a temporary of a log that had finished (a dead pid in its name)
    done = Path(kept[0]["output"])
    left = done.with_name(f".{done.name}.akfs-tmp-3999999-x1y2.part")
    left.write_bytes(b"partial")
    result = run("batch", logs, "--out-dir", out, "--workers", 2, "--quiet", "--resume")
    assert not left.exists()  # removed even though its log is up to date
    assert result.exit_code == 0, result.output
    status = {line["input"]: line["status"] for line in manifest(out)[2:]}
    assert sorted(status.values()) == ["ok", "ok", "skipped", "skipped"]
    assert {line["input"] for line in lost} == {k for k, v in status.items() if v == "ok"}
    for output, mtime in before.items():
        assert Path(output).stat().st_mtime_ns == mtime  # not rewritten
    assert "2 up to date" in result.output
    result = run("batch", logs, "--out-dir", out, "--quiet", "--resume")  # nothing left to do
    assert (
        "nothing to process, 4 up to date" in result.output and "0.0 frames/s" not in result.output
    )
    # an input that changed is processed again
    changed = Path(kept[0]["input"])
    target = next(changed.rglob("*.txt")) if changed.is_dir() else changed
    target.touch()
    result = run("batch", logs, "--out-dir", out, "--workers", 1, "--quiet", "--resume")
    assert result.exit_code == 0
    last = manifest(out)[-4:]  # the newest run's four lines
    assert [line["status"] for line in last].count("ok") == 1


def test_outputs_never_overwrite_inputs(tmp_path, logs):
    result = run("batch", logs / "ros0.mcap", "--out-dir", logs, "--quiet")
    assert result.exit_code == 2 and "overwrite an input" in result.output


def start_driver(tmp_path, workers, engine="local", **popen):
    """``batch`` on four copies of the shipped sample, as a real process of its own."""
    import subprocess
    import sys

    from akfs_log.samples import sample_path

    for i in range(4):
        shutil.copytree(sample_path(), tmp_path / "logs" / f"seq{i}")
    args = [
        sys.executable,
        "-m",
        "akfs_log",
        "batch",
        str(tmp_path / "logs"),
        "--out-dir",
        str(tmp_path / "out"),
        "--workers",
        str(workers),
        "--engine",
        engine,
        "--quiet",
    ]
    from helpers import default_signals

    return subprocess.Popen(args, preexec_fn=default_signals, **popen)


def test_workers_exit_when_the_driver_is_killed(tmp_path):
    """kill -9 of the driver used to leave its local workers running (re-parented, idle, ~240 MB
    each); they now watch their parent and exit."""
    import signal
    import subprocess
    import time

    driver = start_driver(tmp_path, 2, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for(lambda: len(_children(driver.pid)) >= 2, driver)  # two workers
    workers = _children(driver.pid)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    deadline = time.monotonic() + 15
    alive = workers
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = _alive(workers)
    assert not alive, f"workers still running after the driver died: {alive}"


def test_ctrl_c_to_the_driver_keeps_the_manifest_lines_of_the_logs_that_finished(tmp_path):
    import signal
    import subprocess
    import time

    manifest = tmp_path / "out" / "manifest.jsonl"
    driver = start_driver(tmp_path, 2, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: manifest.exists() and manifest.read_text().count("\n") >= 1, driver)
    workers = _children(driver.pid)
    driver.send_signal(signal.SIGINT)
    _, stderr = driver.communicate(timeout=60)
    assert driver.returncode == 130, stderr
    assert "Traceback" not in stderr
    present, listed = _announced(tmp_path / "out")  # each listed output whole, and no other
    assert present == listed and 1 <= len(listed) < 4
    # the other worker was half-way through a log: it must not go on to finish it (it did,
    # and three outputs appeared seconds after the driver had gone, without manifest lines)
    time.sleep(2)
    assert _announced(tmp_path / "out") == (present, listed)
    assert not _alive(workers)


def test_a_failed_log_leaves_no_empty_folder_and_a_name_clash_names_both_inputs(tmp_path):
    from akfs_log.samples import sample_path

    fleet = tmp_path / "fleet"
    (fleet / "sub").mkdir(parents=True)
    (fleet / "sub" / "bad.mcap").write_bytes(b"junk")
    shutil.copytree(sample_path(), fleet / "good")
    out = tmp_path / "out"
    result = run("batch", fleet, "--out-dir", out, "--workers", "1", "--quiet")
    assert result.exit_code == 1, result.output
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "good.mcap",
        "manifest.jsonl",
    ]  # the failed log's sub/ folder was left behind, empty
    (fleet / "good.mcap").write_bytes(b"")  # a file and a folder that map to one output
    result = run("batch", fleet / "good", fleet / "good.mcap", "--out-dir", out, "--quiet")
    assert result.exit_code == 2
    assert result.output.strip() == (
        f"error: {fleet / 'good'} and {fleet / 'good.mcap'} would both be written to "
        f"{out / 'good.mcap'}; give them distinct names (or process them in separate batches)"
    )


def _children(pid):
    import subprocess

    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in found.stdout.split()]


def _alive(pids):
    return [
        p
        for p in pids
        if Path(f"/proc/{p}").exists() and Path(f"/proc/{p}/stat").read_text().split()[2] != "Z"
    ]


def _cpu_ticks(pid):
    """CPU time (clock ticks, user and system) of ``pid`` and its children so far."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15)
    return total


STALL_S = 90.0  # a batch that neither finishes a log nor uses the CPU for this long is stuck


def _progressing(driver, out, condition=None):
    """Waits until ``condition()`` holds (default: the driver ended) while the batch makes
    progress: a deadline on progress, not on wall time (a loaded machine is slow, not stuck).
    Progress: a new manifest line, or CPU time used by the driver or its workers. Fails after
    :data:`STALL_S` without any, or if the driver ends before ``condition`` holds."""
    import time

    def lines():
        path = out / "manifest.jsonl"
        return path.read_text().count("\n") if path.exists() else 0

    last, since = None, time.monotonic()
    while not (condition() if condition else driver.poll() is not None):
        if condition:
            assert driver.poll() is None, driver.communicate()
        now = (lines(), _cpu_ticks(driver.pid))
        if now != last:
            last, since = now, time.monotonic()
        assert time.monotonic() - since < STALL_S, f"no progress for {STALL_S} s: {now}"
        time.sleep(0.02)


def _wait_for(condition, driver, out=None):
    _progressing(driver, out or Path("/nonexistent"), condition)


def _announced(out):
    """The outputs in ``out``, and those its manifest lists (each ok and whole)."""
    listed = set()
    if (out / "manifest.jsonl").exists():
        for line in manifest(out):
            assert line["status"] == "ok", line
            with open(line["output"], "rb") as f:
                assert make_reader(f).get_summary().statistics.message_count > 0
            listed.add(Path(line["output"]))
    present = {p for p in out.rglob("*") if p.name != "manifest.jsonl"} if out.exists() else set()
    return present, listed


@pytest.mark.parametrize(
    ("signame", "when"),
    [("SIGINT", "workers starting"), ("SIGTERM", "workers starting"), ("SIGINT", "first log done")],
)
def test_a_signal_to_the_process_group_stops_batch_with_one_line_and_nothing_unannounced(
    tmp_path, signame, when
):
    """Ctrl-C in a terminal reaches the driver and every worker (the foreground process group):
    the workers used to print a KeyboardInterrupt traceback each while importing, and the pool's
    thread an InvalidStateError; workers went on to finish logs after the driver had stopped
    (outputs without manifest lines), and a run stopped early left an empty --out-dir."""
    import os
    import signal
    import subprocess
    import time

    out = tmp_path / "out"
    driver = start_driver(
        tmp_path,
        2,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    if when == "workers starting":  # two workers exist, importing
        _wait_for(lambda: len(_children(driver.pid)) >= 2, driver)
    else:
        _wait_for(lambda: (out / "manifest.jsonl").exists(), driver)
    workers = _children(driver.pid)
    os.killpg(driver.pid, getattr(signal, signame))
    start = time.monotonic()
    _, stderr = driver.communicate(timeout=60)
    assert time.monotonic() - start < 5
    assert driver.returncode == (130 if signame == "SIGINT" else 143), stderr
    said = [x for x in stderr.splitlines() if not x.startswith("     ok ")]
    assert said == [f"error: {'interrupted' if signame == 'SIGINT' else 'terminated'}"], stderr
    present, listed = _announced(out)
    assert present == listed
    if when == "workers starting":
        # made by this run: gone unless a log was done before the signal (under load it can be)
        assert listed or not out.exists(), sorted(out.rglob("*"))
    time.sleep(2)  # no worker goes on to write a late output
    assert _announced(out) == (present, listed)
    assert not _alive(workers)


def test_a_worker_killed_by_the_kernel_fails_its_log_only(tmp_path):
    """What the OOM killer does to a worker: its log is failed, with the reason; the worker is
    replaced and the other logs are done (one dead worker used to break the whole pool)."""
    import os
    import signal
    import subprocess
    import time

    driver = start_driver(tmp_path, 2, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    _wait_for(lambda: len(_children(driver.pid)) == 2, driver)
    time.sleep(1)  # each has its first log (they are handed out at once)
    os.kill(_children(driver.pid)[0], signal.SIGKILL)
    _progressing(driver, tmp_path / "out")  # (180 s of wall time once ran out under load)
    _, stderr = driver.communicate(timeout=30)
    assert driver.returncode == 1, stderr
    lines = manifest(tmp_path / "out")
    status = sorted(line["status"] for line in lines)
    assert status == ["failed", "ok", "ok", "ok"], lines
    (failed,) = [line for line in lines if line["status"] == "failed"]
    assert failed["error"] == "its worker process was killed by SIGKILL (out of memory?)"
    assert "Traceback" not in stderr
    present, listed = _announced_ok(tmp_path / "out")
    assert present == listed and len(listed) == 3


def _announced_ok(out):
    listed = {Path(x["output"]) for x in manifest(out) if x["status"] == "ok"}
    present = {p for p in out.rglob("*") if p.name != "manifest.jsonl"}
    return present, listed


def test_an_output_that_cannot_be_put_in_place_fails_its_log_only(tmp_path):
    """Outputs are moved into place by the driver now: one that cannot be (a file where its
    folder should be) is that log's failure, not the end of the batch."""
    from akfs_log.samples import sample_path

    fleet = tmp_path / "fleet"
    shutil.copytree(sample_path(), fleet / "sub" / "seq")
    shutil.copytree(sample_path(), fleet / "top")
    out = tmp_path / "out"
    out.mkdir()
    (out / "sub").write_text("a file where the output's folder should be")
    result = run("batch", fleet, "--out-dir", out, "--workers", "1", "--quiet")
    assert result.exit_code == 1, result.output
    status = {Path(x["input"]).name: (x["status"], x["error"]) for x in manifest(out)}
    assert status["top"] == ("ok", None)
    assert status["seq"][0] == "failed"
    assert status["seq"][1].startswith(f"cannot write {out / 'sub' / 'seq.mcap'}: "), status
    assert sorted(p.name for p in out.iterdir()) == ["manifest.jsonl", "sub", "top.mcap"]


def test_an_output_committed_across_file_systems_leaves_ctrl_c_working(tmp_path, monkeypatch):
    """The driver's commit across file systems (EXDEV) copied through atomic_file, which defers
    SIGINT/SIGTERM for the rest of the command (its last step): every later Ctrl-C of the batch
    would have been dropped. It copies to a temporary and renames, signals as they were."""
    import errno
    import os
    import signal

    from akfs_log import signals
    from akfs_log.sinks import atomic

    staged, out = tmp_path / "staging" / "a.mcap", tmp_path / "out" / "a.mcap"
    staged.parent.mkdir()
    staged.write_bytes(b"finished output")
    real = os.replace

    def across(src, dst):
        if Path(src) == staged:
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", across)
    signals.unwinding_signals()  # as inside a command of the CLI
    try:
        before = signal.getsignal(signal.SIGINT)
        atomic.commit(staged, out)
        assert signal.getsignal(signal.SIGINT) is before
    finally:
        signals.command_ended()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    assert out.read_bytes() == b"finished output" and not staged.exists()
    assert sorted(p.name for p in out.parent.iterdir()) == ["a.mcap"]  # no temporary left


def test_a_signal_while_a_worker_starts_kills_it_and_nothing_is_printed(monkeypatch, capfd):
    """A Ctrl-C while the driver handed a new worker its start-up left that worker out of the
    pool's list: never killed, it said EOFError with a traceback once the driver's end of its
    connection closed. It is killed with the others, and says nothing."""
    import subprocess

    from akfs_log.app import workers

    started, real_popen, real_send = [], subprocess.Popen, workers.Connection.send

    def popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        return started[-1]

    def send(self, obj):
        if len(started) == 1 and not getattr(send, "raised", False):
            send.raised = True
            raise KeyboardInterrupt
        return real_send(self, obj)

    monkeypatch.setattr(workers.subprocess, "Popen", popen)
    monkeypatch.setattr(workers.Connection, "send", send)
    with pytest.raises(KeyboardInterrupt):
        list(workers.Pool(1, int).run(abs, [1]))
    (process,) = started
    assert process.wait(timeout=30) == -signal.SIGKILL
    assert "Traceback" not in capfd.readouterr().err


def test_on_resume_the_later_manifest_line_of_a_log_counts(tmp_path, logs):
    """A log that failed and was then redone (or done, then failed) has two lines: the later
    one says what it is now. Pinned, because an audit's injected "first line wins" passed
    every test: a `--resume` would then skip a log whose last run failed."""
    out = tmp_path / "out"
    log = logs / "tum0"
    assert run("batch", log, "--out-dir", out, "--quiet").exit_code == 0
    (done,) = manifest(out)
    failed = {**done, "status": "failed", "error": "its worker process was killed by SIGKILL"}
    path = out / "manifest.jsonl"
    path.write_text(json.dumps(done) + "\n" + json.dumps(failed) + "\n")  # done, then failed
    result = run("batch", log, "--out-dir", out, "--quiet", "--resume")
    assert result.exit_code == 0 and manifest(out)[-1]["status"] == "ok", result.output
    path.write_text(json.dumps(failed) + "\n" + json.dumps(done) + "\n")  # failed, then redone
    result = run("batch", log, "--out-dir", out, "--quiet", "--resume")
    assert result.exit_code == 0 and manifest(out)[-1]["status"] == "skipped", result.output


def test_ctrl_c_to_a_ray_batch_is_one_line_and_leaves_no_ray_behind(tmp_path):
    """The Ray engine as the local one: SIGINT to the process group once a log is done: exit
    130, "error: interrupted" alone (Ray's "Started a local Ray instance" line is no longer
    said), every output listed, and the Ray it started gone with it."""
    import os
    import signal
    import subprocess

    pytest.importorskip("ray")
    driver = start_driver(tmp_path, 2, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True, engine="ray")  # fmt: skip
    out = tmp_path / "out"
    _wait_for(lambda: (out / "manifest.jsonl").exists(), driver, out)
    ours = _descendants(driver.pid)
    os.killpg(driver.pid, signal.SIGINT)
    _, stderr = driver.communicate(timeout=60)
    said = [x for x in stderr.splitlines() if x.strip() and not x.startswith("     ok ")]
    assert driver.returncode == 130 and said == ["error: interrupted"], stderr
    present, listed = _announced(out)
    assert present == listed
    _wait_for_gone(ours)


def _descendants(pid):
    found = []
    for child in _children(pid):
        found += [child, *_descendants(child)]
    return found


def _wait_for_gone(pids, seconds=30.0):
    import time

    deadline = time.monotonic() + seconds
    while _alive(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pids), _alive(pids)
