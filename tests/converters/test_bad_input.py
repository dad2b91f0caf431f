"""Every bad input of the converters issue: one line naming the file and the line number or the
topic and log time, exit code 2, no traceback."""

import re
import shutil

import numpy as np
import pytest
import roswriters as rw
from click.testing import CliRunner
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores

from akfs_log.cli import main
from akfs_log.synthetic import render_frames


def fails(*args, expect: list[str]):
    result = CliRunner().invoke(main, [*args])
    text = result.output.strip()
    assert result.exit_code == 2, text
    assert "Traceback" not in text
    assert len(text.splitlines()) == 1 and text.startswith("error: "), text
    for piece in expect:
        assert piece in text, text
    return text


def convert_fails(tmp_path, path, *expect: str) -> str:
    """``convert PATH`` refused in one line that holds each of ``expect``."""
    return fails("convert", str(path), str(tmp_path / "o.mcap"), "--quiet", expect=list(expect))


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad") / "seq"
    result = CliRunner().invoke(
        main, ["synth", str(root), "--frames", "5", "--size", "32x24", "--quiet"]
    )
    assert result.exit_code == 0
    return root


@pytest.fixture
def copy(tmp_path, tum):
    def make():
        dst = tmp_path / "seq"
        shutil.copytree(tum, dst)
        return dst

    return make


def edit_line(path, k, text):
    lines = path.read_text().splitlines()
    lines[k] = text
    path.write_text("\n".join(lines) + "\n")


def test_missing_file_named_in_rgb_txt(copy, tmp_path):
    root = copy()
    stamp = (root / "rgb.txt").read_text().splitlines()[4].split()[0]
    (root / "rgb" / f"{stamp}.png").unlink()
    convert_fails(tmp_path, root, "rgb.txt", f"rgb/{stamp}.png not found")
    assert not (tmp_path / "o.mcap").exists()


def test_truncated_png(copy, tmp_path):
    root = copy()
    png = sorted((root / "depth").glob("*.png"))[2]
    png.write_bytes(png.read_bytes()[:60])
    convert_fails(tmp_path, root, "depth.txt", png.name, "truncated or corrupt")


def test_truncated_mcap_is_refused_then_read_up_to_the_damage(tum, tmp_path):
    full = tmp_path / "full.mcap"
    assert (
        CliRunner()
        .invoke(main, ["convert", str(tum), str(full), "--quiet", "--chunk-size", "4096"])
        .exit_code
        == 0
    )
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.7)])
    fails(
        "inspect",
        str(cut),
        expect=["cut.mcap", "truncated", "messages were read", "--allow-truncated"],
    )
    result = CliRunner().invoke(main, ["inspect", str(cut), "--allow-truncated", "--json"])
    assert result.exit_code == 0, result.output
    import json

    info = json.loads(result.output)
    assert 0 < info["frames"] < 5 and "messages were read" in info["truncated"]


def ros_log(tmp_path, mutate):
    """A rosbag2 (mcap) whose image messages pass through ``mutate(topic, msg, msgs)``."""
    frames = [r.frame for r in render_frames("static", frames=3, size=(32, 24))]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    path = tmp_path / "bad"
    items = [
        (
            topic,
            msgtype,
            log_time,
            mutate(topic, msg, msgs, i) if msgtype == "sensor_msgs/msg/Image" else msg,
        )
        for i, (topic, msgtype, log_time, msg) in enumerate(rw.robot_messages(frames, msgs))
    ]
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, items)
    return path


def test_unknown_encoding(tmp_path):
    def yuv(topic, msg, msgs, i):
        if "color" in topic:
            msg.encoding = "nv24"
        return msg

    path = ros_log(tmp_path, yuv)
    described = CliRunner().invoke(main, ["inspect", str(path)])  # described, not refused
    assert described.exit_code == 0, described.output
    for piece in ("cannot run", "no rgb image topics", "nv24", "--rgb-topic", "/tf_static"):
        assert piece in described.output
    fails(
        "convert",
        str(path),
        str(tmp_path / "o.mcap"),
        "--rgb-topic",
        "/camera/color/image_raw",
        "--quiet",
        expect=["/camera/color/image_raw at log time", "unknown colour encoding 'nv24'"],
    )


