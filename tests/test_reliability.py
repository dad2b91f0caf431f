"""Never destroy an input: every output path is checked against the inputs and the other
outputs before anything is written (docs/OUTPUT.md, "Path safety")."""

import os
import shutil
import zlib

import pytest
from click.testing import CliRunner
from helpers import digest, refused, run

from akfs_log.cli import main
from akfs_log.samples import sample_path


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A small MCAP (the shipped sample, converted)."""
    path = tmp_path_factory.mktemp("log") / "in.mcap"
    assert run("convert", sample_path(), path, "--quiet").exit_code == 0
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """An 8-frame 32x24 TUM folder: for the tests where what a log holds is not the point."""
    path = tmp_path_factory.mktemp("tiny") / "seq"
    args = ["synth", str(path), "--frames", "8", "--size", "32x24", "--quiet"]
    assert CliRunner().invoke(main, args).exit_code == 0
    return path


@pytest.fixture
def work(tmp_path, log):
    """A private copy of the log, so a test that destroyed it could not hide it."""
    copy = tmp_path / "in.mcap"
    shutil.copy(log, copy)
    return copy


def rewrite(
    src,
    dst,
    encoding=None,
    metadata=None,
    compression="zstd",
    empty_channel=None,
    chunk_crcs=True,
    data_crc=False,
):
    """``src`` written again by mcap's own Writer (a third-party writer for these tests):
    ``encoding(channel)`` and ``metadata(channel)`` may change a channel's message encoding and
    metadata; ``empty_channel`` adds a channel (topic, metadata) that never gets a message;
    ``chunk_crcs`` and ``data_crc`` are the Writer's ``enable_crcs`` and ``enable_data_crcs``."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    kind = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression]
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        writer = Writer(
            f_out,
            compression=kind,
            chunk_size=1 << 16,
            enable_crcs=chunk_crcs,
            enable_data_crcs=data_crc,
        )
        writer.start("", "test")
        ids = {}
        for schema, ch, message in make_reader(f_in).iter_messages(log_time_order=True):
            if ch.id not in ids:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[ch.id] = writer.register_channel(
                    ch.topic,
                    encoding(ch) if encoding else ch.message_encoding,
                    sid,
                    metadata(ch) if metadata else dict(ch.metadata),
                )
            writer.add_message(ids[ch.id], message.log_time, message.data, message.publish_time)
        if empty_channel:
            writer.register_channel(empty_channel[0], "json", 0, empty_channel[1])
        writer.finish()
    return dst


@pytest.mark.parametrize("command", ["process", "view"])
def test_a_recording_never_lands_on_the_input(tmp_path, work, command):
    before = digest(work)
    args = [work, tmp_path / "out.mcap"] if command == "process" else [work]
    refused(run(command, *args, "--rrd", work, "--quiet"), "--rrd", "is the input")
    assert digest(work) == before
    assert not (tmp_path / "out.mcap").exists()


def test_the_summary_never_lands_on_the_input_or_the_output_and_its_folder_must_exist(
    tmp_path, work
):
    before, out = digest(work), tmp_path / "out.mcap"
    refused(run("process", work, out, "--summary", work, "--quiet"), "--summary", "is the input")
    refused(run("process", work, out, "--summary", out, "--quiet"), "--summary", "same path")
    missing = tmp_path / "missing-dir" / "s.json"  # a missing folder is a fault, exit 1 (it was a
    # traceback after OUT had been written)
    refused(run("process", work, out, "--summary", missing, "--quiet"), "missing-dir", code=1)
    refused(run("process", work, tmp_path / "nope" / "o.mcap", "--quiet"), "nope", code=1)
    assert digest(work) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]  # no output, no temp


def test_links_to_the_input_are_the_input(tmp_path, work):
    before = digest(work)
    (tmp_path / "sym.mcap").symlink_to(work)
    refused(run("process", work, tmp_path / "sym.mcap", "--force", "--quiet"), "is the input")
    os.link(work, tmp_path / "hard.mcap")
    refused(run("process", work, tmp_path / "hard.mcap", "--force", "--quiet"), "is the input")
    assert digest(work) == before


def test_export_never_replaces_the_folder_that_holds_its_input(tmp_path, work):
    annotated = tmp_path / "ann.mcap"
    assert run("process", work, annotated, "--quiet").exit_code == 0
    (tmp_path / "notes.txt").write_text("mine")
    before = digest(tmp_path)
    refused(run("export", annotated, tmp_path, "--force", "--quiet"), "contains the input")
    assert digest(tmp_path) == before


