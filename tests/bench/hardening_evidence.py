"""Issue 25's reproducers, run as a user runs them: each as a child ``akfs-log`` whose exit code,
wall time, peak RSS and first stderr line are printed in a table (the bombs under a 1 GiB
address-space limit).

    python tests/bench/hardening_evidence.py

Every case is also a test (named in the table); this prints what the tests assert, measured.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import bombs  # noqa: E402

from akfs_log.samples import sample_path  # noqa: E402
from akfs_log.synthetic import render_frames  # noqa: E402

GIB = 1 << 30


def run(args, limit: int | None = None, signal_after: tuple[int, float] | None = None):
    """(exit code, seconds, peak RSS in MB, first stderr line) of ``akfs-log ARGS``."""

    def child_setup():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if limit:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    start = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, "-m", "akfs_log", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=child_setup,
    )
    if signal_after:
        time.sleep(signal_after[1])
        child.send_signal(signal_after[0])
    _, status, usage = os.wait4(child.pid, 0)
    err = child.stderr.read().decode(errors="replace") if child.stderr else ""
    child.returncode = os.waitstatus_to_exitcode(status)
    said = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("note:")]
    first = said[0] if said else "(nothing)"
    more = f" (+{len(said) - 1} more)" if len(said) > 1 else ""
    return child.returncode, time.perf_counter() - start, usage.ru_maxrss / 1024, first + more


def png_bomb(path: Path, side: int = 16384) -> None:
    """A real RGB PNG of side x side zeros (805 MB inflated at 16384), written by streaming."""
    raw = zlib.compressobj(9)
    row = bytes(1 + side * 3)
    body = b"".join(raw.compress(row) for _ in range(side)) + raw.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data)
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")
    )


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="akfs-evidence-"))
    rows = []

    def case(item, name, test, args, **kw):
        code, s, mb, first = run(args, **kw)
        rows.append((item, name, test, code, s, mb, first))
        print(f"{item:>3} {name}: exit {code}, {s:.1f} s, {mb:.0f} MB: {first}", flush=True)

    def seq(name):
        root = tmp / name
        shutil.copytree(sample_path(), root)
        return root

    out = tmp / "o.mcap"
    z = bombs.zstd_chunk_mcap(tmp / "zstd-bomb.mcap", int(4.5 * GIB))
    case(1, "zstd chunk -> 4.5 GiB", "test_a_zstd_chunk_bomb_is_refused_in_1_gib",
         ["process", z, out, "--quiet"], limit=GIB)  # fmt: skip
    frames = [r.frame for r in render_frames("walking", frames=4, size=(32, 24), seed=1)]
    b = bombs.bz2_chunk_bag(tmp / "bz2-bomb.bag", frames, int(4.5 * GIB))
    case(1, "bz2 bag chunk -> 4.5 GiB", "test_a_bz2_chunk_bomb_in_a_ros1_bag_is_refused_in_1_gib",
         ["process", b, out, "--quiet"], limit=GIB)  # fmt: skip
    s = seq("png-bomb")
    png_bomb(sorted((s / "rgb").iterdir())[1])
    case(1, "16384^2 PNG (805 MB inflated)", "test_image_bombs_and_other_formats_are_refused_"
         "before_decoding", ["process", s, out, "--quiet"], limit=GIB)  # fmt: skip
    s = seq("jpeg-bomb")
    sorted((s / "rgb").iterdir())[1].write_bytes(bombs.fill_byte_jpeg())
    case(2, "fill byte before SOF, 24000^2", "test_a_tum_image_that_lies_is_refused_in_1_gib",
         ["process", s, out, "--quiet"], limit=GIB)  # fmt: skip
    s = seq("fifo")
    target = sorted((s / "rgb").iterdir())[2]
    target.unlink()
    os.mkfifo(target)
    case(3, "FIFO as rgb/x.png", "test_special_files_in_a_tum_folder_are_refused_without_blocking",
         ["process", s, out, "--quiet"])  # fmt: skip
    s = seq("devzero")
    (s / "depth.txt").unlink()
    (s / "depth.txt").symlink_to("/dev/zero")
    case(3, "depth.txt -> /dev/zero", "test_special_files_in_a_tum_folder_are_refused_without_"
         "blocking", ["inspect", s])  # fmt: skip
    for sig, at in ((signal.SIGINT, 0.1), (signal.SIGTERM, 0.1), (signal.SIGINT, 0.4),
                    (signal.SIGTERM, 1.5)):  # fmt: skip
        case(4, f"{signal.Signals(sig).name} at {at} s", "test_a_signal_at_any_moment_is_one_"
             "line_and_its_code_never_an_output", ["process", sample_path(), out, "--quiet"],
             signal_after=(sig, at))  # fmt: skip
        assert not out.exists()
    (tmp / "taken.rrd").write_bytes(b"someone else's")
    case(6, "--rrd on an existing file", "test_the_rrd_is_written_atomically_and_replaced_only_"
         "with_force", ["process", sample_path(), out, "--rrd", tmp / "taken.rrd",
         "--quiet"])  # fmt: skip
    stale = tmp / ".o.mcap.akfs-tmp-3999999-abc.mcap"
    conv = tmp / "conv.mcap"
    subprocess.run([sys.executable, "-m", "akfs_log", "convert", sample_path(), conv, "--quiet"],
                   check=True, capture_output=True)  # fmt: skip
    shutil.copy(conv, stale)
    case(7, "input named like a stale temporary", "test_an_input_named_like_a_stale_temporary_"
         "is_never_removed", ["process", stale, out, "--quiet"])  # fmt: skip
    rows[-1] = (*rows[-1][:6], rows[-1][6] + f"; input kept: {stale.exists()}")
    out.unlink(missing_ok=True)
    fifo = tmp / "fifo.mcap"
    os.mkfifo(fifo)
    case(8, "OUT on a FIFO with --force", "test_an_output_on_a_fifo_or_a_device_is_refused_even_"
         "with_force", ["process", sample_path(), fifo, "--force", "--quiet"])  # fmt: skip
    foreign = tmp / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    case(9, "demo into a folder akfs-log did not make", "test_demo_and_eval_write_into_a_"
         "foreign_folder_only_with_force", ["demo", "--out-dir", foreign, "--quiet"])  # fmt: skip
    s = seq("other-clock")
    gt = s / "groundtruth.txt"
    gt.write_text("".join(
        ln if ln.startswith("#") or not ln.strip()
        else f"{float(ln.split()[0]) + 1e6:.4f} {' '.join(ln.split()[1:])}\n"
        for ln in gt.read_text().splitlines(keepends=True)
    ))  # fmt: skip
    case(11, "no usable frame (poses in another clock)", "test_no_usable_frame_is_an_input_"
         "error_with_the_two_clocks", ["process", s, out, "--quiet"])  # fmt: skip
    case(12, "--intrinsics 1,2,3", "test_bad_options_and_paths_are_one_line_with_the_right_code",
         ["process", sample_path(), out, "--intrinsics", "1,2,3", "--quiet"])  # fmt: skip
    case(12, "export of a missing file", "test_bad_options_and_paths_are_one_line_with_the_right_"
         "code", ["export", tmp / "missing.mcap", tmp / "exp"])  # fmt: skip
    data = bytearray(conv.read_bytes())
    struct.pack_into("<Q", data, len(data) - 8 - 20, len(data) * 4)  # summary_start past EOF
    (tmp / "footer.mcap").write_bytes(bytes(data))
    case(12, "footer summary_start past EOF", "test_a_damaged_summary_is_said_by_inspect_and_"
         "process_alike", ["process", tmp / "footer.mcap", out, "--quiet"])  # fmt: skip
    s = seq("jpeg-damaged")
    bombs.damage_jpegs(sorted((s / "rgb").iterdir())[5:9])
    case(13, "4 damaged JPEGs, 2 passes", "test_damaged_jpegs_give_one_warning_for_the_whole_run",
         ["process", s, out, "--quiet", "--force"])  # fmt: skip
    dotted = seq("run.2024.01")
    case(13, "input name with dots, --rrd", "test_an_input_named_with_dots_records_without_"
         "rerun_warnings", ["process", dotted, out, "--rrd", tmp / "d.rrd", "--quiet",
         "--force"])  # fmt: skip
    s = seq("noinfo")
    (s / "camera.json").unlink()
    case(13, "default intrinsics warning", "test_a_warning_is_said_once_however_often_the_"
         "source_is_opened", ["process", s, out, "--quiet", "--force"])  # fmt: skip
    print()
    print("| item | case | test | exit | s | peak RSS MB | first stderr line |")
    print("|---|---|---|---|---|---|---|")
    for item, name, test, code, s, mb, first in rows:
        print(f"| {item} | {name} | `{test}` | {code} | {s:.1f} | {mb:.0f} | {first} |")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