def test_data_length_differs_from_height_times_step(tmp_path):
    def short(topic, msg, msgs, i):
        if "color" in topic:
            msg.data = msg.data[:-7]
        return msg

    convert_fails(
        tmp_path,
        ros_log(tmp_path, short),
        "/camera/color/image_raw at log time",
        "expected height*step",
    )


def test_absurd_dimensions(tmp_path):
    def huge(topic, msg, msgs, i):
        if "depth" in topic:
            return msgs.image(
                msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                msg.header.frame_id,
                np.zeros((1, 20000), np.uint16),
                "16UC1",
            )
        return msg

    convert_fails(
        tmp_path,
        ros_log(tmp_path, huge),
        "aligned_depth_to_color/image_raw at log time",
        "absurd image size 20000x1",
    )


def test_duplicate_timestamps_in_tum_lists(copy, tmp_path):
    """A line given twice was said as a stamp problem; it is said as the line it repeats. A
    stamp of another image given again stays a stamp problem."""
    root = copy()
    lines = (root / "rgb.txt").read_text().splitlines()
    edit_line(root / "rgb.txt", 5, lines[4])
    image = lines[4].split()[1]
    fails("inspect", str(root), expect=["rgb.txt:6: the same image at the same stamp as line 5",
                                        f"({image} listed twice)"])  # fmt: skip
    edit_line(root / "rgb.txt", 5, lines[4].split()[0] + " " + lines[5].split()[1])
    fails("inspect", str(root), expect=["rgb.txt:6", "duplicate or out of order"])


def test_duplicate_header_stamps_in_a_ros_log(tmp_path):
    def repeat(topic, msg, msgs, i):
        if "color" in topic:
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 0
        return msg

    convert_fails(
        tmp_path, ros_log(tmp_path, repeat), "/camera/color/image_raw at log time", "duplicate"
    )


def test_nan_pose(copy):
    root = copy()
    edit_line(root / "groundtruth.txt", 10, "1700000000.0500 nan 0 0 0 0 0 1")
    fails("inspect", str(root), expect=["groundtruth.txt:11", "NaN"])


def test_quaternion_far_from_unit_norm(copy):
    root = copy()
    edit_line(root / "groundtruth.txt", 10, "1700000000.0500 0 0 0 0 0 0 1.5")
    fails("inspect", str(root), expect=["groundtruth.txt:11", "quaternion norm 1.5000"])


def test_nan_transform_in_tf(tmp_path):
    frames = [r.frame for r in render_frames("static", frames=3, size=(32, 24))]
    msgs = rw._Msgs(Stores.ROS2_HUMBLE)
    path = tmp_path / "nan"
    items = rw.robot_messages(frames, msgs)
    for topic, _, log_time, msg in items:
        if topic == "/tf" and log_time == frames[1].timestamp_ns:
            msg.transforms[0].transform.translation.x = float("nan")
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        rw.write_all(writer, msgs, items)
    fails(
        "inspect",
        str(path),
        expect=[f"/tf at log time {frames[1].timestamp_ns}", "map -> base_link", "NaN"],
    )


def test_log_without_image_topics(shared_data, tmp_path):
    fails(
        "process",
        str(shared_data / "ros" / "nav2_turtlebot.mcap"),
        str(tmp_path / "o.mcap"),
        expect=["nav2_turtlebot.mcap", "no image topics", "/odom"],
    )


def test_unknown_input_and_options_that_do_not_apply(tmp_path, tum):
    (tmp_path / "x.txt").write_text("hello")
    fails("inspect", str(tmp_path / "x.txt"), expect=["unknown input format"])
    fails("inspect", str(tum), "--rgb-topic", "/a", expect=["--rgb-topic does not apply to TUM"])


@pytest.mark.parametrize("option", ["--alpha", "--beta"])
def test_hybrid_weights_outside_zero_one_are_refused(tmp_path, option):
    from akfs_log.samples import sample_path

    result = CliRunner().invoke(main, ["process", str(sample_path()), str(tmp_path / "o.mcap"),
                                       option, "2", "--quiet"])  # fmt: skip
    assert result.exit_code == 2 and f"{option} must be in [0, 1]" in result.output
    assert not (tmp_path / "o.mcap").exists()


def test_an_output_without_the_mcap_suffix_is_warned_about(tmp_path):
    from akfs_log.samples import sample_path

    out = tmp_path / "o.bin"
    result = CliRunner().invoke(main, ["process", str(sample_path()), str(out), "--quiet"])
    assert result.exit_code == 0 and out.exists()
    assert "does not end in .mcap" in result.output


