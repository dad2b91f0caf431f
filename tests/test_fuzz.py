"""A seeded mutation fuzzer over small MCAPs, a ROS 1 bag, a rosbag2 sqlite3 log, a TUM
folder and two video logs (H.264, VP9): byte mutations (flips, cuts, inserts, a chunk again)
and the semantic ones of ``mutants.py`` (damage behind fixed CRCs and indexes, nasty lengths
and summary fields, bag header fields, sqlite blobs, PNGs that lie) and ``hostile_mutants.py``
(video packets empty, cut short, of another size, labelled another codec, declaring huge
pictures in every codec's header, among others).

Each mutant goes through ``inspect`` and ``process``. Each run must end with exit 0, 1 or 2
within a timeout, print no traceback and no "unexpected" (an exception nobody mapped), leave no
file behind when it fails, and an exit-0 output must be a valid MCAP: every record readable
with every CRC checked, its indexes and statistics true to its messages (``mcapcheck``).

The default run takes ``FUZZ_DEFAULT`` mutants (under a minute); ``pytest -m fuzz -s`` takes
``FUZZ_FULL`` and prints the counts.
"""

import collections
import random
import shutil
import signal
import time

import hostile_mutants as hostile
import mcapcheck
import mutants
import pytest
import roswriters as rw
from helpers import run
from mcap.reader import make_reader

from akfs_log.synthetic import render_frames

FUZZ_DEFAULT, FUZZ_FULL = 150, 1000
TIMEOUT_S = 60
SEED = 20261214


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """A 24-frame 80x60 scene as a TUM folder and as MCAPs (zstd and uncompressed chunks, both
    several chunks long)."""
    root = tmp_path_factory.mktemp("corpus")
    tum = root / "tum"
    assert run("synth", tum, "--frames", "24", "--size", "80x60", "--quiet").exit_code == 0
    mcaps = []
    for compression in ("zstd", "none"):
        path = root / f"{compression}.mcap"
        result = run(
            "convert", tum, path, "--compression", compression, "--chunk-size", "32768", "--quiet"
        )
        assert result.exit_code == 0, result.output
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert len(summary.chunk_indexes) >= 3 and path.stat().st_size <= 2 << 20
        mcaps.append(
            (
                path,
                sorted(
                    (i.chunk_start_offset, i.chunk_start_offset + i.chunk_length)
                    for i in summary.chunk_indexes
                ),
            )
        )
    frames = [r.frame for r in render_frames("walking", frames=12, size=(80, 60), seed=3)]
    bag = rw.write_rosbag1(root / "in.bag", frames)
    sqlite = rw.write_rosbag2(root / "ros2", frames, storage="sqlite3")
    return tum, mcaps, bag, sqlite, frames[:4], hostile.video_corpus(root)


def mutate_bytes(
    data: bytes, rng: random.Random, chunks: list[tuple[int, int]]
) -> tuple[str, bytes]:
    data = bytearray(data)
    kind = rng.choice(["flip", "truncate", "insert", "duplicate", "zero", "chunk"])
    i = rng.randrange(len(data))
    n = rng.randint(1, 64)
    if kind == "flip":
        for k in rng.sample(range(len(data)), rng.randint(1, 8)):
            data[k] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        del data[i:]
    elif kind == "insert":
        data[i:i] = bytes(rng.randrange(256) for _ in range(n))
    elif kind == "duplicate":
        data[i:i] = data[i : i + n]
    elif kind == "zero":
        data[i : i + n] = bytes(len(data[i : i + n]))
    else:  # a whole chunk again, right after itself
        start, end = rng.choice(chunks)
        data[end:end] = data[start:end]
    return kind, bytes(data)


def mutate_folder(tum, target, rng: random.Random) -> str:
    shutil.copytree(tum, target)
    name = rng.choice(["rgb.txt", "depth.txt", "groundtruth.txt", "camera.json", "png"])
    if name == "png":
        path = rng.choice(sorted((target / rng.choice(["rgb", "depth"])).iterdir()))
    else:
        path = target / name
    data = path.read_bytes()
    if name != "png" and rng.random() < 0.5:  # text-aware: swap in a nasty token
        tokens = data.split(b" ")
        if tokens:
            k = rng.randrange(len(tokens))
            tokens[k] = rng.choice(
                [
                    b"nan",
                    b"inf",
                    b"-1",
                    b"1e999999999",
                    b"0",
                    b"abc",
                    b"",
                    b'"x"',
                    b'[1, "x"]',
                    b"99999999999999999999",
                    b"\x00",
                ]
            )
            path.write_bytes(b" ".join(tokens))
            return f"{name}: token"
    kind, mutated = mutate_bytes(data, rng, [(0, len(data))])
    path.write_bytes(mutated)
    return f"{name}: {kind}"


class HungError(Exception):
    pass