def test_force_replaces_only_akfs_logs_own_folders(tmp_path, work):
    annotated = tmp_path / "ann.mcap"
    assert run("process", work, annotated, "--quiet").exit_code == 0
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    refused(run("export", annotated, foreign, "--force", "--quiet"), "did not write", "--force")
    assert (foreign / "thesis.tex").read_text() == "years of work"
    ours = tmp_path / "keyframes"
    assert run("export", annotated, ours, "--quiet").exit_code == 0
    assert (ours / ".akfs-log").is_file()
    refused(run("export", annotated, ours, "--quiet"), "already exists", "--force")
    result = run("export", annotated, ours, "--force", "--quiet")
    assert result.exit_code == 0, result.output


def test_an_output_inside_an_input_folder_is_refused(tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    before = digest(seq)
    refused(run("process", seq, seq / "out.mcap", "--quiet"), "inside the input")
    refused(run("convert", seq, seq / "rgb" / "x.mcap", "--quiet"), "inside the input")
    assert digest(seq) == before


# --- every frame the source saw is decided or reported ------------------------------------------


def test_colour_frames_without_depth_are_reported_not_lost(tmp_path):
    import json

    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    lines = (seq / "depth.txt").read_text().splitlines()
    header, rows = (
        [x for x in lines if x.startswith("#")],
        [x for x in lines if not x.startswith("#")],
    )
    kept = [r for k, r in enumerate(rows) if not 40 <= k < 45]  # five depth images missing
    (seq / "depth.txt").write_text("\n".join(header + kept) + "\n")
    out, summary = tmp_path / "out.mcap", tmp_path / "s.json"
    result = run("process", seq, out, "--summary", summary, "--quiet")
    assert result.exit_code == 0, result.output
    assert "rgb without depth: 5" in result.output  # the summary table
    data = json.loads(summary.read_text())
    assert data["frames"] == len(rows) - 5 and data["skipped"] == {"rgb without depth": 5}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["akfs"]
        flags = [m for *_, m in reader.iter_decoded_messages(topics=["/akfs/keyframe"])]
    assert json.loads(meta["skipped_by_reason"]) == {"rgb without depth": 5}
    assert len(flags) == len(rows)  # one decision or skip record per colour image
    assert sum(f.reason == "skipped: rgb without depth" for f in flags) == 5
    inspect = run("inspect", seq, "--json")
    assert json.loads(inspect.output)["skipped"] == {"rgb without depth": 5}


@pytest.mark.parametrize("damage", ["empty rgb.txt", "no pairs"])
def test_a_folder_with_nothing_to_process_is_an_input_error(tmp_path, damage):
    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    if damage == "empty rgb.txt":
        (seq / "rgb.txt").write_text("# color images\n# file: 'x'\n# timestamp filename\n")
    else:  # every depth stamp moved 1 s away from its colour image
        lines = (seq / "depth.txt").read_text().splitlines()
        shifted = [
            x if x.startswith("#") else f"{float(x.split()[0]) + 100:.6f} {x.split()[1]}"
            for x in lines
        ]
        (seq / "depth.txt").write_text("\n".join(shifted) + "\n")
    for command in ("inspect", "process"):
        args = [seq] if command == "inspect" else [seq, tmp_path / "out.mcap", "--quiet"]
        refused(run(command, *args), "rgb.txt" if damage == "empty rgb.txt" else "depth image")
    assert not (tmp_path / "out.mcap").exists()


# --- never hang -------------------------------------------------------------------------------


@pytest.mark.parametrize("before_end", [2, 3, 4, 5])
def test_an_error_near_the_end_of_the_input_ends_the_run_instead_of_hanging(
    tmp_path, work, before_end
):
    """The read-ahead thread used to wait forever on its last hand-off when the main thread
    raised a few frames before the end (observer here; a full disk or Ctrl-C there): with the
    read-ahead queue full, 3 frames before the end hung the previous code every time."""
    import threading
    import time

    from akfs_log.app.process import annotate
    from akfs_log.app.specs import OutputOptions
    from akfs_log.converters import open_source
    from akfs_log.selection.registry import make_selector

    source = open_source(work)
    last = source.length() - 1

    def observe(frame, decision, log_time):
        time.sleep(0.005)  # a slow consumer: the read-ahead queue is full
        if frame.index == last - before_end:
            raise RuntimeError("observer failed")

    outcome = {}

    def target():
        try:
            annotate(
                work,
                OutputOptions(tmp_path / "out.mcap"),
                source,
                make_selector("uniform"),
                observe=observe,
            )
        except RuntimeError as exc:
            outcome["error"] = str(exc)

    start = time.perf_counter()
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout=60)
    assert not thread.is_alive(), "process hung after an error near the end of the input"
    assert outcome == {"error": "observer failed"}
    assert time.perf_counter() - start < 30
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


