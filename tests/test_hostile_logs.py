"""Hostile and broken logs of the second outside trial (issue 38): each defect class and each
decided case as the test that failed before its fix (inflation wherever it happens, TF depth and
order, links inside inputs, bad input said as a bug, one line, late signals). The table of them
run as a user runs them: ``python tests/bench/hardening_38.py``."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from helpers import digest, refused, run

from akfs_log.samples import sample_path


def test_tf_out_of_order_is_sorted_once_and_the_last_of_a_repeated_stamp_wins():
    """250k transforms in one /tf message with decreasing stamps took 112 s (an insertion
    each); now appended and sorted once before the next lookup: the same answers as in order."""
    import numpy as np

    from akfs_log.converters.roslike.tf import TfBuffer

    forward, backward = TfBuffer(), TfBuffer()
    stamps = list(range(0, 200_000 * 1000, 1000))
    for buffer, order in ((forward, stamps), (backward, stamps[::-1])):
        for s in order:
            buffer.add("map", "cam", s, (s * 1e-9, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    backward.add("map", "cam", 5000, (7.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # again: it wins
    for s in (0, 1500, 5000, 123_456_789, stamps[-1]):
        a, b = forward.lookup("map", "cam", s), backward.lookup("map", "cam", s)
        if s == 5000:
            assert b[0, 3] == 7.0
        else:
            np.testing.assert_array_equal(a, b)


def _tf_bag(path, frames, extra):
    """A robot's rosbag2 (roswriters) with the ``extra`` messages (topic, type, log time, msg
    built from rosbags' typestore ``msgs``) added: ``extra(msgs, t0)``."""
    import roswriters as rw
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    items = rw.robot_messages(frames, msgs) + extra(msgs, frames[0].timestamp_ns)
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, sorted(items, key=lambda item: item[2]))
    return path


