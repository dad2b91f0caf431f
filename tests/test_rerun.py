"""The Rerun recording, read back with Rerun's own Python API (rerun.chunk.RrdReader)."""

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import read_rrd, series
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from akfs_log.cli import main
from akfs_log.converters import open_source

ENTITIES = [
    "/world/camera",
    "/world/camera/rgb",
    "/world/camera/depth",
    "/debug/warped",
    "/debug/residual",
    "/debug/ssim",
    "/debug/mask",
    "/events/keyframes",
    "/world/trajectory",
    "/metrics/error",
    "/metrics/photo_error",
    "/metrics/ssim_error",
    "/metrics/threshold",
    "/metrics/adaptive_threshold",
    "/metrics/window_mean",
    "/metrics/mask_ratio",
]


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    root = tmp_path_factory.mktemp("rr") / "walk"
    assert (
        CliRunner()
        .invoke(main, ["synth", str(root), "--frames", "40", "--size", "64x48", "--quiet"])
        .exit_code
        == 0
    )
    return root


@pytest.fixture(scope="module")
def processed(tmp_path_factory, seq):
    tmp = tmp_path_factory.mktemp("out")
    result = CliRunner().invoke(
        main,
        [
            "process",
            str(seq),
            str(tmp / "out.mcap"),
            "--quiet",
            "--rrd",
            str(tmp / "run.rrd"),
            "--rrd-points",
            "--strategy",
            "adaptive+",  # the paper's rule: it has a threshold to plot (optimal has none)
        ],
    )
    assert result.exit_code == 0, result.output
    return tmp / "out.mcap", tmp / "run.rrd"


def mcap_decisions(path):
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        for _, ch, _, msg in reader.iter_decoded_messages(
            topics=["/akfs/keyframe", "/akfs/error", "/akfs/threshold"]
        ):
            out[ch.topic].append(msg)
    return out


def test_process_recording_has_every_entity_and_matches_the_mcap(processed, seq):
    out, rrd = processed
    data = read_rrd(rrd)
    for entity in ENTITIES:
        assert entity in data, entity
    decisions = mcap_decisions(out)
    errors = decisions["/akfs/error"]
    n = len(errors)
    got = series(data["/metrics/error"])
    assert [f for f, _ in got] == list(range(n))  # one value per frame
    np.testing.assert_allclose([v for _, v in got], [e.error for e in errors], rtol=1e-6)
    np.testing.assert_allclose(
        [v for _, v in series(data["/metrics/mask_ratio"])],
        [e.mask_ratio for e in errors],
        rtol=1e-6,
    )
    thresholds = [t.threshold for t in decisions["/akfs/threshold"]]
    got_t = series(data["/metrics/threshold"])
    assert [f for f, _ in got_t] == list(range(1, n))  # none for the first frame (nothing compared)
    np.testing.assert_allclose([v for _, v in got_t], thresholds[1:], rtol=1e-6)
    keyframes = [k.frame_index for k in decisions["/akfs/keyframe"] if k.is_keyframe]
    events = data["/events/keyframes"]["TextLog:text"]
    assert len(events) == len(keyframes)
    assert sorted(f for f, _ in events) == keyframes
    assert {f"/world/keyframes/{k}" for k in keyframes} <= set(data)
    assert all(f"/world/points/{k}" in data for k in keyframes)
    poses = {f.index: f.pose for f in open_source(seq)}
    translations = data["/world/camera"]["Transform3D:translation"]
    assert len(translations) == n
    for frame, value in translations:
        np.testing.assert_allclose(np.ravel(value), poses[frame][:3, 3], atol=1e-5)
    rotations = data["/world/camera"]["Transform3D:mat3x3"]
    for frame, value in rotations:  # column-major 3x3
        np.testing.assert_allclose(np.ravel(value).reshape(3, 3).T, poses[frame][:3, :3], atol=1e-5)


def test_rerun_verifies_the_recording(processed):
    _, rrd = processed
    exe = Path(sys.executable).parent / "rerun"
    result = subprocess.run(
        [exe, "rrd", "verify", rrd], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr


def test_view_records_the_chosen_time_range(tmp_path, seq):
    rrd = tmp_path / "view.rrd"
    result = CliRunner().invoke(
        main, ["view", str(seq), "--rrd", str(rrd), "--quiet", "--from", "0.5", "--to", "1.0"]
    )
    assert result.exit_code == 0, result.output
    frames = [f for f, _ in series(read_rrd(rrd)["/metrics/error"])]
    assert frames == list(range(15, 31))  # 30 frames/s: t = 0.5 .. 1.0 s
    assert "recorded 16 frames" in result.output


def test_no_rerun_work_without_the_flags(tmp_path, seq):
    code = (
        "import sys; from akfs_log.cli import main; "
        f"main(['process', {str(seq)!r}, {str(tmp_path / 'o.mcap')!r}, '--quiet'], "
        "standalone_mode=False); print('rerun' in sys.modules)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=True
    )
    assert result.stdout.strip().splitlines()[-1] == "False"


def test_serve_web_listens_on_loopback_and_ctrl_c_exits_130(tmp_path):
    """``view --serve-web`` serves on 127.0.0.1 unless --host says otherwise, says so, and a
    Ctrl-C ends it with exit 130 and no traceback (the signal's disposition set here, so that a
    test run started in the background sees it too)."""
    import signal
    import subprocess
    import sys
    import time

    from helpers import default_signals

    from akfs_log.samples import sample_path

    cmd = [sys.executable, "-m", "akfs_log", "view", str(sample_path()), "--serve-web",
           "--strategy", "uniform", "--quiet"]  # fmt: skip
    child = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=default_signals,
    )
    try:
        first = child.stdout.readline()
        assert "serving" in first and "this machine only" in first, first
        deadline = time.monotonic() + 20
        listening = ""
        while time.monotonic() < deadline and ":9090" not in listening:
            listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
            time.sleep(0.2)
        ports = [ln for ln in listening.splitlines() if ":9090 " in ln or ":9876 " in ln]
        assert ports and all("127.0.0.1:" in ln for ln in ports), ports
        child.send_signal(signal.SIGINT)
        out, _ = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130, (child.returncode, out)
    assert "Traceback" not in out and out.strip().splitlines()[-1].startswith("error: interrupted")
    deadline = time.monotonic() + 10  # and the server it started is gone with it
    while ":9090 " in subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout:
        assert time.monotonic() < deadline, "Rerun's server outlived akfs-log view"
        time.sleep(0.2)


