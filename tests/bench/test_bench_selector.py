"""Selector speed at 640x480 (run with ``pytest -m bench -s``). Prints figures; asserts none."""

import time

import pytest

from akfs_log import AdaptiveSelector, SelectorConfig
from akfs_log.synthetic import render_frames

pytestmark = pytest.mark.bench


@pytest.fixture(scope="module")
def frames():
    return [r.frame for r in render_frames("walking", frames=120, size=(640, 480), seed=0)]


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_selector_update_ms_per_frame(benchmark, frames, scale):
    selector = AdaptiveSelector(SelectorConfig(scale=scale))
    selector.run(frames[:5])  # JIT warm-up

    def run_all():
        selector.reset()
        for frame in frames:
            selector.update(frame)

    benchmark.pedantic(run_all, rounds=3, iterations=1)
    per_frame = benchmark.stats.stats.min / len(frames) * 1000
    print(
        f"\nAdaptiveSelector.update 640x480 scale={scale}: {per_frame:.2f} ms/frame "
        f"({1000 / per_frame:.0f} frames/s), best of 3 runs over {len(frames)} frames"
    )


def test_oracle_ms_per_frame(frames):
    import oracle

    start = time.perf_counter()
    oracle.select(frames[:10])
    per_frame = (time.perf_counter() - start) / 10 * 1000
    print(f"\nfloat64 NumPy/SciPy oracle 640x480: {per_frame:.1f} ms/frame")