def write_deep_tf(path, frames, depth):
    """Static frames d0 .. d<depth - 1> between base_link and camera_link."""
    import roswriters as rw

    def extra(msgs, t0):
        deep = [(t0, "base_link" if i == 0 else f"d{i - 1}", f"d{i}", np.eye(4))
                for i in range(depth)]  # fmt: skip
        deep.append((t0, f"d{depth - 1}", "camera_link", rw.T_BASE_LINK))  # below them all
        return [("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 500, msgs.tf(deep))]

    return _tf_bag(path, frames, extra)


def write_tf_burst(path, frames, n):
    """One /tf message of ``n`` transforms of another frame with decreasing stamps."""

    def extra(msgs, t0):
        burst = [(t0 + (n - k) * 1000, "map", "other", np.eye(4)) for k in range(n)]
        return [("/tf", "tf2_msgs/msg/TFMessage", t0 - 400, msgs.tf(burst))]

    return _tf_bag(path, frames, extra)


def test_a_tf_chain_deeper_than_tf2_allows_is_refused_in_one_line(tmp_path):
    """A static chain of 2,000 frames above the camera took 9 s (10,000: 81 s): the chain walk
    was quadratic. Now linear, and a chain deeper than tf2's MAX_GRAPH_DEPTH (1000) is bad input,
    said in one line."""
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    bag = write_deep_tf(tmp_path / "deep", frames, 2000)
    refused(run("process", bag, tmp_path / "out.mcap"), "deeper than 1000 frames")


def _small_rosbag2(path):
    import roswriters as rw

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    return rw.write_rosbag2(path, frames)


def test_a_file_compressed_bag_whose_file_is_not_zstd_is_bad_input(tmp_path):
    """compression_mode file on a storage file that is not zstd: "unexpected ZstdError ... (a
    bug)", exit 1; it is a damaged bag."""
    bag = _small_rosbag2(tmp_path / "bag")
    (storage,) = bag.glob("*.mcap")
    storage.rename(storage.with_name(storage.name + ".zstd"))
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace("compression_mode: ''", "compression_mode: file")
    text = text.replace("compression_format: ''", "compression_format: zstd")
    meta.write_text(text.replace(f"- {storage.name}\n", f"- {storage.name}.zstd\n"))
    for command in ("inspect", "process"):
        args = [command, bag] + ([tmp_path / "out.mcap"] if command == "process" else [])
        refused(run(*args), "does not decompress as the zstd its metadata says")
    assert not (tmp_path / "out.mcap").exists()


def test_a_start_time_past_the_years_a_date_holds_is_shown_not_a_crash(tmp_path):
    """starting_time 2^70 ns with an empty topic: "year 39381 is out of range", exit 1."""
    bag = _small_rosbag2(tmp_path / "bag")
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    start = text.split("starting_time:\n    nanoseconds_since_epoch: ")[1].split("\n")[0]
    text = text.replace(f"nanoseconds_since_epoch: {start}", f"nanoseconds_since_epoch: {2**70}")
    empty = (
        "  - message_count: 0\n    topic_metadata:\n      name: /empty\n"
        "      offered_qos_profiles: []\n      serialization_format: cdr\n"
        "      type: std_msgs/msg/String\n      type_description_hash: ''\n"
    )
    meta.write_text(
        text.replace("  topics_with_message_count:\n", "  topics_with_message_count:\n" + empty)
    )
    result = run("inspect", bag)
    assert "unexpected" not in result.output and "Traceback" not in result.output, result.output
    assert result.exit_code in (0, 2), result.output
    # the empty topic's span was the metadata's, 2^70 ns: "duration 327469894 h 38 min"
    assert "327469894 h" not in result.output and " duration            0.1 s" in result.output


def test_a_span_no_robot_records_is_said_to_be_wrong():
    from akfs_log.app.convert import inspect_rows

    year = 365.25 * 86400 * 10**9
    rows = dict(inspect_rows({"size_bytes": 10, "start_ns": 0, "end_ns": int(20 * year)}))
    assert rows["duration"].endswith(
        "(more than ten years: the log's stamps or metadata are wrong)"
    )
    assert dict(inspect_rows({"size_bytes": 10, "start_ns": 0, "end_ns": 10**9}))["duration"] == (
        "1.0 s"
    )


def _unaligned_with(tmp_path, change):
    """A realsense-unaligned log (depth from its own camera) written again as a rosbag2, each
    message through ``change(topic, message)`` (deserialised with rosbags)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores, get_typestore

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.drivers import DriverLog, write_driver_log

    renderer = Renderer(build_scene("static", 4), kinect_camera(64, 48))
    log = write_driver_log(renderer, tmp_path / "u.mcap", DriverLog("realsense-unaligned"), 0)
    store = get_typestore(Stores.ROS2_HUMBLE)
    bag = tmp_path / "bag"
    with open(log, "rb") as f, Ros2Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        reader = make_reader(f)
        summary = reader.get_summary()
        conns = {}
        for _, channel, message in reader.iter_messages(log_time_order=True):
            typ = summary.schemas[channel.schema_id].name
            msg = store.deserialize_cdr(message.data, typ)
            change(channel.topic, msg)
            if channel.topic not in conns:
                conns[channel.topic] = w.add_connection(channel.topic, typ, typestore=store)
            w.write(conns[channel.topic], message.log_time, bytes(store.serialize_cdr(msg, typ)))
    return bag


@pytest.mark.parametrize("coefficients", [1, 3, 100])
def test_depth_camera_info_with_a_distortion_no_model_has_is_bad_input(tmp_path, coefficients):
    """A depth camera info whose D has 1 or 3 entries: a multi-line OpenCV assertion, exit 1;
    100 entries: accepted (the first 5 taken). Now each is one line, exit 2."""

    def change(topic, msg):
        if topic.endswith("depth/camera_info"):
            msg.d = np.full(coefficients, 0.01)

    bag = _unaligned_with(tmp_path, change)
    refused(run("process", bag, tmp_path / "out.mcap"), f"has {coefficients} distortion")


@pytest.mark.parametrize(
    ("entry", "value", "said"),
    [
        (0, 1e-300, "camera fx = 1e-300 px is no focal length"),
        (0, 1e300, "camera fx = 1e+300 px is no focal length"),
        (4, 1e-300, "camera fy = 1e-300 px is no focal length"),
        (2, 1e300, "camera cx = 1e+300 px is no principal point"),
        (5, -1e6, "camera cy = -1e+06 px is no principal point"),
    ],
)
def test_colour_intrinsics_no_camera_has_are_one_line_naming_the_file_and_topic(
    tmp_path, entry, value, said
):
    """A colour camera info with fx = 1e-300 passed with numpy's divide-by-zero warnings (exit
    0); fx or cx = 1e300 were accepted silently. Now each is refused by the bounds relative to
    the image (akfs_log.frames.FOCAL_RANGE), one line naming the file and topic, exit 2."""

    def change(topic, msg):
        if topic.endswith("color/camera_info"):
            k = np.array(msg.k, np.float64)
            k[entry] = value
            msg.k = k

    bag = _unaligned_with(tmp_path, change)
    result = run("process", bag, tmp_path / "out.mcap")
    refused(result, said, "color/camera_info")
    assert str(bag) in result.output


@pytest.mark.parametrize(
    "change",
    [
        lambda text: "rosbag2_bagfile_information:\n  version: 9\n   bad: [\n",
        lambda text: text.replace(
            "offered_qos_profiles: []",
            'offered_qos_profiles: "- !!python/object: x\\n  - {{{ garbage"',
            1,
        ),
    ],
    ids=["invalid-metadata", "garbage-qos"],
)
def test_a_yaml_error_in_a_bag_s_metadata_is_one_line(tmp_path, change):
    """An invalid metadata.yaml or garbage in offered_qos_profiles: YAML's message spans four
    lines (the line, a caret under the column); said in one."""
    bag = _small_rosbag2(tmp_path / "bag")
    meta = bag / "metadata.yaml"
    meta.write_text(change(meta.read_text()))
    refused(run("inspect", bag), "not a readable ROS bag", "YAML")


def test_a_depth_camera_1e200_m_from_the_colour_camera_is_bad_input_not_warnings(tmp_path):
    """A depth camera TF translation of 1e200: ~8 numpy RuntimeWarning lines with source code,
    every registered depth pixel lost and nothing said. Now one line, exit 2."""

    def change(topic, msg):
        if topic == "/tf_static":
            for t in msg.transforms:
                if t.child_frame_id.endswith("depth_optical_frame"):
                    t.transform.translation.x = 1e200

    bag = _unaligned_with(tmp_path, change)
    refused(run("process", bag, tmp_path / "out.mcap"), "from the colour camera by its transform")


@pytest.mark.parametrize("made", ["folder", "file"])
def test_a_folder_output_made_by_another_run_meanwhile_is_not_replaced(tmp_path, made):
    """Two exports into one new DIR at once, without --force: both exited 0 and one replaced
    the other's folder. Now the second to finish fails with the claim error, the first's stays."""
    from akfs_log.errors import ConfigError
    from akfs_log.sinks.atomic import MARKER, atomic_dir

    out = tmp_path / "DIR"
    with pytest.raises(ConfigError, match="written by another run"), atomic_dir(out) as tmp:
        (tmp / "mine.txt").write_text("this run")
        if made == "folder":  # the other run's, finished first
            out.mkdir()
            (out / MARKER).write_text("akfs-log export\n")
            (out / "theirs.txt").write_text("the other run")
        else:
            out.write_text("a file")
    if made == "folder":
        assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "theirs.txt"])
    else:
        assert out.read_text() == "a file"
    assert [p.name for p in tmp_path.iterdir()] == ["DIR"]  # no temporary left


@pytest.mark.parametrize("linked", ["storage", "groundtruth"])
def test_an_output_never_replaces_what_a_link_inside_an_input_points_to(tmp_path, linked):
    """OUT the file a bag's storage file or a TUM folder's groundtruth.txt links to: process,
    convert and --summary exited 0 with --force and replaced the input's data."""
    import shutil

    if linked == "storage":
        bag = _small_rosbag2(tmp_path / "bag")
        (storage,) = bag.glob("*.mcap")
        target = tmp_path / "elsewhere.mcap"
        shutil.move(storage, target)
        storage.symlink_to(target)
        source = bag
    else:
        source = tmp_path / "seq"
        shutil.copytree(sample_path(), source)
        target = tmp_path / "elsewhere.txt"
        shutil.move(source / "groundtruth.txt", target)
        (source / "groundtruth.txt").symlink_to(target)
    before = digest(target)
    for args in (
        ("process", source, target, "--force"),
        ("convert", source, target, "--force"),
        ("process", source, tmp_path / "o.mcap", "--force", "--summary", target),
    ):
        refused(run(*args), "is the input")
        assert digest(target) == before


def test_an_rvl_stream_padded_with_zeros_decodes_in_bounded_memory():
    """An honest 160x120 size and a valid RVL stream padded with 16 MiB of zeros (< 600 KB on
    disk once compressed): 604 MB to 2 GB. The padding is not decoded: the same image, and the
    decoder's peak allocation stays small."""
    import tracemalloc

    from transport_oracle import rvl_compress

    from akfs_log.converters.images.transports import RVL_SIZE, rvl_image

    rng = np.random.default_rng(3)
    depth = rng.integers(500, 5000, (120, 160)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0
    honest = RVL_SIZE.pack(160, 120) + rvl_compress(depth)
    tracemalloc.start()
    try:
        got = rvl_image(honest + bytes(16 << 20), "test")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(got, depth)
    assert peak < 64 << 20, peak  # the padded bytes themselves are 16 MiB


def test_a_stale_record_length_before_a_chunk_does_not_skip_the_inflation_check(tmp_path):
    """A lengthened topic with its record length left stale ended the walk of the data section
    before the chunk, so its check never ran: inspect exit 0 at 6.2 GB. The summary's chunk
    index is checked too (the indexed readers go by it); and export checks before it reads."""
    import bombs

    path = bombs.indexed_zstd_bomb(tmp_path / "stale.mcap", 4 << 30)
    assert path.stat().st_size < 200_000
    for args in (("inspect", path), ("process", path, tmp_path / "o.mcap"),
                 ("export", path, tmp_path / "dir")):  # fmt: skip
        refused(run(*args), "would inflate to 4096 MiB")
    assert not (tmp_path / "o.mcap").exists() and not (tmp_path / "dir").exists()


def test_a_stale_record_length_in_a_file_without_a_summary_is_damage_said_as_such(tmp_path):
    """With no summary the index check never applied: ``mcap``'s stream reader reads the
    channel by its fields, past its stale length, and on into the chunk (inspect exit 0 at
    6,200 MiB). A record shorter than its fields is refused as damage, naming the record."""
    import bombs

    path = bombs.indexed_zstd_bomb(tmp_path / "stale.mcap", 4 << 30, summary=False)
    for args in (("inspect", path), ("process", path, tmp_path / "o.mcap"),
                 ("export", path, tmp_path / "dir")):  # fmt: skip
        refused(run(*args), "damaged: the channel record at byte 65 says it is 34 bytes long")
    assert not (tmp_path / "o.mcap").exists() and not (tmp_path / "dir").exists()


def test_the_metadata_of_a_log_without_a_summary_is_found_without_inflating_its_chunks(tmp_path):
    """Every command that reads an MCAP first looks for the metadata record ``process`` writes;
    in a file without a summary ``mcap``'s reader found it by decompressing every chunk on the
    way: 8.5 GB and 28 s for a 4 GiB zstd bomb before the chunk check refused it, and, under a
    cap, its MemoryError hid the record. The record is found by the record headers alone,
    past the bomb, in a child limited to 1 GiB of address space."""
    import resource
    import struct
    import subprocess
    import sys

    import bombs

    path = bombs.zstd_chunk_mcap(tmp_path / "b.mcap", 4 << 30)
    data = path.read_bytes()
    entries = bombs._string("annotations_only") + bombs._string("true")
    meta = bombs.record(0x0C, bombs._string("akfs") + struct.pack("<I", len(entries)) + entries)
    at = len(data) - len(bombs.MAGIC) - (9 + 20) - (9 + 4)  # before DataEnd and the footer
    path.write_bytes(data[:at] + meta + data[at:])

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))

    code = (
        "import sys; from akfs_log.app.reread import processed_metadata as m; print(m(sys.argv[1]))"
    )
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, preexec_fn=limit, timeout=60)  # fmt: skip
    assert done.stdout.strip() == "{'annotations_only': 'true'}", done.stdout + done.stderr
    # a real output whose summary was cut off reads as the whole file does
    from akfs_log.app.reread import processed_metadata

    out = tmp_path / "o.mcap"
    assert run("process", sample_path(), out, "--quiet").exit_code == 0
    whole = processed_metadata(out)
    assert whole and whole["rgb_topic"] and processed_metadata(bombs.without_summary(out)) == whole


