"""What decoding JPEG colour in the DCT at the analysis scale does to the default strategy's plans:
the suite's scenes written as RealSense-compressed logs (640x480, JPEG quality 90, 150 frames),
read with the JPEG at full size then reduced, and at 1/8 in the DCT (``reduced_width`` 64); the
plans at KFCR 90 and 95, and each plan's cost measured with the full decode's cost table.

Run: ``python tests/bench/jpeg_reduction.py`` (~10 min on 2 cores). Prints figures; asserts
nothing (docs/FORMATS.md quotes them).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from akfs_log.converters import open_source
from akfs_log.selection.offline.analysis import analysis_frame
from akfs_log.selection.offline.programme import _objective
from akfs_log.selection.registry import make_selector
from akfs_log.synthetic import SUITE, Renderer, build_scene, kinect_camera
from akfs_log.synthetic.drivers import DriverLog, write_driver_log

FRAMES = 150


def timed(frames) -> tuple[list, float]:
    start = time.perf_counter()
    out = list(frames)
    return out, (time.perf_counter() - start) / max(len(out), 1) * 1000


def cost_under(selector, flags: np.ndarray) -> float:
    """The cost of the keyframe ``flags`` with ``selector``'s last cost table."""
    table, gap = selector.table, selector.plan.gap
    seg, tail = np.array(table.seg[:, : gap + 1]), table.tail(gap)
    head = np.full(gap + 1, np.inf)
    head[0] = 0.0
    return float(_objective(flags, seg, head, tail, gap))


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="akfs-jpeg-reduction-"))
    for scene in SUITE:
        log = tmp / f"{scene}.mcap"
        renderer = Renderer(build_scene(scene, FRAMES), kinect_camera(640, 480), seed=0)
        write_driver_log(renderer, log, DriverLog("realsense"), 0)
        full, full_ms = timed(analysis_frame(f, 64) for f in open_source(log))
        source = open_source(log)
        source.reduced_width = 64
        reduced, reduced_ms = timed(source)
        diff = np.mean(
            [
                np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean()
                for a, b in zip(full, reduced, strict=True)
            ]
        )
        for kfcr in (90, 95):
            target = round(FRAMES * (1 - kfcr / 100))
            plans = []
            for frames in (full, reduced):
                selector = make_selector("optimal")
                plans.append((selector, selector.analyse(frames, target, len(frames))))
            (selector, on_full), (_, on_reduced) = plans
            flags = np.zeros(FRAMES, bool)
            flags[list(on_reduced.keyframes)] = True
            cost = cost_under(selector, flags)
            same = len(set(on_full.keyframes) & set(on_reduced.keyframes))
            print(
                f"{scene:14s} KFCR {kfcr}: {same}/{target} keyframes the same; plan cost (full "
                f"table) {on_full.cost:.3f} full vs {cost:.3f} reduced "
                f"({100 * (cost / on_full.cost - 1):+.2f} %); mean |rgb diff| at 64 px "
                f"{diff:.2f} levels; read+decode {full_ms:.1f} vs {reduced_ms:.1f} ms/frame",
                flush=True,
            )


if __name__ == "__main__":
    main()
