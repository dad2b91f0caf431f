"""process / export / demo: the output contract, read back with third-party readers."""

import hashlib
import json
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import roswriters as rw
from click.testing import CliRunner
from helpers import annotations
from mcap.reader import make_reader
from mcapcheck import check_indexes, chunks

from akfs_log import AdaptiveSelector, ConfigError, SelectorConfig
from akfs_log.app.process import annotate, process
from akfs_log.app.specs import OutputOptions
from akfs_log.cli import main
from akfs_log.converters import open_source
from akfs_log.selection.registry import DEFAULT_STRATEGY, make_selector
from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def frames():
    return [r.frame for r in render_frames("walking", frames=40, size=(64, 48), seed=4)]


@pytest.fixture(scope="module")
def ros2_mcap(tmp_path_factory, frames):
    return next(rw.write_rosbag2(tmp_path_factory.mktemp("ros2") / "bag", frames).glob("*.mcap"))


@pytest.fixture(scope="module")
def foxglove_mcap(tmp_path_factory, frames):
    return rw.write_foxglove_mcap(tmp_path_factory.mktemp("fox") / "fox.mcap", frames)


@pytest.fixture(scope="module")
def tum_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("tum") / "seq"
    assert (
        CliRunner()
        .invoke(
            main,
            [
                "synth",
                str(root),
                "--scene",
                "walking",
                "--frames",
                "40",
                "--size",
                "64x48",
                "--seed",
                "4",
                "--quiet",
            ],
        )
        .exit_code
        == 0
    )
    return root


def default_selector():
    """What process uses without --strategy."""
    return make_selector(DEFAULT_STRATEGY)


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result