def test_a_record_longer_than_its_fields_is_padding_and_reads():
    """The format lets a record grow fields a reader does not know: a channel record padded
    past its fields is no lie, and the walk and ``mcap``'s reader agree on where the next one
    starts."""
    import io
    import struct

    import bombs

    from akfs_log.converters.containers.mcap_records import check_length

    body = struct.pack("<HH", 1, 1) + bombs._string("/t") + bombs._string("json")
    body += struct.pack("<I", 0)
    for extra in (b"", bytes(7)):
        data = bombs.record(0x04, body + extra)
        check_length(io.BytesIO(data), 0x04, 0, len(data))
    data = struct.pack("<BQ", 0x04, len(body) - 4) + body  # its map's length left outside
    with pytest.raises(ValueError, match="channel record at byte 0 says it is 27 bytes"):
        check_length(io.BytesIO(data), 0x04, 0, 9 + len(body) - 4)
    with pytest.raises(ValueError, match="message record"):
        check_length(io.BytesIO(bytes(30)), 0x05, 0, 9 + 21)


def _file_compressed_bag(path, storage="mcap", mode="file"):
    """A rosbag2 as ``ros2 bag record --compression-mode file`` (or ``message``) writes it
    (rosbags' writer)."""
    import roswriters as rw
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    modes = {"file": CompressionMode.FILE, "message": CompressionMode.MESSAGE}
    writer.set_compression(modes[mode], CompressionFormat.ZSTD)
    with writer:
        rw.write_all(writer, msgs, rw.robot_messages(frames, msgs))
    return path


