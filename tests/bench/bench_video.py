"""``process`` throughput on a video-coded log (issue 37): 1000 frames of 640x480, colour as
H.264 (libx264 through PyAV, a keyframe every 15 frames, no B-frames) in
``foxglove.CompressedVideo`` and 16-bit depth in ``foxglove.RawImage``, an MCAP written by the
Foxglove SDK as ``akfs-log synth --layout foxglove-h264`` writes it.

Run: ``python tests/bench/bench_video.py [--frames 1000] [--repeat 3] [--log PATH]`` (or
``pytest -m bench -s tests/bench``). Prints figures; asserts nothing. Each pass runs in a fresh
interpreter, timed from before its imports (start-up included), as ``bench_process.py`` runs its
rows, in rounds; each row prints its best run, the median and every run:

* decode-only on two threads: every frame read as ``process`` reads it at full size (the video
  decoded in order on the reading thread, the depth on the decoding threads);
* ``process`` with the default strategy.

Target of issue 37: ``process`` >= 100 frames/s on the project's 2-core machine.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_process import child, settle
from bench_realsense import prepared_log, summary


def make_log(path: Path, frames: int) -> Path:
    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.drivers import DriverLog, write_driver_log

    renderer = Renderer(build_scene("walking", frames), kinect_camera(640, 480), seed=0)
    return write_driver_log(renderer, path, DriverLog("foxglove-h264"), 0, force=True)


def main(argv: list[str] | None = None) -> None:
    args, log, out = prepared_log(argv, "video.mcap", make_log, "H.264 log")
    rows: dict[str, list[dict]] = {"decode-only, two threads": [], "process, default strategy": []}
    child("process", log, out)  # warm-up: numba's cache, the page cache
    settle(out)
    for _ in range(args.repeat):
        rows["decode-only, two threads"].append(child("decode", log, out, 2))
        rows["process, default strategy"].append(child("process", log, out))
        settle(out)
    for name, runs in rows.items():
        print(summary(name, runs), flush=True)


if __name__ == "__main__":
    main()