@pytest.mark.parametrize("target", ["groundtruth.txt", "depth.txt", "an image"])
@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_special_files_in_a_tum_folder_are_refused_without_blocking(tmp_path, target, kind):
    """A FIFO would block process and inspect forever; /dev/zero would fill the memory."""
    import os
    import shutil

    from akfs_log.samples import sample_path

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    path = seq / target if target != "an image" else sorted((seq / "rgb").iterdir())[2]
    path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    what = "FIFO" if kind == "fifo" else "character device"
    if kind == "dev-zero" and target == "an image":  # images may not leave the folder at all
        what = "leaves the dataset folder"
    fails("process", str(seq), str(tmp_path / "o.mcap"), "--quiet", expect=[path.name, what])
    assert not (tmp_path / "o.mcap").exists()


def test_a_fifo_as_the_input_log_is_refused(tmp_path):
    import os

    fifo = tmp_path / "x.mcap"
    os.mkfifo(fifo)
    fails("inspect", str(fifo), expect=["x.mcap is a FIFO"])
    fails("process", str(fifo), str(tmp_path / "o.mcap"), "--quiet", expect=["FIFO"])


def _limited(command: list[str], limit: int = 1 << 30):
    """``akfs-log COMMAND`` in a child whose address space is capped at ``limit`` bytes."""
    import resource
    import subprocess
    import sys

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    return subprocess.run(
        [sys.executable, "-m", "akfs_log", *command],
        capture_output=True,
        text=True,
        preexec_fn=cap,
        timeout=60,
    )


def _not_notes(result) -> str:
    """What a run said, stdout and stderr, but its notes (a first run on a fresh machine notes
    that it compiles the kernels: a note, not an error)."""
    said = (result.stdout + result.stderr).splitlines()
    return "\n".join(ln for ln in said if not ln.startswith("note:")).strip()


def _inspect_and_process(path, tmp_path):
    """``inspect`` and ``process`` (into tmp_path/o.mcap) of ``path``, each capped at 1 GiB:
    (exit code, what it said beside its notes) of each."""
    for command in (["inspect", str(path)],
                    ["process", str(path), str(tmp_path / "o.mcap"), "--quiet"]):  # fmt: skip
        result = _limited(command)
        yield result.returncode, _not_notes(result)


@pytest.mark.parametrize("declared", ["honest", "lying"])
def test_a_zstd_chunk_bomb_is_refused_in_1_gib(tmp_path, declared):
    """A ~150 KB MCAP whose chunk inflates to 4.5 GiB (its header saying so, or saying 1 MiB
    while its zstd frame says 4.5 GiB: zstd allocates what the frame says)."""
    import bombs

    path = bombs.zstd_chunk_mcap(
        tmp_path / "bomb.mcap", int(4.5 * 2**30), None if declared == "honest" else 1 << 20
    )
    assert path.stat().st_size < 200_000
    for code, out in _inspect_and_process(path, tmp_path):
        assert code == 2, out
        assert len(out.splitlines()) == 1 and "would inflate to 4608 MiB" in out
    assert not (tmp_path / "o.mcap").exists()


