"""Bag inputs are kept whole (every message's bytes), and a ROS 2 output is pure CDR that rosbags
reads back from the schemas embedded in the file."""

from collections import Counter, defaultdict
from pathlib import Path

import pytest
import roswriters as rw
from click.testing import CliRunner
from helpers import message_hashes
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from akfs_log.cli import main
from akfs_log.converters import open_source
from akfs_log.sinks.bag_mcap import write_bag_mcap
from akfs_log.synthetic import render_frames

AKFS = ("/akfs/keyframe", "/akfs/error", "/akfs/threshold", "/akfs/mask", "/akfs/keyframe_pose")
AKFS_PLAN = (*AKFS, "/akfs/plan")  # the default strategy (offline) adds its plan


@pytest.fixture(scope="module")
def frames():
    return [r.frame for r in render_frames("walking", frames=30, size=(64, 48), seed=2)]


@pytest.fixture(scope="module")
def bags(tmp_path_factory, frames):
    root = tmp_path_factory.mktemp("bags")
    return {
        "ros1": rw.write_rosbag1(root / "in.bag", frames),
        "rosbag2-sqlite3": rw.write_rosbag2(root / "sqlite", frames, storage="sqlite3"),
        # Humble's recorder: sqlite3 storage and no message definitions in the bag
        "rosbag2-humble": rw.write_rosbag2(root / "humble", frames, storage="humble"),
        "rosbag2-mcap": rw.write_rosbag2(root / "mcapbag", frames, storage="mcap"),
    }


def process(inp: Path, out: Path, *args: str) -> None:
    result = CliRunner().invoke(main, ["process", str(inp), str(out), "--quiet", *args])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize("kind", ["ros1", "rosbag2-sqlite3", "rosbag2-mcap"])