def _inflated_folders():
    """The inflated copies there are, once every reader of this process is let go."""
    import gc
    import tempfile
    from pathlib import Path

    gc.collect()
    return sorted(Path(tempfile.gettempdir()).glob("akfs-run-*/inflated-*"))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_file_compressed_bag_is_inflated_for_the_run_and_the_copy_removed(tmp_path, storage):
    bag = _file_compressed_bag(tmp_path / "bag", storage)
    before = _inflated_folders()
    result = run("process", bag, tmp_path / "out.mcap", "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    assert '"frames": 4' in (tmp_path / "s.json").read_text()
    assert _inflated_folders() == before


def test_a_zstd_bomb_as_a_file_compressed_storage_file_is_refused_within_its_limit(
    tmp_path, monkeypatch
):
    """A ~100 KB zstd file as a file-compressed bag's storage file (named bag_0.dat) that
    inflates to 6 GiB: rosbags inflated it whole into TMPDIR (8 GiB of disk). Now inflated as a
    stream up to the limit (here AKFS_MAX_CHUNK_MIB 64), then refused; the copy is gone."""
    import zstandard

    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "64")
    bag = _file_compressed_bag(tmp_path / "bag")
    (storage,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    bomb = bag / "bag_0.dat"
    with open(bomb, "wb") as f, zstandard.ZstdCompressor(level=1).stream_writer(f) as w:
        zeros = bytes(1 << 20)
        for _ in range(6 << 10):  # 6 GiB of zeros
            w.write(zeros)
    assert bomb.stat().st_size < 400_000
    storage.unlink()
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"- {storage.name}", "- bag_0.dat"))
    before = _inflated_folders()
    refused(run("inspect", bag), "inflates to more than 64 MiB")
    assert _inflated_folders() == before


def test_an_mcap_chunk_bomb_as_a_storage_file_of_any_name_is_refused(tmp_path):
    """A chunk bomb as bag_0.dat: the check looked only at files named *.mcap."""
    import bombs

    bag = _small_rosbag2(tmp_path / "bag")
    (storage,) = bag.glob("*.mcap")
    storage.unlink()
    bombs.zstd_chunk_mcap(bag / "bag_0.dat", int(4.5 * 2**30))
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"- {storage.name}", "- bag_0.dat"))
    refused(run("inspect", bag), "would inflate to 4608 MiB")