# --- signals ----------------------------------------------------------------------------------


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_mid_run_removes_every_temp_file_and_exits_with_its_code(tmp_path, sig, code):
    """SIGTERM (timeout, service stop, preemption) used to leave hundreds of MB of .part and
    .convert.mcap files behind."""
    import signal
    import subprocess
    import sys
    import time

    from helpers import default_signals

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "akfs_log",
            "process",
            str(seq),
            str(out_dir / "o.mcap"),
            "--strategy",
            "adaptive",
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
    )
    deadline = time.monotonic() + 120
    while not any(p.name.endswith(".convert.mcap") for p in out_dir.iterdir()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    proc.send_signal(getattr(signal, sig))
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, (stdout, stderr)
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert list(out_dir.iterdir()) == []


@pytest.mark.parametrize("extra", [[], ["--json"]])
def test_a_closed_pipe_ends_quietly_as_unix_tools_do(extra):
    """``akfs-log inspect X | head -1`` used to end in "error: Broken pipe" and exit 1: now no
    line and SIGPIPE's exit code, 141. The read end is closed before the command writes."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "akfs_log", "inspect", str(sample_path()), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()
    stderr = proc.stderr.read()
    assert proc.wait(timeout=120) == 141 and stderr == "", stderr


def test_a_later_run_removes_the_temp_files_of_a_killed_one(tmp_path, work):
    """kill -9 leaves temporaries behind; the next run for the same output removes them."""
    out = tmp_path / "o.mcap"
    dead = 2**22 + 12345  # above the default pid_max: no such process
    stale = [
        tmp_path / f".o.mcap.akfs-tmp-{dead}-x.part",
        tmp_path / f".o.mcap.akfs-tmp-{dead}-y.convert.mcap",
    ]
    for path in stale:
        path.write_bytes(b"left by a killed run")
    other = tmp_path / f".other.mcap.akfs-tmp-{dead}-z.part"  # another output's: not ours
    other.write_bytes(b"x")
    assert run("process", work, out, "--quiet").exit_code == 0
    assert not any(p.exists() for p in stale) and other.exists() and out.exists()


def test_outputs_honour_the_umask(tmp_path, work):
    old = os.umask(0o022)
    try:
        assert run("process", work, tmp_path / "o.mcap", "--quiet").exit_code == 0
        assert run("export", tmp_path / "o.mcap", tmp_path / "kf", "--quiet").exit_code == 0
        assert (
            run("synth", tmp_path / "s", "--frames", "2", "--size", "32x24", "--quiet").exit_code
            == 0
        )
    finally:
        os.umask(old)
    assert (tmp_path / "o.mcap").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "kf").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "s").stat().st_mode & 0o777 == 0o755


# --- full disks, read-only folders ------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs: a real full disk (needs root and mount(2); skipped where not
    permitted, except under AKFS_REQUIRE_FULL_DISK, which .ci/run sets)."""
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        said = f"cannot mount a small tmpfs here: {mounted.stderr.strip()}"
        if os.environ.get("AKFS_REQUIRE_FULL_DISK"):  # .ci/run (as root): never skipped there
            pytest.fail(f"the full-disk tests are required here (AKFS_REQUIRE_FULL_DISK): {said}")
        pytest.skip(said)
    yield mnt
    subprocess.run(["umount", str(mnt)], check=True)


@pytest.mark.parametrize("command", ["process", "convert", "export", "synth", "batch", "eval"])
@pytest.mark.parametrize("fault", ["full disk", "read-only folder"])
def test_a_full_disk_or_a_read_only_folder_is_one_line_and_exit_1(
    tmp_path, work, small_disk, command, fault
):
    import json
    import subprocess

    annotated = tmp_path / "ann.mcap"
    if command == "export":
        assert run("process", work, annotated, "--quiet").exit_code == 0
    filler = []
    if command == "eval" and fault == "full disk":  # eval's tables and plots are small
        (small_disk / "filler").write_bytes(bytes(240 << 10))
        filler = ["filler"]
    if fault == "read-only folder":
        subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    target = small_disk / "o"
    args = {
        "process": ["process", work, target.with_suffix(".mcap"), "--quiet"],
        "convert": ["convert", work, target, "--quiet"],
        "export": ["export", annotated, target, "--quiet"],
        "synth": ["synth", target, "--frames", "40", "--size", "160x120", "--quiet"],
        "batch": ["batch", work, "--out-dir", target, "--workers", "1", "--quiet"],
        "eval": ["eval", work, "--strategies", "uniform", "--out", target, "--quiet"],
    }
    result = run(*args[command])
    text = result.output.strip()
    assert result.exit_code == 1, text
    assert "Traceback" not in text and "libpng" not in text
    why = "No space left" if fault == "full disk" else "Read-only"
    if command == "batch" and fault == "full disk":  # the log failed, the manifest says so
        lines = (target / "manifest.jsonl").read_text().splitlines()
        assert [json.loads(x)["status"] for x in lines] == ["failed"] and why in lines[0]
        assert sorted(p.name for p in target.iterdir()) == ["manifest.jsonl"]
        return
    assert len(text.splitlines()) == 1 and text.startswith("error: "), text
    assert why in text, text
    assert "cannot write" in text or command == "batch", text  # batch: its --out-dir itself
    assert sorted(p.name for p in small_disk.iterdir()) == filler


@pytest.mark.parametrize("room", ["none", "some"])
def test_a_full_disk_under_the_recording_is_one_line_exit_1_and_no_output(
    tmp_path, work, small_disk, room
):
    """--rrd on a full disk: Rerun printed five lines of its own, then "unexpected RuntimeError:
    File-writer thread shut down prematurely"; OUT stayed, and in some runs Rerun's flush (then
    its shutdown at exit) waited forever for its dead writer."""
    import subprocess
    import sys

    from helpers import default_signals

    if room == "none":
        (small_disk / "filler").write_bytes(bytes(250 << 10))
    out = tmp_path / "o.mcap"
    for _ in range(3):  # the writer's end is racy: its flush ended, timed out or never ended
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "akfs_log",
                "process",
                str(work),
                str(out),
                "--rrd",
                str(small_disk / "o.rrd"),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            preexec_fn=default_signals,
        )
        said = [ln for ln in result.stderr.splitlines() if not ln.startswith("note:")]
        assert result.returncode == 1, result.stderr
        assert said == [f"error: cannot write the recording {small_disk / 'o.rrd'}: No space "
                        "left on device"], result.stderr  # fmt: skip
        assert not out.exists()
        assert sorted(p.name for p in small_disk.iterdir()) == (
            ["filler"] if room == "none" else []
        )


