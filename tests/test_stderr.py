"""What reaches a user's terminal: one line per error and each warning once, with nothing that
native libraries (libjpeg, libpng, Rerun's Rust log) or vendored parsers print on their own.

These run ``akfs-log`` as a child, so that lines written to file descriptor 2 by C and Rust code
are seen as a user sees them (an in-process runner sees only Python's)."""

import json
import shutil
import subprocess
import sys

import bombs
import pytest
from helpers import default_signals
from mcap.writer import Writer

from akfs_log.samples import sample_path


def akfs(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "akfs_log", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=default_signals,
    )


def lines(text: str) -> list[str]:
    """stderr's lines, without numba's one-time cache note (a first run on a fresh machine)."""
    return [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("note:")]


@pytest.fixture
def seq(tmp_path):
    root = tmp_path / "seq"
    shutil.copytree(sample_path(), root)
    return root


def test_damaged_jpegs_give_one_warning_for_the_whole_run(seq, tmp_path):
    """libjpeg printed "Corrupt JPEG data: ..." for each damaged image, on each pass."""
    bombs.damage_jpegs(sorted((seq / "rgb").iterdir())[5:9])
    result = akfs("process", seq, tmp_path / "o.mcap", "--quiet")
    assert result.returncode == 0, result.stderr
    assert lines(result.stderr) == [
        "warning: a JPEG image is damaged (libjpeg: Corrupt JPEG data: 2 extraneous bytes before "
        "marker 0xd9); it was decoded as far as it goes, and later damaged JPEG images are not "
        "reported"
    ]


def _mcap(path, schema: bytes):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        for topic in ("/camera/color/image_raw", "/camera/depth/image_raw"):
            sid = w.register_schema("sensor_msgs/msg/Image", "ros2msg", schema)
            cid = w.register_channel(topic, "cdr", sid)
            w.add_message(cid, 1, b"\0" * 64, 1)
        w.finish()
    return path


@pytest.mark.parametrize(
    "schema, said",
    [
        (
            b"std_msgs/Header header\nfoo[bar] width\n",
            "ros2msg schema 'sensor_msgs/msg/Image' cannot be parsed (the size of array type",
        ),  # mcap_ros2's vendored parser printed "Error processing 'foo[bar] width' ..." first
        (
            b"",
            "/camera/color/image_raw: a sensor_msgs/msg/Image message has no field 'header': its "
            "schema does not define a sensor_msgs/msg/Image",
        ),  # was "unexpected AttributeError (a bug)", exit 1
    ],
)
def test_a_schema_that_cannot_work_is_one_line_and_exit_2(tmp_path, schema, said):
    path = _mcap(tmp_path / "in.mcap", schema)
    for command in (["inspect", path], ["process", path, tmp_path / "o.mcap", "--quiet"]):
        result = akfs(*command)
        assert result.returncode == 2, result.stderr
        assert len(lines(result.stderr)) == 1, result.stderr
        assert lines(result.stderr)[0].startswith(f"error: {path}"), result.stderr
        assert said in result.stderr
    assert not (tmp_path / "o.mcap").exists()


def test_an_input_named_with_dots_records_without_rerun_warnings(seq, tmp_path):
    """Rerun warned in colour ("Application ID requires migration") for the dot in the name."""
    named = tmp_path / "run.2024.01"
    seq.rename(named)
    result = akfs("process", named, tmp_path / "o.mcap", "--rrd", tmp_path / "o.rrd", "--quiet")
    assert result.returncode == 0, result.stderr
    assert lines(result.stderr) == [], result.stderr
    assert (tmp_path / "o.rrd").stat().st_size > 0


def test_a_warning_is_said_once_however_often_the_source_is_opened(seq, tmp_path):
    """The default-intrinsics warning was printed three times: once per opening of the folder."""
    (seq / "camera.json").unlink()
    result = akfs("process", seq, tmp_path / "o.mcap", "--quiet")
    assert result.returncode == 0, result.stderr
    said = lines(result.stderr)
    assert len(said) == 1 and said[0].startswith("warning: ") and "intrinsics" in said[0], said


def test_batch_says_each_warning_with_its_log_and_no_exception_names(seq, tmp_path):
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    (seq / "camera.json").unlink()
    shutil.move(seq, fleet / "noinfo")
    (fleet / "junk.mcap").write_bytes(b"junk")
    _mcap(fleet / "empty.mcap", b"")
    result = akfs("batch", fleet, "--out-dir", tmp_path / "out", "--workers", "1", "--quiet")
    assert result.returncode == 1
    said = result.stdout + result.stderr
    assert "Error:" not in said and "RoleError" not in said and "InputError" not in said, said
    warned = [ln for ln in said.splitlines() if ln.startswith("warning: ")]
    assert warned == [
        f"warning: {fleet / 'noinfo'}: noinfo: unknown dataset, using the ROS default intrinsics "
        "525, 525, 319.5, 239.5 of a 640x480 camera, scaled to the 160x120 images: 131.25, "
        "131.25, 79.5, 59.5; pass --intrinsics fx,fy,cx,cy if they are wrong"
    ], said
    manifest = {
        json.loads(x)["input"]: json.loads(x)
        for x in (tmp_path / "out" / "manifest.jsonl").read_text().splitlines()
    }
    assert manifest[str(fleet / "junk.mcap")]["error"] == "not an MCAP file (bad magic)"
    assert manifest[str(fleet / "noinfo")]["warnings"][0].startswith("noinfo: unknown dataset")
    assert "no field 'header'" in manifest[str(fleet / "empty.mcap")]["error"]


def test_a_signal_while_stderr_is_being_redirected_leaves_it_as_it_was(monkeypatch):
    """Under load, 2 of 200 interrupted runs exited 130 and said nothing: the signal came after
    fd 2 went to the filter's pipe but before anything could undo it, so the one line went into
    a pipe nobody read. The setup and the undoing hold signals; a signal then is raised once fd
    2 is back."""
    import os
    import signal

    from akfs_log.app import stderr
    from akfs_log.errors import interrupt_handler

    before = os.fstat(2)
    real_pipe, calls = os.pipe, []

    def pipe():
        calls.append(1)
        if len(calls) == 2:  # fd 2 is on the first pipe by now
            os.kill(os.getpid(), signal.SIGINT)
        return real_pipe()

    old = signal.signal(signal.SIGINT, interrupt_handler)
    monkeypatch.setattr(stderr.sys, "stderr", sys.__stderr__)  # a real fd 2 (pytest's file)
    monkeypatch.setattr(stderr.os, "pipe", pipe)
    try:
        with pytest.raises(KeyboardInterrupt), stderr.without_native_noise():
            pass
    finally:
        signal.signal(signal.SIGINT, old)
    assert len(calls) == 2
    after = os.fstat(2)
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)
