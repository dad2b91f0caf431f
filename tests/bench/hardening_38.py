"""Issue 38's reproducers (the second outside trial), run as a user runs them: each a child
``akfs-log`` under a 1 GiB address-space limit, its exit code, wall time, peak RSS, first stderr
line, whether the input is unchanged and what it left behind (temp folder and beside the
input) printed in a table. Every case is also a test in tests/test_hostile_logs.py (named).

    python tests/bench/hardening_38.py

Disk: the peak bytes, sampled every 20 ms, of what appeared in TMPDIR (akfs-*) and in the
case's own folder while the command ran (the inflated copy of a file-compressed bag, outputs,
temporaries). The signal loop under load is ``pytest -m stress -s`` (tests/test_stress.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bombs  # noqa: E402
import test_hostile_logs as t  # noqa: E402
from hardening_evidence import GIB, run  # noqa: E402

from akfs_log.samples import sample_path  # noqa: E402


def digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file() and not p.is_symlink():
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


def temp_entries() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).iterdir() if p.name.startswith("akfs")}


def _bytes_in(roots: list[Path]) -> int:
    total = 0
    for root in roots:
        for folder, _, files in os.walk(root):
            for name in files:
                with contextlib.suppress(OSError):
                    total += os.lstat(os.path.join(folder, name)).st_blocks * 512
    return total


class DiskPeak:
    """The peak of the bytes new in ``folder`` and in TMPDIR's akfs-* entries, while running."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.peak, self.done = folder, 0, threading.Event()
        self.base = _bytes_in([folder])
        self.temps = temp_entries()
        self.thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        tmp = Path(tempfile.gettempdir())
        while not self.done.wait(0.02):
            new = [tmp / n for n in temp_entries() - self.temps]
            now = _bytes_in([self.folder]) - self.base + _bytes_in(new)
            self.peak = max(self.peak, now)

    def __enter__(self) -> DiskPeak:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.done.set()
        self.thread.join()


def run_case(rows, item, name, test, args, watched, output=None, **kw) -> None:
    """``akfs-log ARGS`` as a user runs it (under the 1 GiB limit), its row added to ``rows``
    and printed: exit code, seconds, peak RSS and disk, whether ``watched`` (the input) is
    unchanged, what was left beside it or in TMPDIR (``output``, of a run that succeeded, is
    its own), its first stderr line."""
    before, temps, beside = digest(watched), temp_entries(), set(watched.parent.iterdir())
    with DiskPeak(watched.parent) as disk:
        code, s, mb, first = run(args, limit=GIB, **kw)
    made = {str(output)} if code == 0 and output else set()  # the run's own, it succeeded
    left = sorted(temp_entries() - temps) + sorted(
        p.name for p in set(watched.parent.iterdir()) - beside if str(p) not in made
    )
    kept = "unchanged" if digest(watched) == before else "CHANGED"
    mb = f"{mb:.0f} / {disk.peak / 1e6:.1f}"
    rows.append((item, name, test, code, s, mb, kept, left or "-", first))
    print(f"{item:>3} {name}: exit {code}, {s:.1f} s, {mb} MB RSS / disk, input {kept}, "
          f"left {left or 'nothing'}: {first}", flush=True)  # fmt: skip


def fresh_folder(tmp: Path, name: str) -> Path:
    folder = tmp / name
    folder.mkdir()
    return folder