def test_native_library_noise_does_not_reach_the_user(tmp_path):
    """libpng used to print its own 'libpng error:' line before ours."""
    import subprocess
    import sys

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    png = sorted((seq / "rgb").iterdir())[10]
    data = bytearray(png.read_bytes())
    data[300] ^= 0xFF  # inside the image data: libpng complains about it
    png.write_bytes(bytes(data))
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "akfs_log",
            "process",
            str(seq),
            str(tmp_path / "o.mcap"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"error: {seq / 'rgb.txt'}: rgb/{png.name} is not a readable PNG/JPEG (truncated or "
        "corrupt)"
    ]


def test_the_noise_filter_passes_everything_else_through_as_it_comes():
    from akfs_log.app.stderr import _Filter

    r, w = os.pipe()
    lines = _Filter(w)
    lines.feed(b"frame 3/10\r")  # a progress bar's partial line goes at once
    lines.feed(b"libpng warning: iCCP: known incorrect sRGB profile\nlib")
    assert lines.pending == b"lib"  # may still be libpng: held
    lines.feed(b"rary ok\nlibpng error: IDAT: CRC error\nCorrupt JPEG data: 2 extraneous ")
    lines.feed(b"bytes before marker 0xd9\nPremature end of JPEG file\nend")
    assert lines.pending == b""
    lines.close()
    os.close(w)
    with os.fdopen(r, "rb") as f:
        assert f.read().decode().split("\n") == [
            "frame 3/10\rlibrary ok",
            "warning: a JPEG image is damaged (libjpeg: Corrupt JPEG data: 2 extraneous bytes "
            "before marker 0xd9); it was decoded as far as it goes, and later damaged JPEG "
            "images are not reported",
            "end",
        ]