def test_a_message_compressed_bag_reads_and_a_zstd_bomb_message_is_refused(tmp_path, monkeypatch):
    """One message-compressed zstd payload of a ~100 KB bag that inflates to 1 GiB (6.2 GB in
    the trial): rosbags inflated it in one allocation. Each payload is inflated by akfs-log as a
    stream to the limit (AKFS_MAX_CHUNK_MIB, 64 here)."""
    import sqlite3

    import zstandard

    bag = _file_compressed_bag(tmp_path / "bag", "sqlite3", mode="message")
    result = run("process", bag, tmp_path / "out.mcap", "--summary", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    assert '"frames": 4' in (tmp_path / "s.json").read_text()
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "64")
    packed = zstandard.ZstdCompressor(level=1).compress(bytes(1 << 30))
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as con:
        (topic_id,) = con.execute("SELECT id FROM topics WHERE name = '/tf'").fetchone()
        con.execute("UPDATE messages SET data = ? WHERE topic_id = ?", (packed, topic_id))
    refused(run("inspect", bag), "inflates to more than 64 MiB")


@pytest.mark.parametrize("quant_a", [0.0, float("nan"), float("inf"), -5.0])
def test_compressed_depth_32fc1_that_cannot_be_inverted_is_bad_input(quant_a):
    """depthQuantA 0, NaN or inf (or 16UC1 data labelled 32FC1: A = B = 0) made all depth
    invalid and every frame a keyframe, without a word. Decided: bad input, naming A and B."""
    import cv2

    from akfs_log.converters.images.transports import CONFIG_HEADER, compressed_depth
    from akfs_log.errors import InputError

    _, png = cv2.imencode(".png", np.full((4, 4), 1000, np.uint16))
    data = CONFIG_HEADER.pack(0, quant_a, 0.0) + png.tobytes()
    with pytest.raises(InputError, match="depthQuantA"):
        compressed_depth(data, "32FC1; compressedDepth png", "test")


def test_a_transform_of_a_frame_to_itself_is_ignored_as_tf2_ignores_it(tmp_path):
    """A map -> map transform refused the whole log, naming no file. tf2 ignores it
    (TF_SELF_TRANSFORM): so does akfs-log, with one warning naming the file."""
    import roswriters as rw
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    items = rw.robot_messages(frames, msgs)
    t0 = frames[0].timestamp_ns
    for k in range(3):  # said once however often it comes
        selfie = msgs.tf([(t0 + k, "map", "map", np.eye(4))])
        items.insert(1, ("/tf", "tf2_msgs/msg/TFMessage", t0 + k, selfie))
    bag = tmp_path / "bag"
    with Ros2Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, sorted(items, key=lambda i: i[2]))
    result = run("process", bag, tmp_path / "out.mcap", "--quiet")
    assert result.exit_code == 0, result.output
    said = [ln for ln in result.output.splitlines() if ln.startswith("warning:")]
    assert len(said) == 1 and "'map' -> 'map' is ignored" in said[0] and str(bag) in said[0]


def test_topic_names_with_escape_codes_or_newlines_are_shown_not_obeyed(tmp_path):
    """inspect printed topic names as they were: a topic could colour the terminal or fake an
    ``error:`` line. Decided: control characters are shown escaped (\\x1b, \\n)."""
    from mcap.writer import Writer

    path = tmp_path / "ansi.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start("x", "test")
        schema = writer.register_schema("raw", "jsonschema", b"{}")
        channel = writer.register_channel("/evil\x1b[31mred\nerror: fake", "json", schema)
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    result = run("inspect", path)
    assert "\x1b" not in result.output
    assert not any(ln.startswith("error: fake") for ln in result.output.splitlines())
    assert "/evil\\x1b[31mred\\nerror: fake" in result.output


@pytest.mark.parametrize("kind", ["loop", "dangling", "folder"])
def test_a_camera_json_that_cannot_be_read_is_an_error_not_ignored(tmp_path, kind):
    """A camera.json that is a symlink loop was silently ignored (the default intrinsics used)."""
    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    camera = seq / "camera.json"
    camera.unlink()
    if kind == "loop":
        camera.symlink_to(camera)
    elif kind == "dangling":
        camera.symlink_to(tmp_path / "nowhere.json")
    else:
        camera.mkdir()
    refused(run("inspect", seq), "camera.json")


@pytest.mark.parametrize("summary", [True, False])
def test_a_topic_that_is_not_utf8_is_said_as_such_not_as_truncation(tmp_path, summary):
    """A non-UTF-8 MCAP topic was called "damaged ... pass --allow-truncated" (which cannot
    help). Decided: said as what it is, exit 2."""
    from mcap.writer import Writer

    path = tmp_path / "latin1.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, use_summary_offsets=summary, use_statistics=summary)
        writer.start("x", "test")
        schema = writer.register_schema("raw", "jsonschema", b"{}")
        channel = writer.register_channel("/caf\u00e9", "json", schema)
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    # as many bytes, not UTF-8: the records' lengths stay right (their CRCs: none written)
    path.write_bytes(path.read_bytes().replace("/caf\u00e9".encode(), b"/caf\xe9\xe9"))
    refused(run("inspect", path), "is not UTF-8")


@pytest.mark.parametrize("container", ["rosbag2", "mcap"])
def test_a_tf_message_of_a_quarter_million_transforms_is_refused_before_it_is_parsed(
    tmp_path, container
):
    """250k transforms in one /tf message: 112 s, and under a 1 GiB limit a MemoryError
    ("unexpected ... a bug", exit 1) once it was parsed into Python objects. Decided: more than
    10,000 transforms in one message is bad input, refused by the array length it declares."""
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    bag = write_tf_burst(tmp_path / "burst", frames, 20_000)
    source = bag if container == "rosbag2" else next(bag.glob("*.mcap"))
    refused(run("inspect", source), "declares 20000 transforms")