def test_every_message_of_a_bag_input_is_kept_byte_for_byte(tmp_path, bags, kind):
    inp, out = bags[kind], tmp_path / "out.mcap"
    process(inp, out)
    before, after = message_hashes(inp), message_hashes(out)
    assert set(before) <= set(after)
    for topic, items in before.items():
        assert after[topic] == items, topic  # same count, log times and SHA-256, in order
    assert set(after) - set(before) == set(AKFS_PLAN)
    with open(out, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        summary = reader.get_summary()
    assert profile == ("ros1" if kind == "ros1" else "ros2")
    schemas = {s.encoding for s in summary.schemas.values()}
    if kind == "ros1":  # the bag's topics stay ROS 1; the annotations are protobuf beside them
        bag_channels = [c for c in summary.channels.values() if c.topic in before]
        assert {c.message_encoding for c in bag_channels} == {"ros1"}
        assert all(c.metadata["md5sum"] for c in bag_channels)
        assert schemas == {"ros1msg", "protobuf"}
    else:
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert schemas == {"ros2msg"}


@pytest.mark.parametrize("kind", ["ros1", "rosbag2-sqlite3"])
def test_keyframes_only_on_a_bag_drops_exactly_the_non_keyframe_images(tmp_path, bags, kind):
    inp, out = bags[kind], tmp_path / "out.mcap"
    process(inp, out, "--keyframes-only", "--keyframes", "6")
    source = open_source(inp)
    before, after = message_hashes(inp), message_hashes(out)
    counts = Counter({t: len(v) for t, v in after.items()})
    for topic in (source.rgb.topic, source.depth.topic, source.calibration.topic):
        assert counts[topic] == 6, topic
        assert set(after[topic]) <= set(before[topic])
    for topic in ("/tf", "/tf_static"):
        assert after[topic] == before[topic]


@pytest.mark.parametrize("kind", ["ros1", "rosbag2-sqlite3", "rosbag2-humble", "rosbag2-mcap"])
def test_every_command_reads_the_output_of_each_storage_kind(tmp_path, bags, kind):
    """The output carries a definition for every schema, also where the bag stored none, so
    each command (and any other MCAP reader) decodes it again."""
    run = CliRunner().invoke
    out = tmp_path / "out.mcap"
    process(bags[kind], out)
    with open(out, "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    assert all(s.data.strip() for s in schemas), [s.name for s in schemas if not s.data.strip()]
    info = run(main, ["inspect", str(out), "--json"])
    assert info.exit_code == 0, info.output
    for fmt in ("tum", "nerfstudio", "colmap", "csv"):
        result = run(main, ["export", str(out), str(tmp_path / fmt), "--format", fmt, "--quiet"])
        assert result.exit_code == 0, (fmt, result.output)
    rows = (tmp_path / "csv" / "keyframes.csv").read_text().splitlines()
    assert len(rows) - 1 == len(list((tmp_path / "tum" / "rgb").iterdir())) > 0
    result = run(main, ["view", str(out), "--rrd", str(tmp_path / "v.rrd"), "--quiet"])
    assert result.exit_code == 0 and (tmp_path / "v.rrd").stat().st_size > 0, result.output
    again = tmp_path / "again.mcap"
    process(out, again)
    before, after = message_hashes(bags[kind]), message_hashes(again)
    for topic, items in before.items():
        assert after[topic] == items, topic


def test_a_ros2_output_is_pure_cdr_that_rosbags_reads_from_the_embedded_schemas(tmp_path, bags):
    out = tmp_path / "out.mcap"
    process(bags["rosbag2-sqlite3"], out)
    store = get_typestore(Stores.EMPTY)
    decoded = defaultdict(list)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            store.register(get_types_from_msg(schema.data.decode(), schema.name))
        for schema, channel, message in reader.iter_messages(topics=list(AKFS_PLAN)):
            decoded[channel.topic].append(store.deserialize_cdr(message.data, schema.name))
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types["/akfs/keyframe_pose"] == "geometry_msgs/msg/PoseStamped"
    assert types["/akfs/mask"] == "sensor_msgs/msg/CompressedImage"
    assert types["/akfs/keyframe"] == "akfs_msgs/msg/KeyframeFlag"
    flags = decoded["/akfs/keyframe"]
    assert len(flags) == 30 and flags[0].is_keyframe and flags[0].frame_index == 0
    keyframes = [f.frame_index for f in flags if f.is_keyframe]
    assert len(decoded["/akfs/keyframe_pose"]) == len(keyframes)
    assert decoded["/akfs/mask"][0].format == "png"
    assert [e.frame_index for e in decoded["/akfs/error"]] == list(range(30))
    assert types["/akfs/plan"] == "akfs_msgs/msg/PlanCost"  # read back with rosbags, by rosbags
    plan = decoded["/akfs/plan"]
    assert [p.frame_index for p in plan] == list(range(30))
    assert [p.frame_index for p in plan if p.is_keyframe] == keyframes
    assert all(p.cost == 0 for p in plan if p.is_keyframe)  # (here every frame is one)
    assert plan[0].cost_without == float("inf") and plan[0].previous_keyframe_index == -1
    pose = decoded["/akfs/keyframe_pose"][0].pose
    q = pose.orientation
    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1) < 1e-9


def test_the_real_tf_example_bags_copy_whole(tmp_path, shared_data):
    """The evo project's real ROS 1 bag and rosbag2 (sqlite3), through the copy on its own: they
    have no images for a whole ``process``."""
    for inp in (shared_data / "ros" / "tf_example.bag", shared_data / "ros" / "tf_example"):
        out = tmp_path / f"{inp.name}.mcap"
        with open(out, "wb") as stream:
            count = write_bag_mcap(inp, stream, "zstd", 1 << 20)
        before, after = message_hashes(inp), message_hashes(out)
        assert after == before and count == 518
        with open(out, "rb") as f:
            summary = make_reader(f).get_summary()
        names = {s.name for s in summary.schemas.values()}
        assert names == ({"tf2_msgs/TFMessage"} if inp.suffix else {"tf2_msgs/msg/TFMessage"})


def test_output_md_shows_the_ros2_definitions_the_writer_uses():
    from akfs_log.sinks.annotations import ROS2_DEFINITIONS

    text = (Path(__file__).parents[1] / "docs" / "OUTPUT.md").read_text()
    shown = "".join(f"# {name}\n{definition}" for name, definition in ROS2_DEFINITIONS.items())
    assert f"```text\n{shown}```" in text
