"""``--annotations-only`` (no copy) and ``--from/--to`` (a time range) on process, export, batch."""

import json

import pytest
import roswriters as rw
from click.testing import CliRunner
from helpers import message_hashes
from mcap.reader import make_reader

from akfs_log.cli import main
from akfs_log.converters import SourceOptions, open_source
from akfs_log.errors import ConfigError
from akfs_log.samples import sample_path
from akfs_log.synthetic import render_frames

AKFS = {"/akfs/keyframe", "/akfs/error", "/akfs/threshold", "/akfs/mask", "/akfs/keyframe_pose"}
# the default strategy (offline) adds its plan, and the changed regions it saw (walking people)
AKFS_PLAN = AKFS | {"/akfs/plan", "/akfs/change_mask"}


@pytest.fixture(scope="module")
def frames():  # (each module's logs of its own length and size, as tests/test_ros_outputs.py's)
    return [r.frame for r in render_frames("walking", frames=40, size=(96, 72), seed=3)]


@pytest.fixture(scope="module")
def logs(tmp_path_factory, frames):
    root = tmp_path_factory.mktemp("logs")
    return {
        "ros2-mcap": next(rw.write_rosbag2(root / "ros2", frames).glob("*.mcap")),
        "foxglove": rw.write_foxglove_mcap(root / "fox.mcap", frames),
        "rosbag2-sqlite3": rw.write_rosbag2(root / "sqlite", frames, storage="sqlite3"),
        "ros1": rw.write_rosbag1(root / "in.bag", frames),
    }


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result