def test_a_bz2_chunk_bomb_in_a_ros1_bag_is_refused_in_1_gib(tmp_path):
    """A real RGB-D bag of ~1 MB whose bz2 chunk inflates to 4.5 GiB (more bz2 streams after its
    own: rosbags would inflate them all in one call), its header declaring the true size."""
    import bombs

    frames = [r.frame for r in render_frames("walking", frames=4, size=(32, 24), seed=1)]
    path = bombs.bz2_chunk_bag(tmp_path / "bomb.bag", frames, int(4.5 * 2**30))
    assert path.stat().st_size < 2_000_000
    for code, out in _inspect_and_process(path, tmp_path):
        assert code == 2, out
        assert len(out.splitlines()) == 1, out
        assert "inflates to more than 256 MiB (bz2" in out, out
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("op", [0x05, 0x04])  # a chunk, an index data record
@pytest.mark.parametrize("delta", [12, -12])
def test_bag_data_lengths_that_lie_are_one_line_and_exit_2(tmp_path, op, delta):
    """rosbags asserts on them: "unexpected AssertionError (a bug)", exit 1, it was."""
    import struct

    import bombs

    frames = [r.frame for r in render_frames("walking", frames=4, size=(32, 24), seed=1)]
    data = bytearray(rw.write_rosbag1(tmp_path / "in.bag", frames).read_bytes())
    _, _, at, length = next(
        r for r in bombs.bag_records(data) if bombs.field(data, r[1], b"op") == bytes([op])
    )
    struct.pack_into("<I", data, at - 4, length + delta)
    bag = tmp_path / "lying.bag"
    bag.write_bytes(bytes(data))
    text = fails("process", str(bag), str(tmp_path / "o.mcap"), "--quiet", expect=[str(bag)])
    assert "lengths disagree" in text or "damaged" in text or "not a readable ROS bag" in text
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("store_size", [True, False])
def test_an_lz4_chunk_bomb_is_refused_in_1_gib(tmp_path, store_size):
    """A 2.5 MB MCAP whose lz4 chunk inflates to 600 MiB, its frame saying so or not (lz4 then
    inflates what comes: at most 255x its compressed size, the bound taken then). Before, an
    lz4 frame that said no size was bounded by 255x its first 32 bytes: 8 KB, and inflated."""
    import bombs

    path = bombs.lz4_chunk_mcap(tmp_path / "bomb.mcap", 600 << 20, store_size)
    assert path.stat().st_size < 3_000_000
    result = _limited(["process", str(path), str(tmp_path / "o.mcap"), "--quiet"])
    out = _not_notes(result)
    assert result.returncode == 2 and len(out.splitlines()) == 1, out
    assert re.search(r"would inflate to (\d+) MiB", out), out
    assert int(re.search(r"would inflate to (\d+) MiB", out)[1]) >= 600
    assert not (tmp_path / "o.mcap").exists()


def test_a_chunk_header_declaring_2_to_the_40_bytes_is_refused_not_copied(tmp_path):
    """Its 1 MiB of records were copied under the header's 2^40: the Python reader read the
    output, `rerun mcap convert` said it "ended in the middle of a record"."""
    import bombs

    path = bombs.zstd_chunk_mcap(tmp_path / "lies.mcap", 1 << 20, declared=1 << 40)
    for command in (["inspect", str(path)], ["process", str(path), str(tmp_path / "o.mcap")]):
        fails(*command, expect=["would inflate to 1048576 MiB", "refusing to decompress it"])
    assert not (tmp_path / "o.mcap").exists()


def test_a_bag_is_checked_for_inflation_once_per_file_and_limit(tmp_path, monkeypatch):
    """The check inflates every bz2 chunk (4 s for a 53 MiB bag): an online strategy opens the
    bag twice and paid it twice. A changed file or limit is checked again."""
    import os

    from rosbags.rosbag1 import Writer

    from akfs_log.converters.containers import bag_records
    from akfs_log.converters.containers.rosbag import RosbagLog

    frames = [r.frame for r in render_frames("walking", frames=3, size=(32, 24), seed=1)]
    msgs = rw._Msgs(Stores.ROS1_NOETIC)
    writer = Writer(tmp_path / "z.bag")
    writer.set_compression(Writer.CompressionFormat.BZ2)
    with writer:
        rw.write_all(writer, msgs, rw.robot_messages(frames, msgs))
    counted = []
    real = bag_records.inflated_size
    monkeypatch.setattr(bag_records, "inflated_size", lambda *a: counted.append(a[3]) or real(*a))
    RosbagLog(tmp_path / "z.bag")
    chunks = len(counted)
    assert chunks >= 1 and set(counted) == {"bz2"}
    RosbagLog(tmp_path / "z.bag")
    assert len(counted) == chunks  # the same file: not inflated again
    os.utime(tmp_path / "z.bag", ns=(1, 1))
    RosbagLog(tmp_path / "z.bag")
    assert len(counted) == 2 * chunks  # changed (its mtime): checked again
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "100")
    RosbagLog(tmp_path / "z.bag")
    assert len(counted) == 3 * chunks  # another limit: checked again


def test_the_chunk_limit_is_overridable(tmp_path, monkeypatch):
    import bombs

    path = bombs.zstd_chunk_mcap(tmp_path / "b.mcap", 8 << 20)
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "4")
    fails("inspect", str(path), expect=["would inflate to 8 MiB", "at most 4 MiB"])
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "16")
    result = CliRunner().invoke(main, ["inspect", str(path)])
    assert "would inflate" not in result.output  # (it is no RGB-D log: described, not run)
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", "lots")
    fails("inspect", str(path), expect=["AKFS_MAX_CHUNK_MIB must be a number"])


