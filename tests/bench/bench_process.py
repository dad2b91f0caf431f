"""End-to-end ``process`` speed and memory on 640x480 synthetic MCAP logs (PNG colour, 16-bit
depth), and a decode-only pass over the same file.

Run: ``python tests/bench/bench_process.py [--frames 1000] [--long 3000]`` (or ``pytest -m bench
-s tests/bench``). Prints figures; asserts nothing. Peak RSS is measured in a fresh child process
per run (its ``VmHWM``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def make_log(path: Path, frames: int, base: int = 1000) -> None:
    """Renders ``base`` frames of 'walking' once and repeats them (shifted in time) to
    ``frames``."""
    import dataclasses

    from akfs_log.sinks.mcap_frames import FrameMcapWriter
    from akfs_log.synthetic import render_frames

    rendered = [
        r.frame for r in render_frames("walking", frames=min(base, frames), size=(640, 480), seed=0)
    ]
    period = rendered[-1].timestamp_ns - rendered[0].timestamp_ns + 33_333_333
    with open(path, "wb") as stream:
        writer = FrameMcapWriter(stream, "zstd", 4 << 20)
        for i in range(frames):
            f = rendered[i % len(rendered)]
            shift = (i // len(rendered)) * period
            writer.write(dataclasses.replace(f, index=i, timestamp_ns=f.timestamp_ns + shift))
        writer.finish()


CHILD = r"""
import json, sys, time
from pathlib import Path
mode, log, out = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
from akfs_log.converters import open_source
source = open_source(log)
start = time.perf_counter()
if mode == "decode":
    from akfs_log.converters import messages as m
    n = 0
    topics = [source.rgb.topic, source.depth.topic]
    for _topic, schema, _log_time, msg in source.reader.messages(topics):
        img = m.as_image(schema, msg)
        if topic == source.rgb.topic:
            m.decode_color(img, "")
            n += 1
        else:
            m.decode_depth_units(img, "", 5000.0)[0]
else:
    from akfs_log.app.process import process
    from akfs_log.selection.selector import AdaptiveSelector, SelectorConfig
    scale = 0.5 if mode == "process-half" else 1.0
    n = process(log, out, source, AdaptiveSelector(SelectorConfig(scale=scale)), force=True).frames
seconds = time.perf_counter() - start
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"frames": n, "seconds": seconds, "peak_rss_mb": hwm / 1024}))
"""


def child(mode: str, log: Path, out: Path) -> dict:
    """Runs one pass in a fresh interpreter; its peak RSS is the child's own VmHWM (the
    high-water mark of its address space after exec, not the forking parent's pages)."""
    result = subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(log), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def main(frames: int = 1000, long: int = 3000) -> dict:
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in (frames, long):
            log = tmp / f"log{n}.mcap"
            t = time.perf_counter()
            make_log(log, n, base=frames)
            print(
                f"made {n}-frame 640x480 log ({log.stat().st_size / 2**20:.0f} MB) in "
                f"{time.perf_counter() - t:.0f} s",
                flush=True,
            )
            decode = child("decode", log, tmp / "x.mcap")
            proc = child("process", log, tmp / "out.mcap")
            figures[n] = {"decode": decode, "process": proc}
            print(
                f"{n} frames: process {proc['frames'] / proc['seconds']:.1f} frames/s "
                f"({proc['seconds']:.1f} s), "
                f"decode-only {decode['frames'] / decode['seconds']:.1f} "
                f"frames/s ({decode['seconds']:.1f} s), "
                f"ratio {proc['seconds'] / decode['seconds']:.2f}x, "
                f"peak RSS process {proc['peak_rss_mb']:.0f} MB",
                flush=True,
            )
            if n == frames:  # the documented trade-off: the method on half-size frames
                half = child("process-half", log, tmp / "out.mcap")
                figures[n]["process_half"] = half
                print(
                    f"{n} frames, --scale 0.5: process {half['frames'] / half['seconds']:.1f} "
                    f"frames/s ({half['seconds']:.1f} s), ratio "
                    f"{half['seconds'] / decode['seconds']:.2f}x",
                    flush=True,
                )
            log.unlink()
    a, b = figures[frames]["process"]["peak_rss_mb"], figures[long]["process"]["peak_rss_mb"]
    print(
        f"peak RSS {long} vs {frames} frames: {b:.0f} MB vs {a:.0f} MB ({100 * (b / a - 1):+.1f} %)"
    )
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--long", type=int, default=3000)
    args = parser.parse_args()
    main(args.frames, args.long)
