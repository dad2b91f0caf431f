"""Issue 38's reproducers (the second outside trial), run as a user runs them: each a child
``akfs-log`` under a 1 GiB address-space limit, its exit code, wall time, peak RSS, first stderr
line, whether the input is unchanged and what it left behind (temp folder and beside the
input) printed in a table. Every case is also a test in tests/test_hostile_logs.py (named).

    python tests/bench/hardening_38.py

Not here yet: 8 (signals during batch) and the signal loop under load.
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
import subprocess
import sys
import tempfile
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


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="akfs-evidence-38-"))
    rows = []

    def case(item, name, test, args, watched, **kw):
        before, temps, beside = digest(watched), temp_entries(), set(watched.parent.iterdir())
        code, s, mb, first = run(args, limit=GIB, **kw)
        left = sorted(temp_entries() - temps) + sorted(
            p.name for p in set(watched.parent.iterdir()) - beside
        )
        kept = "unchanged" if digest(watched) == before else "CHANGED"
        rows.append((item, name, test, code, s, mb, kept, left or "-", first))
        print(f"{item:>3} {name}: exit {code}, {s:.1f} s, {mb:.0f} MB, input {kept}, left "
              f"{left or 'nothing'}: {first}", flush=True)  # fmt: skip

    def fresh(name: str) -> Path:
        folder = tmp / name
        folder.mkdir()
        return folder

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
                 "meanwhile_is_not_replaced", codes, 0, 0, "-", "-", " | ".join(said)))  # fmt: skip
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
    import signal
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
                 "command_succeeded_neither_kills_it_nor_hides_its_output", "-", 0, 0, "-", "-",
                 said))  # fmt: skip
    print(f"  9 late signals: {said}", flush=True)
    print()
    print("| # | case | test | exit | s | peak RSS MB | input | left behind | first stderr line |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for item, name, test, code, s, mb, kept, left, first in rows:
        print(f"| {item} | {name} | `{test}` | {code} | {s:.1f} | {mb:.0f} | {kept} | {left} | "
              f"{first} |")  # fmt: skip
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