def checked_run(args, out_dir):
    """One run with a timeout; returns (exit code, output text, hung)."""
    hung = []

    def alarm(*_):
        hung.append(True)
        raise HungError

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(TIMEOUT_S)
    try:
        result = run(*args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return result.exit_code, result.output, bool(hung)


FAMILIES = ["mcap bytes", "mcap bytes", "tum", "mcap rewritten", "mcap fields", "bag", "sqlite"]
FAMILIES += ["mcap stale", *hostile.FOLDER_KINDS]  # the second outside trial's kinds
FAMILIES += ["video"]  # the third's: video packets that lie


def make_mutant(corpus, case, k: int, rng: random.Random):
    """Mutant ``k`` in folder ``case``: (what was done, the input path)."""
    tum, mcaps, bag, sqlite, frames, videos = corpus
    family = FAMILIES[k % len(FAMILIES)]
    if family == "video":
        inp = case / "video.mcap"
        return hostile.video_packets(videos, inp, rng), inp
    source, chunks = mcaps[(k // len(FAMILIES)) % 2]
    if family in hostile.FOLDER_KINDS:
        inp = case / "bag"
        return hostile.FOLDER_KINDS[family](inp, frames, rng), inp
    if family == "tum":
        inp = case / "seq"
        if rng.random() < 0.3:  # a valid PNG that lies
            shutil.copytree(tum, inp)
            folder = inp / rng.choice(["rgb", "depth"])
            return mutants.lying_png(rng.choice(sorted(folder.iterdir())), rng), inp
        return mutate_folder(tum, inp, rng), inp
    if family == "sqlite":
        inp = case / "ros2"
        shutil.copytree(sqlite, inp)
        return mutants.sqlite_blob(next(inp.glob("*.db3")), rng), inp
    by_bytes = {  # family: (mutation of a file's bytes, the file, the mutant's name)
        "bag": (mutants.bag_fields, bag, "in.bag"),
        "mcap rewritten": (mutants.rewrite_mcap, source, "in.mcap"),
        "mcap fields": (mutants.mcap_fields, source, "in.mcap"),
        "mcap stale": (hostile.stale_length, source, "in.mcap"),
    }
    if family in by_bytes:
        mutate, original, name = by_bytes[family]
        what, data = mutate(original.read_bytes(), rng)
        inp = case / name
    else:
        kind, data = mutate_bytes(source.read_bytes(), rng, chunks)
        what, inp = f"mcap: {kind}", case / "in.mcap"
    inp.write_bytes(data)
    return what, inp


def fuzz(corpus, tmp_path, count: int, monkeypatch) -> collections.Counter:
    monkeypatch.setenv("AKFS_MAX_CHUNK_MIB", str(hostile.LIMIT_MIB))  # bombs of megabytes
    rng = random.Random(SEED)
    counts: collections.Counter = collections.Counter()
    problems = []
    for k in range(count):
        case = tmp_path / f"m{k}"
        case.mkdir()
        what, inp = make_mutant(corpus, case, k, rng)
        family = FAMILIES[k % len(FAMILIES)]
        out_dir = case / "out"
        out_dir.mkdir()
        for command in ("inspect", "process"):
            args = [command, inp] + (
                [out_dir / "o.mcap", "--quiet"] if command == "process" else []
            )
            code, text, hung = checked_run(args, out_dir)
            counts[f"{family}: {command} exit {code}"] += 1
            left = sorted(p.name for p in out_dir.iterdir())
            if hung or code not in (0, 1, 2) or "Traceback" in text or "error: unexpected" in text:
                problems.append((k, what, command, code, hung, text.strip()[-300:]))
            elif left != (["o.mcap"] if command == "process" and code == 0 else []):
                problems.append((k, what, command, code, "left files", left))
            elif command == "process" and code == 0:
                try:  # every record, every CRC; indexes and statistics true to the messages
                    mcapcheck.check_indexes(out_dir / "o.mcap")
                except Exception as exc:
                    problems.append((k, what, command, code, "invalid output", repr(exc)))
        shutil.rmtree(case)
    assert not problems, "\n".join(map(str, problems[:10]))
    return counts


def test_fuzz_default(corpus, tmp_path, monkeypatch):
    start = time.perf_counter()
    counts = fuzz(corpus, tmp_path, FUZZ_DEFAULT, monkeypatch)
    assert sum(counts.values()) == 2 * FUZZ_DEFAULT
    print(f"{FUZZ_DEFAULT} mutants in {time.perf_counter() - start:.0f} s: {dict(counts)}")


@pytest.mark.fuzz
def test_fuzz_full(corpus, tmp_path, monkeypatch):
    start = time.perf_counter()
    counts = fuzz(corpus, tmp_path, FUZZ_FULL, monkeypatch)
    print(
        f"\n{FUZZ_FULL} mutants in {time.perf_counter() - start:.0f} s: {dict(counts)}; "
        "0 tracebacks, 0 unexpected, 0 hangs, 0 invalid outputs, 0 files left behind"
    )