@pytest.mark.parametrize("how", [["--compression", "lz4"], ["--keyframes-only"], ["again"]])
def test_channels_without_messages_are_kept_on_every_copy_path(tmp_path, work, how):
    """OUTPUT.md promises every channel: the message-by-message copy used to drop the empty ones."""
    from mcap.reader import make_reader

    inp = rewrite(
        work,
        tmp_path / "with-empty.mcap",  # plus a channel that never got a message
        empty_channel=("/robot/bumper", {"note": "no messages"}),
    )
    out = tmp_path / "o.mcap"
    if how == ["again"]:  # re-processing an annotated output rewrites it message by message
        assert run("process", inp, tmp_path / "first.mcap", "--quiet").exit_code == 0
        inp, how = tmp_path / "first.mcap", []
    assert run("process", inp, out, *how, "--quiet").exit_code == 0
    with open(out, "rb") as f:
        topics = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert topics["/robot/bumper"].metadata == {"note": "no messages"}


# --- damaged input ------------------------------------------------------------------------------


def test_a_flipped_byte_in_an_uncompressed_chunk_is_caught_by_its_crc(tmp_path, work):
    """It used to pass with exit 0, the damaged chunk copied into the output unchanged."""
    plain = rewrite(work, tmp_path / "plain.mcap", compression="none")
    flip(plain, -100)  # inside the records
    out = tmp_path / "out.mcap"
    refused(run("process", plain, out, "--quiet"), "CRC mismatch", "damaged")
    assert not out.exists()