def header_and_metadata(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return reader.get_header().profile, {m.name: m.metadata for m in reader.iter_metadata()}


@pytest.mark.parametrize("kind", ["ros2-mcap", "foxglove", "rosbag2-sqlite3", "ros1"])
def test_annotations_only_holds_exactly_the_annotations_of_the_full_output(tmp_path, logs, kind):
    inp = logs[kind]
    full, only = tmp_path / "full.mcap", tmp_path / "only.mcap"
    run("process", inp, full, "--quiet", "--keyframes", "5")
    run("process", inp, only, "--quiet", "--keyframes", "5", "--annotations-only")
    got, expected = message_hashes(only), message_hashes(full)
    assert set(got) == AKFS_PLAN
    for topic in AKFS_PLAN:  # same messages, same log times (the colour images'), same bytes
        assert got[topic] == expected[topic], topic
    profile, meta = header_and_metadata(only)
    assert profile == header_and_metadata(full)[0]
    assert meta["akfs"]["annotations_only"] == "true" and meta["akfs"]["keyframes"] == "5"
    assert only.stat().st_size < full.stat().st_size / 5
    rgb_times = (
        [t for t, _ in message_hashes(inp)[open_source(inp).rgb.topic]]
        if kind
        in (
            "ros2-mcap",
            "foxglove",
        )
        else None
    )
    if rgb_times is not None:
        assert [t for t, _ in got["/akfs/keyframe"]] == rgb_times


def test_annotations_only_excludes_keyframes_only(tmp_path, logs):
    result = CliRunner().invoke(
        main,
        ["process", str(logs["foxglove"]), str(tmp_path / "o.mcap"), "--annotations-only",
         "--keyframes-only"],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "--keyframes-only and --annotations-only exclude each other" in result.output
    assert not (tmp_path / "o.mcap").exists()


def stamps(path):
    return [f.timestamp_ns for f in open_source(path)]


def flags(path):
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        return [m for *_, m in reader.iter_decoded_messages(topics=["/akfs/keyframe"])]


@pytest.mark.parametrize("kind", ["foxglove", "ros1"])
def test_a_range_annotates_only_its_frames_and_keeps_the_whole_log(tmp_path, logs, kind):
    inp = logs[kind]
    all_stamps = stamps(inp)
    t0 = all_stamps[0]
    inside = [t for t in all_stamps if 0.4e9 <= t - t0 <= 0.9e9]
    assert 5 < len(inside) < len(all_stamps) - 10
    out = tmp_path / "out.mcap"
    run("process", inp, out, "--quiet", "--from", "0.4", "--to", "0.9", "--strategy", "adaptive")
    got = flags(out)
    assert [f.timestamp for f in got] == inside
    first = all_stamps.index(inside[0])  # indices are the whole log's, as in a run without it
    assert [f.frame_index for f in got] == list(range(first, first + len(inside)))
    assert got[0].is_keyframe  # the range's first frame starts the selection
    before, after = message_hashes(inp), message_hashes(out)
    for topic, items in before.items():
        assert after[topic] == items  # without --keyframes-only nothing of the log is dropped
    # absolute stamps select the same frames
    absolute = tmp_path / "abs.mcap"
    start, end = (t0 + 0.4e9) / 1e9, (t0 + 0.9e9) / 1e9
    run("process", inp, absolute, "--quiet", "--from", start, "--to", end, "--strategy", "adaptive")
    assert [f.timestamp for f in flags(absolute)] == inside


def test_keyframes_only_with_a_range_keeps_only_the_range_keyframes_images(tmp_path, logs):
    inp = logs["foxglove"]
    out = tmp_path / "out.mcap"
    run("process", inp, out, "--quiet", "--from", "0.5", "--keyframes-only", "--keyframes", "4")
    kept = [f.rgb_log_time for f in flags(out) if f.is_keyframe]
    assert len(kept) == 4
    source = open_source(inp)
    after, before = message_hashes(out), message_hashes(inp)
    assert [t for t, _ in after[source.rgb.topic]] == kept
    assert after["/tf"] == before["/tf"]  # messages other than the images are all kept


def test_export_takes_a_range(tmp_path, logs):
    out = tmp_path / "out.mcap"
    run("process", logs["foxglove"], out, "--quiet", "--keyframes", "8")
    keyframes = [f for f in flags(out) if f.is_keyframe]
    t0 = flags(out)[0].timestamp
    late = [f.frame_index for f in keyframes if f.timestamp - t0 >= 0.6e9]
    assert 0 < len(late) < 8
    run("export", out, tmp_path / "csv", "--format", "csv", "--from", "0.6", "--quiet")
    rows = (tmp_path / "csv" / "keyframes.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == late


def test_batch_takes_a_range_and_annotations_only(tmp_path, logs):
    run("batch", logs["foxglove"], "--out-dir", tmp_path / "b", "--quiet", "--annotations-only",
        "--to", "0.5", "--strategy", "adaptive")  # fmt: skip
    line = json.loads((tmp_path / "b" / "manifest.jsonl").read_text().splitlines()[-1])
    assert line["status"] == "ok"
    out = tmp_path / "b" / "fox.mcap"
    assert set(message_hashes(out)) == AKFS
    t0 = stamps(logs["foxglove"])[0]
    assert all(f.timestamp - t0 <= 0.5e9 for f in flags(out))


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"start": 3.0, "end": 1.0}, "`start` (3) is after `end` (1)"),
        ({"start": -1.0}, "`start` must be a time >= 0 s"),
        ({"end": float("nan")}, "`end` must be a time >= 0 s"),
    ],
)
def test_bad_ranges_are_refused(fields, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        SourceOptions(**fields)


def test_an_empty_range_is_an_input_error(tmp_path, logs):
    result = CliRunner().invoke(
        main, ["process", str(logs["foxglove"]), str(tmp_path / "o.mcap"), "--from", "100"]
    )
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("kind", ["foxglove", "ros1", "tum"])
def test_inspect_counts_the_frames_of_the_range_and_refuses_an_empty_one(tmp_path, logs, kind):
    """``inspect --from/--to`` reports what ``process`` with the same range would select, and an
    empty range is the same one-line input error, exit 2."""
    if kind == "tum":
        inp = sample_path()
        all_stamps = [f.timestamp_ns for f in open_source(inp)]
    else:
        inp = logs[kind]
        all_stamps = stamps(inp)
    t0 = all_stamps[0]
    inside = [t for t in all_stamps if 0.4e9 <= t - t0 <= 0.9e9]
    assert 5 < len(inside) < len(all_stamps) - 10
    info = json.loads(run("inspect", inp, "--json", "--from", "0.4", "--to", "0.9").output)
    assert info["frames"] == len(inside) and info["range"] == "from 0.4 s to 0.9 s"
    whole = json.loads(run("inspect", inp, "--json").output)
    assert whole["frames"] == len(all_stamps) and "range" not in whole
    assert whole["start_ns"] <= t0 and whole["end_ns"] >= all_stamps[-1]  # a folder's too
    rows = run("inspect", inp).output
    assert all(f" {name} " in rows for name in ("duration", "start", "end"))
    empty = CliRunner().invoke(main, ["inspect", str(inp), "--from", "100"])
    assert empty.exit_code == 2
    assert empty.output.count("\n") == 1 and "no frame in the time range --from 100" in empty.output
