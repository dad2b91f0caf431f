"""Renderer speed at 640x480 on one core (run with ``pytest -m bench -s``). Prints figures."""

import os
import time

import pytest

from akfs_log.synthetic import render_frames

pytestmark = pytest.mark.bench


@pytest.mark.parametrize("scene", ["walking", "elevator", "tum-fr1-xyz"])
def test_render_frames_per_second(scene):
    renderer = render_frames(scene, frames=61, size=(640, 480), seed=0)
    it = iter(renderer)
    next(it)  # JIT and texture warm-up
    start = time.process_time()
    wall = time.perf_counter()
    n = sum(1 for _ in it)
    cpu = time.process_time() - start
    seconds = time.perf_counter() - wall
    print(
        f"\nrender {scene} 640x480: {n / seconds:.1f} frames/s wall, {n / cpu:.1f} frames/s per "
        f"CPU-second (single-threaded renderer; {os.cpu_count()} cores present)"
    )