def test_image_bombs_and_other_formats_are_refused_before_decoding():
    import bombs

    from akfs_log.converters.images.sizes import check_size, header_size
    from akfs_log.errors import InputError

    bomb = bombs.fill_byte_jpeg()
    assert header_size(bomb) == (24000, 24000)
    with pytest.raises(InputError, match="24000x24000"):
        check_size(bomb, "x")
    png = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + (16384).to_bytes(4, "big") * 2 + b"\x08\x02"
    with pytest.raises(InputError, match=r"16384x16384 pixels \(the image limit: 16777216 pixels"):
        check_size(png, "x")  # inside the 16384 a side, not the pixel count
    for head, kind in ((b"II*\x00" + bytes(60), "TIFF"), (b"BM" + bytes(60), "BMP")):
        with pytest.raises(InputError, match=f"{kind} bytes, not a PNG or JPEG"):
            check_size(head, "x")
    with pytest.raises(InputError, match="header cannot be read"):
        check_size(b"\x89PNG\r\n\x1a\n", "x")


@pytest.mark.parametrize("payload", ["jpeg-bomb", "tiff"])
def test_a_tum_image_that_lies_is_refused_in_1_gib(tmp_path, payload):
    import shutil

    import bombs

    from akfs_log.samples import sample_path

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    target = sorted((seq / "rgb").iterdir())[1]
    if payload == "jpeg-bomb":
        target.write_bytes(bombs.fill_byte_jpeg())
    else:
        import cv2

        ok, buf = cv2.imencode(".tiff", np.zeros((120, 160, 3), np.uint8))
        assert ok
        target.write_bytes(buf.tobytes())
    result = _limited(["process", str(seq), str(tmp_path / "o.mcap"), "--quiet"])
    # (a first run on a fresh machine also says it compiles the kernels: a note, not an error)
    lines = [
        ln for ln in (result.stdout + result.stderr).splitlines() if not ln.startswith("note:")
    ]
    out = "\n".join(lines).strip()
    assert result.returncode == 2 and len(lines) == 1, out
    assert target.name in out and ("24000x24000" in out or "TIFF bytes" in out), out
    assert not (tmp_path / "o.mcap").exists()


def test_no_usable_frame_is_an_input_error_with_the_two_clocks(tmp_path):
    """Images stamped in wall time, TF in sim time: every frame lacks a pose; process exited 0
    with "frames 0". Now exit 2, the reason, and both stamp spans side by side."""

    def wall_clock(topic, msg, msgs, i):
        msg.header.stamp.sec += 10**6  # 11.6 days later than the TF
        return msg

    path = ros_log(tmp_path, wall_clock)
    text = fails(
        "process",
        str(path),
        str(tmp_path / "o.mcap"),
        "--quiet",
        expect=["no usable frame", "no pose at image stamp: 3", "the poses cover", "same clock"],
    )
    assert "2023-11-26" in text and "2023-11-14" in text
    assert not (tmp_path / "o.mcap").exists()


def test_bad_options_and_paths_are_one_line_with_the_right_code(tmp_path):
    from akfs_log.samples import sample_path

    sample = str(sample_path())
    fails("process", sample, str(tmp_path / "o.mcap"), "--intrinsics", "1,2,3", "--quiet",
          expect=["--intrinsics must be four numbers"])  # fmt: skip
    fails("export", str(tmp_path / "missing.mcap"), str(tmp_path / "x"),
          expect=["missing.mcap: no such file"])  # fmt: skip
    result = CliRunner().invoke(main, ["process", sample, "/proc/o.mcap", "--quiet"])
    assert result.exit_code == 1 and result.output.strip() == (
        "error: cannot write /proc/o.mcap: No such file or directory"
    )


def test_jpeg_bytes_in_a_tum_png_are_labelled_by_their_bytes(tmp_path):
    """A JPEG saved as rgb/x.png was copied to /camera/rgb labelled png."""
    import shutil

    import cv2
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from akfs_log.samples import sample_path

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    target = sorted((seq / "rgb").iterdir())[0]
    ok, jpeg = cv2.imencode(".jpg", cv2.imread(str(target)))
    assert ok
    target.write_bytes(jpeg.tobytes())
    out = tmp_path / "c.mcap"
    assert CliRunner().invoke(main, ["convert", str(seq), str(out), "--quiet"]).exit_code == 0
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        formats = [m.format for _, _, _, m in reader.iter_decoded_messages(topics=["/camera/rgb"])]
    assert formats[0] == "jpeg" and set(formats[1:]) == {"png"}