def flip(path, after_chunk: int):
    """Flips a bit ``after_chunk`` bytes after the end of the middle chunk (negative: inside)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    target = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[target.chunk_start_offset + target.chunk_length + after_chunk] ^= 0x01
    path.write_bytes(bytes(data))


def test_the_data_section_crc_is_read_off_the_data_end_record(tmp_path, work):
    from akfs_log.converters.containers.mcap_records import declared_data_crc

    with_crc = rewrite(work, tmp_path / "crc.mcap", compression="none", data_crc=True)
    without = rewrite(work, tmp_path / "plain.mcap", compression="none")
    with open(with_crc, "rb") as f:
        declared = declared_data_crc(f)
    # The Writer's running CRC covers every byte before the DataEnd record (13 bytes long),
    # which ends where the summary starts (the footer's first field).
    data = with_crc.read_bytes()
    summary_start = int.from_bytes(data[-(29 + 8) :][9:17], "little")
    assert declared == zlib.crc32(data[: summary_start - 13]) != 0
    with open(without, "rb") as f:
        assert declared_data_crc(f) == 0


def test_a_flipped_byte_is_caught_by_the_data_section_crc_where_chunks_have_none(tmp_path, work):
    """The copy checks the data section's CRC only where the file declares one (checking it
    costs ~1 ms per frame of a raw 640x480 log). A message's sequence number is copied as it
    is and read by nothing else: only that CRC can tell it is damaged."""
    from mcap.reader import make_reader
    from mcap.records import MessageIndex

    from akfs_log.converters.containers.mcap_records import ChunkHeader, record_at

    plain = rewrite(
        work, tmp_path / "plain.mcap", compression="none", chunk_crcs=False, data_crc=True
    )
    with open(plain, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
        chunk = sorted(chunks, key=lambda c: c.chunk_start_offset)[len(chunks) // 2]
        header = ChunkHeader.read(f, chunk.chunk_start_offset, chunk.chunk_length)
        index, _ = record_at(f, min(chunk.message_index_offsets.values()), MessageIndex)
    message = chunk.chunk_start_offset + header.records_at + index.records[0][1]
    data = bytearray(plain.read_bytes())
    data[message + 1 + 8 + 2] ^= 0x01  # after the opcode, length and channel id: the sequence
    plain.write_bytes(bytes(data))
    out = tmp_path / "out.mcap"
    refused(run("process", plain, out, "--quiet"), "data section CRC mismatch", "damaged")
    assert not out.exists()


def test_a_damaged_record_length_never_lets_the_copy_skip_a_chunk(tmp_path, work):
    """The copy walks the data section by record lengths. A message index whose length is made
    to swallow the next chunk (no other reader uses it, and it still parses) must not make the
    copy skip that chunk's messages silently: the walk is held to the summary's chunk index."""
    import struct

    from mcap.reader import make_reader

    plain = rewrite(work, tmp_path / "plain.mcap", compression="none", chunk_crcs=False)
    with open(plain, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    k = len(chunks) // 2
    here, after = chunks[k], chunks[k + 1]
    index_at = here.chunk_start_offset + here.chunk_length  # its first message index
    end = after.chunk_start_offset + after.chunk_length + after.message_index_length
    data = bytearray(plain.read_bytes())
    struct.pack_into("<Q", data, index_at + 1, end - index_at - 9)
    plain.write_bytes(bytes(data))
    out = tmp_path / "out.mcap"
    # refused: by the reader, the index longer than its chunk index allows; else by the walk
    # held to the chunk index, or by the chunk's own message indexes no longer matching its
    # messages (the swallowed ones are missing)
    result = run("process", plain, out, "--quiet")
    refused(result, "damaged")
    said = result.output
    assert f"the message index at byte {index_at} says it is {end - index_at} bytes long" in said

    assert not out.exists()


def test_allow_truncated_salvages_what_is_readable_and_says_what_was_lost(tmp_path, work):
    import json

    from mcap.reader import make_reader

    cut = tmp_path / "cut.mcap"
    data = work.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.9)])
    out, summary = tmp_path / "out.mcap", tmp_path / "s.json"
    refused(
        run("process", cut, out, "--quiet"), "truncated", "messages were read", "--allow-truncated"
    )
    result = run("process", cut, out, "--allow-truncated", "--summary", summary, "--quiet")
    assert result.exit_code == 0, result.output
    data = json.loads(summary.read_text())
    assert 0 < data["frames"] < 120 and "the rest is lost" in data["salvaged"]
    with open(out, "rb") as f:  # a whole, indexed file with every CRC right
        reader = make_reader(f, validate_crcs=True)
        counts = reader.get_summary().statistics.channel_message_counts
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["akfs"]
        assert sum(1 for _ in reader.iter_messages()) == sum(counts.values())
    assert meta["salvaged"] == data["salvaged"] and meta["frames"] == str(data["frames"])


def test_an_mcap_of_only_its_magic_and_an_unknown_encoding_are_one_line(tmp_path, work):
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(b"\x89MCAP0\r\n")
    for command in ("inspect", "process"):
        args = [magic] if command == "inspect" else [magic, tmp_path / "o.mcap", "--quiet"]
        refused(run(command, *args), "magic.mcap")
    odd = rewrite(
        work,
        tmp_path / "odd.mcap",
        encoding=lambda ch: "flatbuffer" if ch.topic == "/camera/rgb" else ch.message_encoding,
    )
    refused(run("inspect", odd), "unsupported", "flatbuffer")


@pytest.mark.parametrize(
    "damage", ["bomb", "size", "symlink", "symlinked rgb/", "depth scale", "distortion"]
)
def test_bad_values_are_refused_by_inspect_and_process_alike(tmp_path, damage):
    """Each was accepted before: a 20000x20000 PNG header (2.5 GB decoded), a camera.json size
    the images contradict, a symlink out of the folder, depth scale 0, distortion [1, "x"]."""
    import json
    import struct
    import zlib

    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    first = sorted((seq / "rgb").iterdir())[0]
    camera = json.loads((seq / "camera.json").read_text())
    if damage == "bomb":  # a valid PNG header declaring 20000x20000 pixels
        ihdr = struct.pack(">IIBBBBB", 20000, 20000, 8, 2, 0, 0, 0)
        first.write_bytes(
            b"\x89PNG\r\n\x1a\n"
            + struct.pack(">I", 13)
            + b"IHDR"
            + ihdr
            + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
            + b"\0" * 1000
        )
        expect = "20000x20000"
    elif damage == "size":
        camera["width"] = 320
        expect = "320x120"
    elif damage == "symlink":
        outside = tmp_path / "elsewhere.png"
        shutil.copy(first, outside)
        first.unlink()
        first.symlink_to(outside)
        expect = "leaves the dataset folder"
    elif damage == "symlinked rgb/":
        shutil.move(seq / "rgb", tmp_path / "rgb-elsewhere")
        (seq / "rgb").symlink_to(tmp_path / "rgb-elsewhere")
        expect = "leaves the dataset folder"
    elif damage == "depth scale":
        camera["depth_scale"] = 0
        expect = "depth_scale"
    else:
        camera["distortion"] = [1, "x"]
        expect = "camera.json"
    (seq / "camera.json").write_text(json.dumps(camera))
    refused(run("inspect", seq), expect)
    refused(run("process", seq, tmp_path / "o.mcap", "--quiet"), expect)
    assert not (tmp_path / "o.mcap").exists()


def test_a_depth_scale_of_0_is_refused_not_replaced_by_the_default(tmp_path):
    refused(
        run("process", sample_path(), tmp_path / "o.mcap", "--depth-scale", "0", "--quiet"),
        "--depth-scale",
    )


def test_a_channel_depth_scale_that_is_not_a_positive_number_is_an_input_error(tmp_path, work):
    for bad in ("abc", "0", "-1000"):

        def with_bad_scale(channel, bad=bad):
            meta = dict(channel.metadata)
            return {**meta, "depth_scale": bad} if "depth_scale" in meta else meta

        inp = rewrite(work, tmp_path / f"scale-{bad}.mcap", metadata=with_bad_scale)
        refused(run("process", inp, tmp_path / "o.mcap", "--quiet"), "depth_scale", repr(bad))


def test_an_input_named_like_a_stale_temporary_is_never_removed(tmp_path, tiny):
    """A dead pid in the name is not proof: the path is this run's input (and a folder must
    hold akfs-log's marker)."""
    import shutil

    dead = 3999999
    log = tmp_path / "src.mcap"
    assert CliRunner().invoke(main, ["convert", str(tiny), str(log), "--quiet"]).exit_code == 0
    named = tmp_path / f".o.mcap.akfs-tmp-{dead}-abc.mcap"
    shutil.copy(log, named)
    result = CliRunner().invoke(main, ["process", str(named), str(tmp_path / "o.mcap"), "--quiet"])
    assert result.exit_code == 0, result.output
    assert named.is_file()  # still there, and it was read
    folder = tmp_path / f".p.mcap.akfs-tmp-{dead}-xyz"
    shutil.copytree(tiny, folder)
    result = CliRunner().invoke(main, ["process", str(folder), str(tmp_path / "p.mcap"), "--quiet"])
    assert result.exit_code == 0, result.output
    assert (folder / "rgb.txt").is_file()
    stale = tmp_path / f".q.mcap.akfs-tmp-{dead}-old.part"  # one of ours: a file, no input
    stale.write_bytes(b"partial")
    foreign = tmp_path / f".q.mcap.akfs-tmp-{dead}-dir"  # a folder without the marker
    foreign.mkdir()
    result = CliRunner().invoke(main, ["process", str(log), str(tmp_path / "q.mcap"), "--quiet"])
    assert result.exit_code == 0 and not stale.exists() and foreign.is_dir()


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_an_output_on_a_fifo_or_a_device_is_refused_even_with_force(tmp_path, kind):
    import os

    from akfs_log.samples import sample_path

    node = tmp_path / "o.mcap"
    if kind == "fifo":
        os.mkfifo(node)
    else:
        node.symlink_to("/dev/null")
    for args in (["o.mcap"], ["x.mcap", "--summary", "o.mcap"]):
        target = [str(tmp_path / a) if a.endswith(".mcap") else a for a in args]
        result = CliRunner().invoke(
            main, ["process", str(sample_path()), *target, "--force", "--quiet"]
        )
        assert result.exit_code == 2, result.output
        assert "not a regular file" in result.output and len(result.output.splitlines()) == 1
    assert node.is_fifo() if kind == "fifo" else node.is_symlink()