def test_the_rrd_is_written_atomically_and_replaced_only_with_force(tmp_path):
    """An error mid-run left a partial .rrd (and --force replaced a good one with it); an
    unrelated file at --rrd was overwritten without --force."""
    import shutil

    from click.testing import CliRunner

    from akfs_log.cli import main
    from akfs_log.samples import sample_path

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    rrd = tmp_path / "run.rrd"
    rrd.write_bytes(b"someone else's file")
    args = ["view", str(seq), "--rrd", str(rrd), "--strategy", "uniform", "--quiet"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "already exists" in result.output, result.output
    assert rrd.read_bytes() == b"someone else's file"
    assert CliRunner().invoke(main, [*args, "--force"]).exit_code == 0
    good = rrd.read_bytes()
    assert good[:4] == b"RRF2" or len(good) > 1000
    late = sorted((seq / "rgb").iterdir())[-5]
    late.write_bytes(late.read_bytes()[:40])  # a frame near the end cannot be decoded
    result = CliRunner().invoke(main, [*args, "--force"])
    assert result.exit_code == 2, result.output
    assert rrd.read_bytes() == good  # the earlier recording, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd", "seq"]  # no partial .rrd


SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "walking_160x120"


def test_the_default_strategy_records_the_plan_it_minimised(tmp_path):
    """``view`` with the default strategy (``optimal``) records what its plan minimised: every
    frame's cost (0 at a keyframe), summing stretch by stretch to the cost table's and in all to
    the plan's cost; at each keyframe what keeping it saved, and the price it was weighed with."""
    from itertools import pairwise

    from akfs_log.selection.registry import make_selector

    rrd = tmp_path / "x.rrd"
    result = CliRunner().invoke(main, ["view", str(SAMPLE), "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    frames = list(open_source(SAMPLE))
    selector = make_selector("optimal")
    plan = selector.analyse(frames, None, len(frames))
    data = read_rrd(rrd)
    cost = dict(series(data["/metrics/plan_cost"]))
    index = [f.index for f in frames]
    assert sorted(cost) == index  # every frame, once
    assert [cost[k] for k in plan.indices] == [0.0] * len(plan.indices)
    ends = [*plan.keyframes, len(frames)]
    for a, b in pairwise(ends):
        stretch = sum(cost[index[i]] for i in range(a + 1, b))
        table = selector.table.seg[a, b - a] if b < len(frames) else selector.table.tail()[a]
        assert stretch == pytest.approx(table, rel=1e-9, abs=1e-12)
    assert sum(cost.values()) == pytest.approx(plan.cost, rel=1e-9)
    assert plan.cost > 0 and len(plan.indices) >= 5
    saving = series(data["/metrics/saving"])
    expected = [
        (k, without - with_it)
        for k, (with_it, without) in zip(plan.indices, plan.savings, strict=True)
        if np.isfinite(without)
    ]
    assert [k for k, _ in saving] == [k for k, _ in expected] and len(expected) >= 3
    np.testing.assert_allclose([v for _, v in saving], [v for _, v in expected], rtol=1e-9)
    assert all(v > plan.price for _, v in saving)  # without a budget: kept where it pays
    assert series(data["/metrics/price"]) == [(k, plan.price) for k in plan.indices]
    events = sorted(data["/events/keyframes"]["TextLog:text"])
    assert [f for f, _ in events] == list(plan.indices)
    assert "the first frame" in str(events[0][1])
    assert all("saves" in str(t) or "required" in str(t) for _, t in events[1:])
    assert "/metrics/threshold" not in data or not series(data["/metrics/threshold"])


def test_a_bounded_plan_says_its_bound_and_its_worst_and_mean_frame_in_the_recording(tmp_path):
    """``view --max-frame-error``: each planned keyframe's event names the bound and the plan's
    worst and mean dropped frame, the same figures the plan reports; no frame's recorded plan
    cost passes the bound."""
    from akfs_log.selection.registry import make_selector

    rrd = tmp_path / "b.rrd"
    args = ["view", str(SAMPLE), "--rrd", str(rrd), "--max-frame-error", "0.05"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    frames = list(open_source(SAMPLE))
    plan = make_selector("optimal", max_frame_error=0.05).analyse(frames, None, len(frames))
    data = read_rrd(rrd)
    events = sorted(data["/events/keyframes"]["TextLog:text"])
    assert [f for f, _ in events] == list(plan.indices)
    said = f"bound 0.05, frame cost worst {plan.worst:.3g} mean {plan.mean:.3g}"
    assert all(said in str(t) for _, t in events[1:]) and len(events) > 2
    costs = [v for _, v in series(data["/metrics/plan_cost"])]
    assert max(costs) <= 0.05 + 1e-6 and max(costs) == pytest.approx(plan.worst, abs=1e-6)
