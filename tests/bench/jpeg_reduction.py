"""What decoding JPEG colour in the DCT at the analysis scale does to the default strategy's plans:
the suite's scenes written as RealSense-compressed logs (640x480, JPEG quality 90, 150 frames),
read with the JPEG at full size then reduced, and at 1/8 in the DCT (``reduced_width`` 64); the
plans at KFCR 90 and 95, and each plan's cost measured with the full decode's cost table.

Run: ``python tests/bench/jpeg_reduction.py`` (~10 min on 2 cores). Prints figures; asserts
nothing (docs/FORMATS.md quotes them)."""

import sys, time, tempfile
from pathlib import Path
import numpy as np
from akfs_log.synthetic import SUITE, Renderer, build_scene, kinect_camera
from akfs_log.synthetic.drivers import DriverLog, write_driver_log
from akfs_log.converters import open_source
from akfs_log.selection.offline.analysis import analysis_frame
from akfs_log.selection.registry import make_selector
from akfs_log.selection.offline.programme import plan, _objective

tmp = Path(tempfile.mkdtemp(prefix="akfs-jpeg-reduction-"))
N = 150
rows = []
for scene in SUITE:
    log = tmp / f"{scene}.mcap"
    write_driver_log(
        Renderer(build_scene(scene, N), kinect_camera(640, 480), seed=0),
        log,
        DriverLog("realsense"),
        0,
    )
    full_src = open_source(log)
    t = time.perf_counter()
    full = [analysis_frame(f, 64) for f in full_src]
    tf = time.perf_counter() - t
    red_src = open_source(log)
    red_src.reduced_width = 64
    t = time.perf_counter()
    red = list(red_src)
    tr = time.perf_counter() - t
    diff = np.mean(
        [np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() for a, b in zip(full, red)]
    )
    for kfcr in (90, 95):
        target = round(N * (1 - kfcr / 100))
        sels = []
        for frames in (full, red):
            s = make_selector("optimal")
            p = s.analyse(frames, target, len(frames))
            sels.append((s, p))
        (sf, pf), (sr, pr) = sels
        same = len(set(pf.keyframes) & set(pr.keyframes))
        # the reduced plan's cost under the full-decode table, against the full plan's own
        t = sf.table
        gap = pf.gap
        seg, tail = np.array(t.seg[:, : gap + 1]), t.tail(gap)
        head = np.full(gap + 1, np.inf)
        head[0] = 0.0
        flags = np.zeros(N, bool)
        flags[list(pr.keyframes)] = True
        cost_r = float(_objective(flags, seg, head, tail, gap))
        rows.append(
            (scene, kfcr, target, same, pf.cost, cost_r, diff, tf / N * 1000, tr / N * 1000)
        )
        print(
            f"{scene:14s} KFCR {kfcr}: {same}/{target} keyframes the same; plan cost (full table) {pf.cost:.3f} full vs {cost_r:.3f} reduced ({100 * (cost_r / pf.cost - 1):+.2f} %); mean |rgb diff| at 64 px {diff:.2f} levels; read+decode {tf / N * 1000:.1f} vs {tr / N * 1000:.1f} ms/frame",
            flush=True,
        )