def test_a_second_run_does_not_replace_an_output_another_run_claimed(tmp_path):
    from akfs_log.errors import ConfigError
    from akfs_log.sinks.atomic import atomic_file

    out = tmp_path / "o.mcap"
    with pytest.raises(ConfigError, match="written by another run"), atomic_file(out, False) as tmp:
        tmp.write_bytes(b"mine")
        out.write_bytes(b"theirs")  # the other run finished first
    assert out.read_bytes() == b"theirs"
    assert [p.name for p in tmp_path.iterdir()] == ["o.mcap"]  # no temporary left
    with atomic_file(out, True) as tmp:  # --force: replaced
        tmp.write_bytes(b"mine")
    assert out.read_bytes() == b"mine"


def test_demo_and_eval_write_into_a_foreign_folder_only_with_force(tmp_path, tiny):
    demo = ["demo", "--sample", str(tiny), "--quiet", "--out-dir"]
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "summary.json").write_text("my notes")
    result = CliRunner().invoke(main, [*demo, str(foreign)])
    assert result.exit_code == 2 and "did not make" in result.output, result.output
    assert (foreign / "summary.json").read_text() == "my notes"
    fresh = tmp_path / "demo-out"
    assert CliRunner().invoke(main, [*demo, str(fresh)]).exit_code == 0
    again = CliRunner().invoke(main, [*demo, str(fresh)])
    assert again.exit_code == 0, again.output  # its own folder: a second demo needs no --force
    args = ["eval", str(tiny), "--strategies", "uniform", "--kfcr", "75", "--quiet"]
    result = CliRunner().invoke(main, [*args, "--out", str(foreign)])
    assert result.exit_code == 2 and "did not make" in result.output, result.output
    ev = tmp_path / "ev"
    assert CliRunner().invoke(main, [*args, "--out", str(ev)]).exit_code == 0
    (ev / "rd_old_metric.png").write_bytes(b"an earlier run's plot")
    assert CliRunner().invoke(main, [*args, "--out", str(ev)]).exit_code == 0
    assert not (ev / "rd_old_metric.png").exists()  # the folder holds this run's results only


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_at_any_moment_is_one_line_and_its_code_never_an_output(tmp_path, sig, code):
    """A signal in the first ~0.2 s printed a traceback (exit -2) or nothing (exit -15); at
    ~0.4 s, swallowed while a generator closed, the run went on and exited 0 with OUT written.
    Now, whenever it comes: its exit code, at most the one line, and no output or temporary."""
    import signal
    import subprocess
    import sys
    import time

    from helpers import default_signals

    number = getattr(signal, sig)
    # counted from akfs-log's first line, which sets both handlers: before it the interpreter's
    # own default applies (~20-40 ms, but over 100 ms on a loaded machine, where a SIGINT then
    # ended the interpreter's start-up with "Fatal Python error", exit 1)
    for delay in (0.0, 0.1, 0.2, 0.35, 0.5, 0.8, 1.1):
        out = tmp_path / f"o{delay}.mcap"
        proc = subprocess.Popen(
            [sys.executable, "-m", "akfs_log", "process", str(sample_path()), str(out), "--quiet"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=default_signals,
        )
        _wait_for_handler(proc.pid, signal.SIGTERM)
        time.sleep(delay)
        proc.send_signal(number)
        stdout, stderr = proc.communicate(timeout=60)
        said = (stdout + stderr).strip()
        if proc.returncode == 0:  # it finished before the signal came: a whole output
            assert out.is_file(), said
            continue
        assert proc.returncode == code, (delay, proc.returncode, said)
        assert "Traceback" not in said and "Exception ignored" not in said, said
        assert said in ("", f"error: {'interrupted' if code == 130 else 'terminated'}"), said
        assert not out.exists(), delay
    assert not [p for p in tmp_path.iterdir() if ".akfs-tmp" in p.name]


def _wait_for_handler(pid: int, sig: int) -> None:
    """Until process ``pid`` catches ``sig`` (its SigCgt mask in /proc says so)."""
    import time

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/status") as status:
            caught = next(int(ln.split()[1], 16) for ln in status if ln.startswith("SigCgt:"))
        if caught >> (sig - 1) & 1:
            return
        time.sleep(0.002)
    raise AssertionError(f"process {pid} never caught signal {sig}")


@pytest.mark.parametrize("crcs", [False, True])
def test_a_chunk_that_lies_about_its_size_is_refused_not_copied(tmp_path, work, crcs):
    """Found by the fuzzer once mcapcheck checked every chunk-index field: a chunk whose header
    declares one byte fewer records than it holds was copied, exit 0, and the output's chunk
    index repeated the lie. The chunk is damaged: one line, exit 2, no output."""
    import struct

    from mcap.reader import make_reader

    plain = rewrite(work, tmp_path / "plain.mcap", compression="none", chunk_crcs=crcs)
    with open(plain, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    at = chunks[len(chunks) // 2].chunk_start_offset
    data = bytearray(plain.read_bytes())
    size_at = at + 9 + 16  # opcode, length, then message start and end times
    (size,) = struct.unpack_from("<Q", data, size_at)
    struct.pack_into("<Q", data, size_at, size - 1)
    plain.write_bytes(bytes(data))
    out = tmp_path / "out.mcap"
    refused(
        run("process", plain, out, "--quiet"),
        f"the chunk at byte {at} declares {size - 1} bytes of records and holds {size}",
    )
    assert not out.exists()