def messages(path):
    """topic -> list of (log time, sha256) of every message, read with the mcap library."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out[channel.topic].append((message.log_time, hashlib.sha256(message.data).hexdigest()))
    return out


def metadata(path):
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


@pytest.mark.parametrize("which", ["ros2_mcap", "foxglove_mcap"])
def test_mcap_input_is_kept_whole_and_annotated_with_the_decisions(request, tmp_path, which):
    inp = request.getfixturevalue(which)
    out = tmp_path / "out.mcap"
    result = run("process", inp, out, "--quiet", "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    before, after = messages(inp), messages(out)
    for topic, items in before.items():
        assert after[topic] == items  # same messages, bytes unchanged, in log-time order
    expected = default_selector().run(open_source(inp)).decisions
    got = annotations(out)
    flags = [m for _, m in got["/akfs/keyframe"]]
    assert [f.is_keyframe for f in flags] == [d.is_keyframe for d in expected]
    assert [f.frame_index for f in flags] == [d.frame_index for d in expected]
    assert [f.reason for f in flags] == [d.reason_text for d in expected]
    rgb_topic = open_source(inp).rgb.topic
    assert [t for t, _ in got["/akfs/keyframe"]] == [t for t, _ in before[rgb_topic]]
    assert [f.rgb_log_time for f in flags] == [t for t, _ in before[rgb_topic]]
    errors = [m for _, m in got["/akfs/error"]]
    np.testing.assert_allclose([e.error for e in errors], [d.error for d in expected])
    np.testing.assert_allclose([e.mask_ratio for e in errors], [d.mask_ratio for d in expected])
    thresholds = [m for _, m in got["/akfs/threshold"]]
    np.testing.assert_allclose([t.threshold for t in thresholds], [d.threshold for d in expected])
    assert len(got["/akfs/mask"]) == len(expected)
    assert len(got["/akfs/keyframe_pose"]) == sum(d.is_keyframe for d in expected)
    # the default (offline) strategy's plan: every frame's cost, each keyframe's saving
    plan = [m for _, m in got["/akfs/plan"]]
    assert [t for t, _ in got["/akfs/plan"]] == [t for t, _ in before[rgb_topic]]
    cost = {c.frame_index: c.cost for d in expected for c in d.costs}
    assert [m.frame_index for m in plan] == list(cost)
    np.testing.assert_allclose([m.cost for m in plan], list(cost.values()), rtol=1e-12)
    keys = [d.frame_index for d in expected if d.is_keyframe]
    for m in plan:
        assert m.is_keyframe == (m.frame_index in keys)
        before_it = [k for k in keys if k < m.frame_index]
        after_it = [k for k in keys if k > m.frame_index]
        assert m.previous_keyframe_index == (before_it[-1] if before_it else -1)
        assert m.next_keyframe_index == (after_it[0] if after_it else -1)
    savings = [d.saving for d in expected if d.is_keyframe]
    kept = [m for m in plan if m.is_keyframe]
    assert [m.saving for m in kept] == [s.saving for s in savings]
    assert [m.cost_without for m in kept] == [s.cost_without for s in savings]
    assert all(np.isnan(m.saving) for m in plan if not m.is_keyframe)
    meta = metadata(out)["akfs"]
    assert meta["frames"] == str(len(expected)) and meta["param.theta0"] == "0.05"
    assert float(meta["kfcr"]) == pytest.approx(
        100 * (1 - sum(d.is_keyframe for d in expected) / len(expected)), abs=1e-3
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["keyframe_indices"] == [d.frame_index for d in expected if d.is_keyframe]
    assert len(summary["keyframe_timestamps_ns"]) == len(summary["keyframe_indices"])


def test_keyframes_only_drops_exactly_the_non_keyframe_image_messages(tmp_path, ros2_mcap):
    full, small = tmp_path / "full.mcap", tmp_path / "small.mcap"
    assert run("process", ros2_mcap, full, "--quiet").exit_code == 0
    assert run("process", ros2_mcap, small, "--quiet", "--keyframes-only").exit_code == 0
    a, b = messages(full), messages(small)
    flags = [m for _, m in annotations(full)["/akfs/keyframe"]]
    keep_rgb = {f.rgb_log_time for f in flags if f.is_keyframe}
    keep_depth = {f.depth_log_time for f in flags if f.is_keyframe}
    assert b["/camera/color/image_raw"] == [
        m for m in a["/camera/color/image_raw"] if m[0] in keep_rgb
    ]
    depth = "/camera/aligned_depth_to_color/image_raw"
    assert b[depth] == [m for m in a[depth] if m[0] in keep_depth]
    assert len(b["/camera/color/camera_info"]) == len(keep_rgb)
    for topic in ("/tf", "/tf_static", "/akfs/keyframe", "/akfs/error"):
        assert b[topic] == a[topic]
    assert small.stat().st_size < full.stat().st_size


def test_reprocessing_replaces_the_annotations(tmp_path, ros2_mcap):
    once, twice = tmp_path / "once.mcap", tmp_path / "twice.mcap"
    assert run("process", ros2_mcap, once, "--quiet").exit_code == 0
    assert run("process", once, twice, "--quiet").exit_code == 0
    assert messages(once) == messages(twice)
    with open(twice, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = [c.topic for c in summary.channels.values()]
    assert len(topics) == len(set(topics))
    assert list(metadata(twice)).count("akfs") == 1


def test_tum_input_gets_the_convert_channels_and_skipped_frames_are_flagged(tmp_path, tum_folder):
    seq = tmp_path / "seq"
    shutil.copytree(tum_folder, seq)
    gt = (seq / "groundtruth.txt").read_text().splitlines()
    rgb = [line.split()[0] for line in (seq / "rgb.txt").read_text().splitlines()[3:]]
    # a ground-truth hole of > 0.1 s around frames 10..14
    lo, hi = float(rgb[10]) - 0.01, float(rgb[14]) + 0.01
    kept = gt[:3] + [line for line in gt[3:] if not lo < float(line.split()[0]) < hi]
    (seq / "groundtruth.txt").write_text("\n".join(kept) + "\n")
    out = tmp_path / "out.mcap"
    assert run("process", seq, out, "--quiet").exit_code == 0
    msgs = messages(out)
    assert {"/camera/rgb", "/camera/depth", "/camera/calibration", "/tf"} <= set(msgs)
    flags = [m for _, m in annotations(out)["/akfs/keyframe"]]
    skipped = [f for f in flags if f.reason.startswith("skipped")]
    assert len(skipped) == 5 and all(not f.is_keyframe and f.frame_index == -1 for f in skipped)
    assert len(msgs["/camera/rgb"]) == 35
    assert json.loads(metadata(out)["akfs"]["skipped_by_reason"]) == {"ground-truth gap": 5}


@pytest.mark.parametrize(
    "which, options", [("foxglove_mcap", []), ("ros2_mcap", ["--compression", "none"])]
)
def test_chunks_already_compressed_as_asked_are_copied_unchanged(request, tmp_path, which, options):
    """The fast copy: the input's chunks (compressed bytes and all) are in the output as they
    are, the annotations in chunks between them, and the result equals the message-by-message
    copy (forced here by asking for another compression) message for message."""
    inp = request.getfixturevalue(which)
    out, rewritten = tmp_path / "out.mcap", tmp_path / "rewritten.mcap"
    assert run("process", inp, out, "--quiet", *options).exit_code == 0
    other = "lz4" if options == [] else "zstd"
    assert run("process", inp, rewritten, "--quiet", "--compression", other).exit_code == 0
    kept = [(c.compression, c.uncompressed_crc, c.data) for c in chunks(out)]
    for c in chunks(inp):
        assert (c.compression, c.uncompressed_crc, c.data) in kept
    assert not any(c.data in {k[2] for k in kept} for c in chunks(rewritten))
    check_indexes(out)
    check_indexes(rewritten)
    assert messages(out) == messages(rewritten)
    assert metadata(out)["akfs"] == metadata(rewritten)["akfs"]


@pytest.fixture(scope="module")
def rerun_exe(tmp_path_factory):
    exe = Path(sys.executable).parent / "rerun"
    env = {
        "XDG_CONFIG_HOME": str(tmp_path_factory.mktemp("cfg")),
        "XDG_DATA_HOME": str(tmp_path_factory.mktemp("data")),
        "PATH": "/usr/bin:/bin",
    }
    subprocess.run([exe, "analytics", "disable"], env=env, check=True, capture_output=True)
    return exe, env


@pytest.mark.parametrize("which", ["ros2_mcap", "foxglove_mcap", "tum_folder"])
def test_rerun_converts_every_output(request, tmp_path, rerun_exe, which):
    out = tmp_path / "out.mcap"
    assert run("process", request.getfixturevalue(which), out, "--quiet").exit_code == 0
    exe, env = rerun_exe
    result = subprocess.run(
        [exe, "mcap", "convert", out, "-o", tmp_path / "x.rrd"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "/akfs/keyframe" in result.stderr and "/akfs/mask" in result.stderr


def test_an_error_mid_write_leaves_no_output_and_an_old_one_untouched(tmp_path, ros2_mcap):
    out = tmp_path / "out.mcap"

    def boom(*_):
        raise RuntimeError("simulated failure after writing")

    with pytest.raises(RuntimeError):
        annotate(
            ros2_mcap,
            OutputOptions(out),
            open_source(ros2_mcap),
            make_selector("adaptive"),
            before_rename=boom,
        )
    assert not out.exists() and not list(tmp_path.iterdir())
    out.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        annotate(
            ros2_mcap,
            OutputOptions(out, force=True),
            open_source(ros2_mcap),
            make_selector("adaptive"),
            before_rename=boom,
        )
    assert out.read_bytes() == b"old" and list(tmp_path.iterdir()) == [out]


def test_existing_output_needs_force_and_output_cannot_be_the_input(tmp_path, ros2_mcap):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"old")
    result = run("process", ros2_mcap, out, "--quiet")
    assert result.exit_code == 2 and "--force" in result.output
    assert out.read_bytes() == b"old"
    assert run("process", ros2_mcap, out, "--quiet", "--force").exit_code == 0
    result = run("process", out, out, "--quiet", "--force")
    assert result.exit_code == 2 and "is the input" in result.output
    with pytest.raises(ConfigError):
        process(out, OutputOptions(out, force=True))


def test_export_round_trip(tmp_path, tum_folder):
    out = tmp_path / "out.mcap"
    assert run("process", tum_folder, out, "--quiet").exit_code == 0
    result = run("export", out, tmp_path / "kf", "--quiet")
    assert result.exit_code == 0, result.output
    flags = [m for _, m in annotations(out)["/akfs/keyframe"] if m.is_keyframe]
    exported = list(open_source(tmp_path / "kf"))
    originals = {f.timestamp_ns: f for f in open_source(tum_folder)}
    assert [f.timestamp_ns for f in exported] == [f.timestamp for f in flags]
    for f in exported:
        o = originals[f.timestamp_ns]
        np.testing.assert_array_equal(f.rgb, o.rgb)
        np.testing.assert_allclose(f.depth, o.depth, atol=0.5 / 5000)
        np.testing.assert_allclose(f.pose, o.pose, atol=1e-6)
        assert f.camera == o.camera

    # associations.txt pairs each colour image with its depth map, as TUM's associate.py does
    def rows(name):
        text = (tmp_path / "kf" / name).read_text().splitlines()
        return [ln.split() for ln in text if ln and not ln.startswith("#")]

    pairs = [[*c, *d] for c, d in zip(rows("rgb.txt"), rows("depth.txt"), strict=True)]
    assert rows("associations.txt") == pairs and len(pairs) == len(exported)
    assert all(p[1] == f"rgb/{p[0]}.png" and p[3] == f"depth/{p[2]}.png" for p in pairs)
    # the exported folder processes again: every frame of it differs from its predecessor
    again = tmp_path / "again.mcap"
    assert run("process", tmp_path / "kf", again, "--quiet").exit_code == 0
    assert len(annotations(again)["/akfs/keyframe"]) == len(exported)


def test_demo_writes_demo_out(tmp_path):
    result = run("demo", "--quiet", "--out-dir", tmp_path / "demo-out")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "demo-out" / "summary.json").read_text())
    assert summary["frames"] == 120 and summary["keyframes"] >= 2
    assert (tmp_path / "demo-out" / "walking_160x120.annotated.mcap").exists()
    assert "akfs-log export" in result.output


def test_selector_options_reach_the_selector(tmp_path, ros2_mcap):
    out = tmp_path / "out.mcap"
    assert (
        run(
            "process", ros2_mcap, out, "--quiet", "--theta0", "0.5", "--strategy", "adaptive"
        ).exit_code
        == 0
    )
    flags = [m for _, m in annotations(out)["/akfs/keyframe"]]
    assert sum(f.is_keyframe for f in flags) == 1  # nothing beats 0.5
    assert metadata(out)["akfs"]["param.theta0"] == "0.5"
    assert metadata(out)["akfs"]["strategy"] == "adaptive"
    expected = AdaptiveSelector(SelectorConfig(theta0=0.5)).run(open_source(ros2_mcap))
    assert [f.is_keyframe for f in flags] == [d.is_keyframe for d in expected.decisions]


@pytest.mark.parametrize("strategy", ["uniform", "overlap", "adaptive+"])
def test_process_with_other_strategies_and_a_target_kfcr(tmp_path, tum_folder, strategy):
    out = tmp_path / "out.mcap"
    result = run(
        "process",
        tum_folder,
        out,
        "--quiet",
        "--strategy",
        strategy,
        "--target-kfcr",
        "75",
        "--summary",
        tmp_path / "s.json",
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["strategy"] == strategy
    meta = metadata(out)["akfs"]
    assert meta["strategy"] == strategy
    flags = [m for _, m in annotations(out)["/akfs/keyframe"]]
    assert sum(f.is_keyframe for f in flags) == summary["keyframes"]
    if strategy == "uniform":
        assert summary["keyframes"] == 10  # 25 % of 40 frames
        assert meta["param.n"] == "4"
    has_masks = len(annotations(out)["/akfs/mask"]) > 0
    assert has_masks == (strategy != "uniform")  # only strategies that warp have a mask


def test_guard_options_need_adaptive_plus(tmp_path, tum_folder):
    result = run(
        "process",
        tum_folder,
        tmp_path / "o.mcap",
        "--quiet",
        "--min-overlap",
        "0.3",
        "--strategy",
        "adaptive",
    )
    assert result.exit_code == 2 and "adaptive+" in result.output
    result = run("process", tum_folder, tmp_path / "o.mcap", "--quiet", "--min-overlap", "0.3")
    assert result.exit_code == 2 and "adaptive+" in result.output  # not of the default, optimal
    args = ("--min-overlap", "0.3", "--strategy", "adaptive+")
    assert run("process", tum_folder, tmp_path / "o.mcap", "--quiet", *args).exit_code == 0


@pytest.mark.parametrize(
    "budget, expected", [(("--keyframes", "7"), 7), (("--target-kfcr", "90"), 4)]
)
def test_the_default_strategy_meets_a_budget_exactly(tmp_path, tum_folder, budget, expected):
    out = tmp_path / "out.mcap"
    summary = tmp_path / "s.json"
    result = run("process", tum_folder, out, "--quiet", *budget, "--summary", summary)
    assert result.exit_code == 0, result.output
    data = json.loads(summary.read_text())
    assert data["strategy"] == DEFAULT_STRATEGY == "optimal"
    assert data["keyframes"] == expected  # 40 frames: 7, and 10 % of 40
    flags = [m for _, m in annotations(out)["/akfs/keyframe"]]
    assert sum(f.is_keyframe for f in flags) == expected
    assert flags[0].is_keyframe and flags[0].reason == "first"
    assert {f.reason.split(" (")[0] for f in flags[1:]} <= {"planned", "below-threshold"}
    meta = metadata(out)["akfs"]
    assert float(meta["param.price"]) > 0 and int(meta["param.max_gap_frames"]) >= 40 / expected


@pytest.mark.parametrize("which", ["ros2_mcap", "foxglove_mcap"])
def test_the_default_strategy_decodes_an_mcap_once(request, tmp_path, monkeypatch, which):
    """The analysis pass keeps its analysis-scale frames for the selection pass (app/replay.py):
    every colour image is decoded once, and the output is byte for byte what two decoding passes
    give (the frames read again from the log, as with a Rerun recording or a folder input)."""
    from akfs_log.app import process as app
    from akfs_log.converters.images import decode as decoders

    inp = request.getfixturevalue(which)
    n = sum(1 for _ in open_source(inp))
    calls = []
    decode = decoders.decode_color
    monkeypatch.setattr(decoders, "decode_color", lambda *a: calls.append(1) or decode(*a))
    once, twice = tmp_path / "once.mcap", tmp_path / "twice.mcap"
    assert run("process", inp, once, "--quiet", "--keyframes", "6").exit_code == 0
    assert len(calls) == n
    monkeypatch.setattr(app, "_analysis_spool", lambda *a: app.nullcontext())
    calls.clear()
    assert run("process", inp, twice, "--quiet", "--keyframes", "6").exit_code == 0
    assert len(calls) == 2 * n
    assert once.read_bytes() == twice.read_bytes()


def test_an_uncompressed_input_stays_uncompressed_by_default(tmp_path, ros2_mcap):
    """rosbags writes uncompressed chunks, as ``ros2 bag record`` does: `--compression input`
    (the default) copies them as they are in process, and keeps them uncompressed in convert."""
    assert {c.compression for c in chunks(ros2_mcap)} == {""}
    out, converted = tmp_path / "out.mcap", tmp_path / "convert.mcap"
    assert run("process", ros2_mcap, out, "--quiet").exit_code == 0
    assert {c.compression for c in chunks(out)} == {""}
    kept = {c.data for c in chunks(out)}
    assert all(c.data in kept for c in chunks(ros2_mcap))
    assert run("convert", ros2_mcap, converted, "--quiet").exit_code == 0
    assert {c.compression for c in chunks(converted)} == {""}
    zstd = tmp_path / "zstd.mcap"
    assert run("process", ros2_mcap, zstd, "--quiet", "--compression", "zstd").exit_code == 0
    assert {c.compression for c in chunks(zstd)} == {"zstd"}


def test_a_bound_on_a_frame_s_error_sets_the_count_and_is_said_and_recorded(tmp_path):
    """``--max-frame-error``: the fewest keyframes with which no dropped frame's predicted error
    passes the bound; the summary (words and JSON), the metadata and each planned keyframe's
    reason say the plan's worst and mean frame cost. With a budget it is exit 2, one line."""
    sample = Path(__file__).resolve().parents[1] / "samples" / "walking_160x120"
    out, summary = tmp_path / "out.mcap", tmp_path / "summary.json"
    result = run("process", sample, out, "--max-frame-error", "0.05", "--summary", summary)
    assert result.exit_code == 0, result.output
    cost = json.loads(summary.read_text())["frame_cost"]
    assert 0 < cost["mean"] <= cost["worst"] <= 0.05 and cost["bound"] == 0.05
    assert f"frame cost  worst {cost['worst']:.4g}, mean {cost['mean']:.4g} (at most 0.05" in (
        result.output
    )
    meta = metadata(out)["akfs"]
    assert float(meta["param.worst_frame_cost"]) == pytest.approx(cost["worst"], rel=1e-12)
    assert float(meta["param.max_frame_error"]) == 0.05
    looser = run("process", sample, tmp_path / "b.mcap", "--max-frame-error", "0.07")
    assert looser.exit_code == 0
    counts = [int(m["keyframes"]) for m in (meta, metadata(tmp_path / "b.mcap")["akfs"])]
    assert counts[0] > counts[1] > 1  # a looser bound, fewer keyframes
    reasons = [m.reason for _, m in annotations(out)["/akfs/keyframe"] if "planned" in m.reason]
    assert reasons and all("bound 0.05, frame cost worst" in r for r in reasons)
    both = run(
        "process", sample, tmp_path / "c.mcap", "--max-frame-error", "0.05", "--keyframes", "5"
    )
    assert both.exit_code == 2 and not (tmp_path / "c.mcap").exists()
    assert both.output.strip().splitlines() == [
        "error: --max-frame-error and a keyframe budget (--keyframes, --target-kfcr) are "
        "alternatives: the bound sets the count; give one"
    ]