def test_a_damaged_summary_is_said_by_inspect_and_process_alike(tmp_path, tum):
    """A footer whose summary offset lies past the end: process said 'Invalid argument' (exit
    1) while inspect described the file (exit 0)."""
    import struct

    log = tmp_path / "log.mcap"
    assert CliRunner().invoke(main, ["convert", str(tum), str(log), "--quiet"]).exit_code == 0
    data = bytearray(log.read_bytes())
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02
    struct.pack_into("<Q", data, footer + 9, len(data) * 10)
    log.write_bytes(bytes(data))
    for args in (["inspect", str(log)], ["process", str(log), str(tmp_path / "o.mcap"), "--quiet"]):
        fails(*args, expect=["summary section is damaged", "--allow-truncated"])
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(
        main, ["process", str(log), str(out), "--allow-truncated", "--quiet"]
    )
    assert result.exit_code == 0 and out.is_file(), result.output


def test_ground_truth_stamps_equal_in_float64_seconds_are_an_input_error(copy):
    """Poses are interpolated on float64 seconds since the first: past 2^53 ns (104 days) two
    stamps 1 ns apart are one time there (numpy raised ValueError, shown as a bug)."""
    root = copy()
    gt = root / "groundtruth.txt"
    rows = [ln for ln in gt.read_text().splitlines() if ln and not ln.startswith("#")]
    first, pose = rows[0].split()[0], " ".join(rows[0].split()[1:])
    assert first == "1699999999.9537"  # + 200 days: 1.728e16 ns since the first, a multiple of 4
    later = ["1717279999.953700000 " + pose, "1717279999.953700001 " + pose]  # 1 ns apart
    gt.write_text("\n".join([*rows, *later]) + "\n")
    fails(
        "inspect", str(root), expect=["groundtruth.txt", "too close in time to tell apart (1 ns)"]
    )


def test_a_camera_json_nested_too_deeply_is_an_input_error(tmp_path):
    import shutil

    from akfs_log.samples import sample_path

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    (seq / "camera.json").write_text("[" * 100_000 + "]" * 100_000)
    fails("process", str(seq), str(tmp_path / "o.mcap"), "--quiet", expect=["nested too deeply"])


def test_exporting_an_annotations_only_file_says_so_and_a_budget_past_the_frames_too(tum, tmp_path):
    """export said "no image topics ...; it has: " with nothing after it; --keyframes 500 on a
    short log warned "keeps 5 keyframes at fewest"."""
    ann = tmp_path / "ann.mcap"
    result = CliRunner().invoke(
        main, ["process", str(tum), str(ann), "--annotations-only", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    fails("export", str(ann), str(tmp_path / "x"),
          expect=["is an annotations-only output", "export from an output of process without "
                  "--annotations-only"])  # fmt: skip
    result = CliRunner().invoke(
        main, ["process", str(tum), str(tmp_path / "k.mcap"), "--keyframes", "500", "--quiet"]
    )
    assert result.exit_code == 0
    assert (
        "warning: a budget of 500 keyframes is more than the log's 5 frames: optimal keeps all 5"
        in result.output
    )


def test_a_data_end_record_of_the_wrong_length_is_damage_said_plainly(tmp_path):
    """The DataEnd record before the summary, its length 5 instead of 4: the copy found no
    declared CRC and stopped on an assertion ("damaged (AssertionError)")."""
    import struct

    from akfs_log.samples import sample_path

    log = tmp_path / "in.mcap"
    assert (
        CliRunner().invoke(main, ["convert", str(sample_path()), str(log), "--quiet"]).exit_code
        == 0
    )
    data = bytearray(log.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    assert data[summary_start - 13] == 0x0F  # DataEnd: opcode, uint64 length 4, uint32 CRC
    struct.pack_into("<Q", data, summary_start - 12, 5)
    log.write_bytes(bytes(data))
    fails("process", str(log), str(tmp_path / "o.mcap"), "--quiet",
          expect=["no DataEnd record ends the data section", "damaged"])  # fmt: skip
    assert not (tmp_path / "o.mcap").exists()