def test_a_signal_after_a_command_succeeded_neither_kills_it_nor_hides_its_output(tmp_path):
    """A signal near the end of export or convert: exit 130/143 without a line, the finished
    output left in place (10 of 74 sweep runs): Python's shutdown gives the signals back to the
    system's default before it tears modules down. A command that succeeded now ignores them
    from then on, runs the atexit functions and ends: here a signal sent from one of them."""
    import subprocess
    import sys

    code = (
        "import atexit, os, signal, sys\n"
        "from akfs_log import entry\n"
        "atexit.register(lambda: os.kill(os.getpid(), signal.SIGTERM))\n"
        "atexit.register(lambda: os.kill(os.getpid(), signal.SIGINT))\n"
        "print('wrote it')\n"
        "entry._finished()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == "wrote it\n" and done.stderr == "", done
    with_default = subprocess.run(  # the same without it: the process dies of the signal
        [sys.executable, "-c", code.replace("entry._finished()\n", "")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert with_default.returncode != 0


def test_a_file_compressed_storage_file_that_inflates_to_garbage_is_named_as_the_input(tmp_path):
    """Found by the fuzzer's new kinds: the error named the inflated copy in TMPDIR
    (``Cannot open database /tmp/akfs-inflated-.../bag.db3.zstd``, named so then), a path gone
    by then."""
    import tempfile

    import zstandard

    bag = _file_compressed_bag(tmp_path / "bag", "sqlite3")
    (storage,) = bag.glob("*.zstd")
    storage.write_bytes(zstandard.ZstdCompressor().compress(b"not a database" * 1000))
    result = run("inspect", bag)
    assert result.exit_code == 2, result.output
    assert f"{bag}: not a readable ROS bag" in result.output
    assert tempfile.gettempdir() + "/akfs-run" not in result.output, result.output


@pytest.mark.parametrize(
    ("command", "sig"), [("export", "SIGTERM"), ("convert", "SIGINT"), ("process", "SIGTERM")]
)
def test_a_signal_just_after_the_output_went_into_place_is_too_late(
    tmp_path, monkeypatch, command, sig
):
    """Found by the stress loop (tests/test_stress.py): ``export`` with SIGTERM at 0.56 s under
    load exited 143 with its finished folder in place: the signal came between the rename and
    the command's end. From the rename on a signal is noted and dropped: exit 0, the output
    whole (a signal before the rename still leaves nothing, tests/test_reliability.py)."""
    import os
    import signal

    from akfs_log.sinks import atomic

    real = {name: getattr(os, name) for name in ("replace", "rename", "link")}

    def then_signal(name):
        def moved(src, dst, *args, **kw):
            real[name](src, dst, *args, **kw)
            if not str(os.path.basename(dst)).startswith("."):  # the output, not a temporary
                signal.raise_signal(getattr(signal, sig))

        return moved

    annotated = tmp_path / "a.mcap"
    assert run("process", sample_path(), annotated, "--quiet").exit_code == 0
    out = tmp_path / ("DIR" if command == "export" else "out.mcap")
    source = annotated if command == "export" else sample_path()
    for name in real:
        monkeypatch.setattr(atomic.os, name, then_signal(name))
    result = run(command, source, out, "--quiet")
    monkeypatch.undo()
    assert result.exit_code == 0, result.output
    assert out.exists()
    assert not [p for p in tmp_path.iterdir() if ".akfs-tmp" in p.name]


def test_a_file_compressed_bag_is_not_inflated_into_a_tmpdir_inside_it(tmp_path, monkeypatch):
    import tempfile

    bag = _file_compressed_bag(tmp_path / "bag")
    inside = bag / "tmp"
    inside.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(inside))
    refused(run("inspect", bag), "which is inside the bag; set TMPDIR to a folder outside it")
    assert list(inside.iterdir()) == []


def test_ctrl_c_while_a_file_compressed_bag_is_read_removes_its_inflated_copy_at_once(tmp_path):
    """The console script ends a signalled command with os._exit (no atexit function runs), while
    the interrupt's traceback may still hold the copy's reader (in CI it did, one run in three):
    the copy goes at once all the same, removed by the console script before it exits."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import roswriters as rw
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores

    from akfs_log.synthetic import render_frames

    frames = [r.frame for r in render_frames("walking", frames=90, size=(160, 120), seed=1)]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    writer = Ros2Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with writer:
        rw.write_all(writer, msgs, rw.robot_messages(frames, msgs))
    temp = tmp_path / "temp"
    temp.mkdir()
    from helpers import default_signals

    for _attempt in range(5):
        child = subprocess.Popen(
            [sys.executable, "-m", "akfs_log", "process", tmp_path / "bag", tmp_path / "o.mcap"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env=dict(os.environ, TMPDIR=str(temp)), preexec_fn=default_signals,
        )  # fmt: skip
        while not list(temp.glob("akfs-run-*/inflated-*")) and child.poll() is None:
            time.sleep(0.01)
        time.sleep(0.3)  # reading it
        child.send_signal(signal.SIGINT)
        _, stderr = child.communicate(timeout=30)
        if child.returncode == 130:
            break
        (tmp_path / "o.mcap").unlink(missing_ok=True)
    assert child.returncode == 130 and stderr.strip() == "error: interrupted", stderr
    assert list(temp.glob("akfs-run-*")) == []


@pytest.mark.parametrize(
    ("step_kib", "summary"), [(16, True), (32, True), (32, False)]
)  # 64 and 128 MiB of rows; without a summary the file is read as a stream
def test_legal_image_rows_past_the_image_limit_are_refused_before_they_are_read(
    tmp_path, step_kib, summary
):
    """113 KB of legal 128 MiB image rows ended in "the file is damaged (MemoryError)" at 1.3
    GB; 64 MiB passed at 814 MB. An image message too large for the image limit (3 bytes a
    pixel of 16,777,216) is refused before it is deserialised, the limit and how to raise it
    named."""
    import bombs

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    path = bombs.image_rows_mcap(tmp_path / "rows.mcap", frames, step_kib << 10, summary=summary)
    assert path.stat().st_size < 2 << 20
    # as a user runs it, under the trial's 1 GiB address-space cap (a MemoryError there before)
    code, said = _capped_child("process", path, tmp_path / "o.mcap")
    assert code == 2 and len(said) == 1, said
    for piece in (f"/camera/color/image_raw: an image message of {4 * step_kib} MiB",
                  "48 MiB an image", "AKFS_MAX_IMAGE_PIXELS raises it"):  # fmt: skip
        assert piece in said[0], said
    assert not (tmp_path / "o.mcap").exists()


def _capped_child(*args, cap: int = 1 << 30) -> tuple[int, list[str]]:
    """The exit code and stderr lines of ``akfs-log ARGS`` in a child limited to ``cap`` bytes
    of address space."""
    import resource
    import subprocess
    import sys

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    done = subprocess.run([sys.executable, "-m", "akfs_log", *map(str, args)],
                          capture_output=True, text=True, preexec_fn=limit)  # fmt: skip
    return done.returncode, [line for line in done.stderr.splitlines() if line.strip()]


def test_raw_rows_beyond_the_byte_limit_are_refused_by_their_declared_size():
    from akfs_log.converters.images.encodings import raw_array
    from akfs_log.errors import InputError

    with pytest.raises(InputError, match=r"rows take 4096\*16384 bytes"):
        raw_array(b"", 4096, 4096, 16384, np.dtype("u1"), 3, "t")


def test_a_killed_run_s_scratch_folder_is_removed_by_the_next_run_of_any_command(tmp_path):
    """A SIGKILL while a file-compressed bag was inflated left its 218 MiB copy in TMPDIR until
    the next run that inflated a bag. Every run's scratch is in a folder named for it
    (akfs-run-<pid>-*, with a marker), and any command removes those of runs that are gone,
    and the copies of earlier versions; nothing else (a live run's, a folder without the
    marker, a link)."""
    import os
    import subprocess
    import sys

    from helpers import default_signals

    temp = tmp_path / "temp"
    temp.mkdir()
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    stale = temp / f"akfs-run-{gone}-abc"
    (stale / "inflated-x").mkdir(parents=True)
    (stale / ".akfs-run").write_text("akfs-log scratch folder\n")
    (stale / "inflated-x" / "bag_0.mcap").write_bytes(bytes(1 << 20))
    legacy = temp / f"akfs-inflated-{gone}-def"
    legacy.mkdir()
    live = temp / f"akfs-run-{os.getpid()}-ghi"
    (live / ".akfs-run").parent.mkdir()
    (live / ".akfs-run").write_text("x")
    foreign = temp / f"akfs-run-{gone}-jkl"  # no marker: not provably ours
    foreign.mkdir()
    link = temp / f"akfs-run-{gone}-mno"
    link.symlink_to(stale)
    done = subprocess.run([sys.executable, "-m", "akfs_log", "inspect", sample_path()],
                          capture_output=True, text=True, env=dict(os.environ, TMPDIR=str(temp)),
                          preexec_fn=default_signals)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert not stale.exists() and not legacy.exists()
    assert live.is_dir() and foreign.is_dir() and link.is_symlink()


def test_a_file_compressed_bag_is_inflated_inside_the_run_s_scratch_folder(tmp_path):
    from akfs_log.converters import open_source
    from akfs_log.scratch import run_folder

    bag = _file_compressed_bag(tmp_path / "bag")
    source = open_source(bag)
    next(iter(source))
    (copy,) = _inflated_folders()
    assert copy.parent == run_folder() and (copy.parent / ".akfs-run").is_file()


@pytest.mark.parametrize(
    ("line", "value", "said"),
    [
        ("  version: ", "'9'", "rosbag2_bagfile_information.version must be an integer, got '9'"),
        ("  version: ", "10", "version is 10: rosbag2 metadata versions 1 to 9 are read"),
        ("  storage_identifier: ", "null", "storage_identifier must be a string, got None"),
        ("  storage_identifier: ", "rocksdb", "storage_identifier is 'rocksdb': rosbags reads"),
        ("  duration:", " 5", "rosbag2_bagfile_information.duration must be a mapping, got 5"),
        ("    nanoseconds: ", "'abc'", "duration.nanoseconds must be an integer, got 'abc'"),
        ("  message_count: ", "-3", "rosbag2_bagfile_information.message_count must be at least 0"),
        ("      name: ", "null", "topics_with_message_count[0].topic_metadata.name must be a "
                                 "non-empty string, got None"),
        ("  compression_mode: ", "null", "compression_mode must be a string, got None"),
        ("      offered_qos_profiles: ", "'12'", "offered_qos_profiles must be a list of "
                                                 "profiles, got 12"),
    ],
)  # fmt: skip
def test_a_field_of_the_wrong_type_in_a_bag_s_metadata_is_named(tmp_path, line, value, said):
    """rosbags takes metadata.yaml's fields as they come: a wrong type reached the user as
    Python's words ("'>' not supported between instances of 'str' and 'int'", "'NoneType'
    object has no attribute 'lower'", "please report issue"), or as "unexpected TypeError ...
    (a bug)". Each field is checked first and named."""
    import re

    bag = _small_rosbag2(tmp_path / "bag")
    meta = bag / "metadata.yaml"
    lines = meta.read_text().splitlines()
    k = next(i for i, text in enumerate(lines) if text.startswith(line))
    lines[k] = line.rstrip() + (value if value.startswith(" ") else " " + value)
    if line == "  duration:":
        del lines[k + 1]  # its nanoseconds
    meta.write_text("\n".join(lines) + "\n")
    for args in (("inspect", bag), ("process", bag, tmp_path / "o.mcap")):
        result = run(*args)
        refused(result, f"{bag}: not a readable ROS bag (metadata.yaml: ", said)
        assert not re.search(r"object|instances of|please report|unexpected", result.output)


def test_a_loop_of_links_and_a_link_to_nothing_are_said_as_such(tmp_path):
    """A symlink loop was "no such file or folder"."""
    loop, dangling = tmp_path / "loop", tmp_path / "dangling"
    loop.symlink_to(loop)
    dangling.symlink_to(tmp_path / "nowhere")
    for args in (("inspect", loop), ("process", loop, tmp_path / "o.mcap"),
                 ("batch", loop, "--out-dir", tmp_path / "b")):  # fmt: skip
        refused(run(*args), f"{loop}: a loop of symbolic links")
    refused(run("inspect", dangling), f"{dangling}: a symbolic link to {tmp_path / 'nowhere'}, "
            "which does not exist")  # fmt: skip


_EYE = np.eye(4)
_LOOPS = {  # (the transforms added to a robot's log, the loop said)
    "static, undone by the moving TF": (
        lambda m, t0: [("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 500,
                        m.tf([(t0, "camera_link", "base_link", _EYE)]))],
        "base_link -> camera_link -> base_link", "/tf_static at log time"),
    "away from the camera": (
        lambda m, t0: [("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 500,
                        m.tf([(t0, "a", "b", _EYE), (t0, "b", "c", _EYE), (t0, "c", "a", _EYE)]))],
        "a -> b -> c -> a", "/tf_static at log time"),
    "on the camera's path": (
        lambda m, t0: [("/tf", "tf2_msgs/msg/TFMessage", t0 + 10,
                        m.tf([(t0, "base_link", "map", _EYE)]))],
        "base_link -> map -> base_link", "/tf at log time"),
}  # fmt: skip


@pytest.mark.parametrize("kind", list(_LOOPS))
def test_every_tf_loop_is_refused_alike_naming_it_and_where_it_closes(tmp_path, kind):
    """One TF loop was processed where another was refused ("TF tree has a loop through
    'map'", naming no file): a loop off the camera's path, or one a later transform broke up
    by re-parenting a frame, went through. Every loop among the transforms given is refused."""
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    extra, loop, closing = _LOOPS[kind]
    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    bag = _tf_bag(tmp_path / "bag", frames, extra)
    for args in (("inspect", bag), ("process", bag, tmp_path / "o.mcap")):
        refused(run(*args), f"{bag}: the TF has a loop, {loop} (each frame", closing)


def test_a_frame_re_parented_without_a_loop_and_a_deep_chain_pass_the_loop_check():
    from akfs_log.converters.roslike.tf import TfBuffer
    from akfs_log.errors import InputError

    tf = TfBuffer()
    q = (0.0, 0.0, 0.0, 1.0)
    tf.add("table", "cup", 0, (0, 0, 0), q)
    tf.add("gripper", "cup", 10, (0, 0, 0), q)  # grasped: a new parent, no loop
    tf.add("base", "gripper", 0, (0, 0, 0), q)
    for i in range(20_000):  # deep: walked without recursion
        tf.add(f"d{i}", f"d{i + 1}", 0, (0, 0, 0), q, static=True)
    tf.check_loops("log")
    tf.add("cup", "base", 20, (0, 0, 0), q, where="log /tf at log time 20")
    with pytest.raises(InputError, match=r"log: the TF has a loop, .*closed by .*at log time 20"):
        tf.check_loops("log")


def test_one_log_given_twice_to_eval_is_said_as_such(tmp_path):
    sample = sample_path()
    link = tmp_path / "again"
    link.symlink_to(sample, target_is_directory=True)
    refused(run("eval", sample, link, "--out", tmp_path / "e"),
            f"{link}: given twice (also as {sample}); give each INPUT once")  # fmt: skip
    assert not (tmp_path / "e").exists()