def print_table(rows) -> None:
    print()
    print("| # | case | test | exit | s | peak MB: RSS / disk | input | left behind | first "
          "stderr line |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for item, name, test, code, s, mb, kept, left, first in rows:
        print(f"| {item} | {name} | `{test}` | {code} | {s:.1f} | {mb} | {kept} | {left} | "
              f"{first} |")  # fmt: skip


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="akfs-evidence-38-"))
    rows = []

    def case(*args, **kw):
        run_case(rows, *args, **kw)

    def fresh(name: str) -> Path:
        return fresh_folder(tmp, name)

    # 1: rosbag2 inflation (a storage file of another name, file- and message-compressed)
    d = fresh("dat")
    bag = t._small_rosbag2(d / "bag")
    (storage,) = bag.glob("*.mcap")
    storage.unlink()
    bombs.zstd_chunk_mcap(bag / "bag_0.dat", int(4.5 * GIB))
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"- {storage.name}", "- bag_0.dat"))
    case(1, "MCAP chunk bomb as bag_0.dat", "test_an_mcap_chunk_bomb_as_a_storage_file_of_any_"
         "name_is_refused", ["inspect", bag], bag)  # fmt: skip
    d = fresh("file")
    bag = t._file_compressed_bag(d / "bag")
    (storage,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    import zstandard

    with open(bag / "bag_0.dat", "wb") as f, zstandard.ZstdCompressor(1).stream_writer(f) as w:
        for _ in range(6 << 10):
            w.write(bytes(1 << 20))
    storage.unlink()
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"- {storage.name}", "- bag_0.dat"))
    case(2, "file-compressed, 6 GiB of zeros", "test_a_zstd_bomb_as_a_file_compressed_storage_"
         "file_is_refused_within_its_limit", ["inspect", bag], bag)  # fmt: skip
    d = fresh("message")
    bag = t._file_compressed_bag(d / "bag", "sqlite3", mode="message")
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as con:
        (topic,) = con.execute("SELECT id FROM topics WHERE name = '/tf'").fetchone()
        packed = zstandard.ZstdCompressor(level=1).compress(bytes(2 * GIB - 1))
        con.execute("UPDATE messages SET data = ? WHERE topic_id = ?", (packed, topic))
    case(1, "message-compressed 2 GiB payload", "test_a_message_compressed_bag_reads_and_a_zstd_"
         "bomb_message_is_refused", ["inspect", bag], bag)  # fmt: skip
    # 3, 4: a stale record length before a chunk; export before any check
    d = fresh("stale")
    stale = bombs.indexed_zstd_bomb(d / "stale.mcap", 4 * GIB)
    for command in (["inspect", stale], ["export", stale, d / "DIR"]):
        case(3 if command[0] == "inspect" else 4, f"stale record length: {command[0]}",
             "test_a_stale_record_length_before_a_chunk_does_not_skip_the_inflation_check",
             command, stale)  # fmt: skip
    # 6: TF depth and order
    d = fresh("tf")
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera

    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    for depth in (2000, 20_000):
        bag = d / f"deep{depth}"
        t.write_deep_tf(bag, frames, depth)
        case(6, f"static TF chain of {depth}", "test_a_tf_chain_deeper_than_tf2_allows_is_"
             "refused_in_one_line", ["process", bag, d / "o.mcap"], bag)  # fmt: skip
    bag = d / "decreasing"
    t.write_tf_burst(bag, frames, 250_000)
    case(6, "250k transforms, decreasing stamps", "test_a_tf_message_of_a_quarter_million_"
         "transforms_is_refused_before_it_is_parsed", ["process", bag, d / "o2.mcap"],
         bag)  # fmt: skip
    # 5: RVL depth of an honest size, every image padded with 16 MiB of zeros (documented:
    # decoded as far as the stream reaches, the padding never inflated: a normal run, exit 0)
    import random

    import hostile_mutants

    d = fresh("rvl")
    bag = d / "rvl"
    hostile_mutants.rvl_padded(bag, frames, random.Random(5), "every image padded", 16 << 20)
    out = d / "o.mcap"
    case(5, "RVL images padded with 16 MiB of zeros", "test_an_rvl_stream_padded_with_zeros_"
         "decodes_in_bounded_memory", ["process", bag, out], bag, out)  # fmt: skip
    (d / "o.mcap").unlink(missing_ok=True)
    # 7: an output through a link inside the input
    d = fresh("link")
    seq = d / "seq"
    shutil.copytree(sample_path(), seq)
    target = d / "elsewhere.txt"
    shutil.move(seq / "groundtruth.txt", target)
    (seq / "groundtruth.txt").symlink_to(target)
    case(7, "OUT = groundtruth.txt's target, --force", "test_an_output_never_replaces_what_a_"
         "link_inside_an_input_points_to", ["process", seq, target, "--force"], target)  # fmt: skip
    # 10: two exports into one new DIR at once
    d = fresh("two")
    annotated = d / "a.mcap"
    subprocess.run([sys.executable, "-m", "akfs_log", "process", sample_path(), annotated,
                    "--quiet"], check=True, capture_output=True)  # fmt: skip
    both = [subprocess.Popen([sys.executable, "-m", "akfs_log", "export", annotated, d / "DIR"],
                             stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
            for _ in range(2)]  # fmt: skip
    codes = [p.wait() for p in both]
    said = [p.stderr.read().decode().strip() for p in both if p.stderr]
    rows.append((10, "two exports into one new DIR", "test_a_folder_output_made_by_another_run_"
                 "meanwhile_is_not_replaced", codes, 0, "-", "-", "-",
                 " | ".join(said)))  # fmt: skip
    print(f" 10 two exports at once: exit codes {codes}: {said}", flush=True)
    # 11, 12, 13: bad input said as a bug, several lines, warnings
    d = fresh("bad")
    for name, change in (
        ("invalid metadata.yaml", lambda text: "rosbag2_bagfile_information:\n  x: [\n"),
        ("garbage offered_qos_profiles", lambda text: text.replace(
            "offered_qos_profiles: []", 'offered_qos_profiles: "- !!python/object: x"', 1)),
    ):  # fmt: skip
        bag = t._small_rosbag2(d / name.split()[0])
        (bag / "metadata.yaml").write_text(change((bag / "metadata.yaml").read_text()))
        case(12, name, "test_a_yaml_error_in_a_bag_s_metadata_is_one_line", ["inspect", bag], bag)
    bag = t._small_rosbag2(d / "starting")
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    start = text.split("starting_time:\n    nanoseconds_since_epoch: ")[1].split("\n")[0]
    meta.write_text(text.replace(f"nanoseconds_since_epoch: {start}",
                                 f"nanoseconds_since_epoch: {2**70}"))  # fmt: skip
    case(11, "starting_time 2^70", "test_a_start_time_past_the_years_a_date_holds_is_shown_not_"
         "a_crash", ["inspect", bag], bag)  # fmt: skip
    bag = t._small_rosbag2(d / "notzstd")
    (storage,) = bag.glob("*.mcap")
    storage.rename(storage.with_name(storage.name + ".zstd"))
    text = (bag / "metadata.yaml").read_text()
    text = text.replace("compression_mode: ''", "compression_mode: file")
    text = text.replace("compression_format: ''", "compression_format: zstd")
    (bag / "metadata.yaml").write_text(text.replace(f"- {storage.name}\n",
                                                    f"- {storage.name}.zstd\n"))  # fmt: skip
    case(11, "file mode on a storage file that is not zstd", "test_a_file_compressed_bag_whose_"
         "file_is_not_zstd_is_bad_input", ["process", bag, d / "o4.mcap"], bag)  # fmt: skip
    for coefficients in (1, 3):

        def fewer(topic, msg, n=coefficients):
            if topic.endswith("depth/camera_info"):
                msg.d = np.full(n, 0.01)

        bag = t._unaligned_with(fresh(f"d{coefficients}"), fewer)
        case(
            11,
            f"depth camera info with {coefficients} D",
            "test_depth_camera_info_with_too_few_distortion_coefficients_is_bad_input",
            ["process", bag, d / "o.mcap"],
            bag,
        )

    def far(topic, msg):
        if topic == "/tf_static":
            for tr in msg.transforms:
                if tr.child_frame_id.endswith("depth_optical_frame"):
                    tr.transform.translation.x = 1e200

    bag = t._unaligned_with(fresh("far"), far)
    case(13, "depth TF translation 1e200", "test_a_depth_camera_1e200_m_from_the_colour_camera_"
         "is_bad_input_not_warnings", ["process", bag, d / "o3.mcap"], bag)  # fmt: skip
    # 9: a signal near the end of export (the finished output must not outlive an exit 130/143)
    d = fresh("late")
    annotated = d / "a.mcap"
    subprocess.run([sys.executable, "-m", "akfs_log", "process", sample_path(), annotated,
                    "--quiet"], check=True, capture_output=True)  # fmt: skip
    import random
    import time

    rng, wrong, runs = random.Random(9), [], 30
    for _ in range(runs):
        out = d / "DIR"
        shutil.rmtree(out, ignore_errors=True)
        child = subprocess.Popen([sys.executable, "-m", "akfs_log", "export", annotated, out],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
        at = rng.uniform(0.5, 1.5)
        time.sleep(at)
        child.send_signal(rng.choice([signal.SIGINT, signal.SIGTERM]))
        err = child.stderr.read().decode() if child.stderr else ""
        code, lines = child.wait(), [ln for ln in err.splitlines() if ln.strip()]
        if not ((code in (130, 143) and len(lines) == 1 and not out.exists())
                or (code == 0 and out.exists() and not lines)):  # fmt: skip
            wrong.append(f"{at:.2f} s: exit {code}, output {out.exists()}, {len(lines)} lines")
    said = f"{runs - len(wrong)} of {runs} right" + (f"; {wrong}" if wrong else "")
    rows.append((9, f"export, a signal at 0.5-1.5 s ({runs} runs)", "test_a_signal_after_a_"
                 "command_succeeded_neither_kills_it_nor_hides_its_output", "-", 0, "-", "-", "-",
                 said))  # fmt: skip
    print(f"  9 late signals: {said}", flush=True)
    # 8: a signal to batch's process group (a terminal's Ctrl-C, timeout's SIGTERM)
    moments = ("workers starting", "first log done")
    for sig, when in [(s, w) for w in moments for s in (signal.SIGINT, signal.SIGTERM)]:
        rows.append(batch_signal(fresh(f"batch-{sig.name}-{when[0]}"), sig, when))
        print(f"  8 {rows[-1][1]}: {rows[-1][3:]}", flush=True)
    print_table(rows)
    shutil.rmtree(tmp, ignore_errors=True)


def batch_signal(d: Path, sig: signal.Signals, when: str) -> tuple:
    """``batch`` of four sample copies, two workers, under the 1 GiB limit; ``sig`` to its
    process group once its workers exist or once the first log is done."""
    import json
    import resource
    import time

    logs = d / "logs"
    for i in range(4):
        shutil.copytree(sample_path(), logs / f"seq{i}")
    before, temps, out = digest(logs), temp_entries(), d / "out"

    def limited():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        resource.setrlimit(resource.RLIMIT_AS, (GIB, GIB))

    args = ["batch", logs, "--out-dir", out, "--workers", "2", "--quiet"]
    start = time.perf_counter()
    with DiskPeak(d) as disk:
        child = subprocess.Popen([sys.executable, "-m", "akfs_log", *map(str, args)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 preexec_fn=limited, start_new_session=True)  # fmt: skip
        while True:
            kids = subprocess.run(["pgrep", "-P", str(child.pid)], capture_output=True,
                                  text=True).stdout.split()  # fmt: skip
            ready = (
                len(kids) >= 2 if when == "workers starting" else (out / "manifest.jsonl").exists()
            )
            if ready or child.poll() is not None:
                break
            time.sleep(0.02)
        os.killpg(child.pid, sig)
        sent = time.perf_counter()
        _, status, usage = os.wait4(child.pid, 0)
        took = time.perf_counter() - sent
        err = child.stderr.read().decode() if child.stderr else ""
        time.sleep(3)  # a late output would appear now
    code = os.waitstatus_to_exitcode(status)
    said = [x for x in err.splitlines() if x.strip() and not x.startswith("     ok ")]
    listed = set()
    if (out / "manifest.jsonl").exists():
        listed = {
            json.loads(x)["output"] for x in (out / "manifest.jsonl").read_text().splitlines()
        }
    present = {str(p) for p in out.rglob("*.mcap")} if out.exists() else set()
    left = (
        sorted(temp_entries() - temps)
        + sorted(p.name for p in out.iterdir() if p.name.startswith("."))
        if out.exists()
        else sorted(temp_entries() - temps)
    )
    left += [f"unlisted {Path(p).name}" for p in sorted(present - listed)]
    kept = "unchanged" if digest(logs) == before else "CHANGED"
    mb = f"{usage.ru_maxrss / 1024:.0f} / {disk.peak / 1e6:.1f}"
    first = (said[0] if said else "(nothing)") + (
        f" (+{len(said) - 1} more)" if len(said) > 1 else ""
    )
    name = (f"batch, {sig.name} to its group ({when}; exit {took:.2f} s after; "
            f"{len(listed)} listed outputs)")  # fmt: skip
    test = "test_a_signal_to_the_process_group_stops_batch_with_one_line_and_nothing_unannounced"
    return (8, name, test, code, time.perf_counter() - start, mb, kept, left or "-", first)


if __name__ == "__main__":
    main()
