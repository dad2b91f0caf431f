"""The one pair kernel (``selection/fused.py``) against the plain
oracles: its Gaussian window against scipy's, its cost maps against ``oracle.pair_cost_map``, and
a batch split over threads against the same batch on one."""

from __future__ import annotations

import numba
import numpy as np
import oracle
import pytest
from scipy.ndimage import gaussian_filter

from akfs_log.selection.offline.analysis import small
from akfs_log.selection.offline.scoring import BatchScorer, FrameWindow, PairScorer
from akfs_log.selection.window import TAPS, frame_blurs
from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def frames():
    return [r.frame for r in render_frames("fast-rotation", frames=8, size=(64, 48), seed=3)]


def _window(a):
    return gaussian_filter(a, sigma=1.5, truncate=3.5, mode="reflect")  # cv2's BORDER_REFLECT


def test_the_window_s_taps_are_scipy_s():
    impulse = np.zeros(11)
    impulse[5] = 1.0
    np.testing.assert_allclose(TAPS, gaussian_filter(impulse, 1.5, truncate=3.5), rtol=1e-6)


@pytest.mark.parametrize("shape", [(48, 64), (30, 11), (7, 5), (1, 3), (12, 1), (2, 2)])
def test_a_frame_s_blurs_are_scipy_s_window_of_its_centred_gray_for_any_size(shape):
    """The window along rows and down columns, reflected at the borders as BORDER_REFLECT
    reflects them, also where the image is narrower than the window (taps reflected twice)."""
    rng = np.random.default_rng(sum(shape))
    gray = rng.random(shape).astype(np.float32)
    mu, sq = frame_blurs(gray)
    centred = gray.astype(np.float64) - 0.5
    assert mu.dtype == sq.dtype == np.float32
    np.testing.assert_allclose(mu, _window(centred), atol=2e-7)
    np.testing.assert_allclose(sq, _window(centred * centred), atol=2e-7)


def test_a_pair_s_cost_map_is_the_oracle_s_where_the_key_sees_and_unseen_elsewhere(frames):
    scorer = PairScorer(0.7, 0.3, 0.25)
    for key, cur in ((frames[0], frames[1]), (frames[2], frames[6]), (frames[5], frames[4])):
        out = np.empty((48, 64), np.float32)
        result = scorer.score(small(key, 64), small(cur, 64), out)
        cost, mask = oracle.pair_cost_map(key, cur)
        assert 0.3 < mask.mean() < 1.0  # a real warp: some pixels leave the view
        np.testing.assert_array_equal(out >= 0, mask)
        np.testing.assert_array_equal(scorer.mask, mask)
        assert (out[~mask] == -1.0).all()
        np.testing.assert_allclose(out[mask], cost[mask], atol=2e-5)
        assert result.mask_ratio == mask.mean()
        g = oracle.gray(cur.rgb)
        warped, _ = oracle.warp_frame(key, cur)
        assert result.photo == pytest.approx(np.abs(g - warped)[mask].mean(), abs=1e-6)


def test_a_frame_explained_by_itself_costs_nothing(frames):
    """Both halves of the SSIM come from the same window: a frame's own SSIM is 1 to rounding."""
    f = small(frames[3], 64)
    out = np.empty((48, 64), np.float32)
    result = PairScorer(0.7, 0.3, 0.25).score(f, f, out)
    seen = out >= 0  # (the pixels with a depth)
    assert result.mask_ratio == seen.mean() > 0.5
    assert result.photo == 0.0 and result.ssim == 0.0
    assert np.abs(out[seen]).max() < 1e-6


def test_a_batch_split_over_threads_is_the_batch_on_one_thread(frames):
    smalls = [small(f, 64) for f in frames]
    window = FrameWindow(len(smalls))
    for n, f in enumerate(smalls):
        window.put(n, f)
    pairs = [(i, j) for i in range(len(smalls)) for j in range(len(smalls)) if i != j]
    before = numba.get_num_threads()
    batch = BatchScorer(0.7, 0.3, 0.25)
    try:
        numba.set_num_threads(1)
        one = np.array(batch.maps(window, pairs))
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = np.array(batch.maps(window, pairs))
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one, two)
    assert len({m.tobytes() for m in one}) == len(pairs)  # every pair its own map


_SPECIALISATIONS = """
import sys
from numba.core.registry import CPUDispatcher
from akfs_log.selection.registry import make_selector
from akfs_log.synthetic import render_frames
frames = [r.frame for r in render_frames("walking", frames=12, size=(128, 96), seed=0)]
large = [r.frame for r in render_frames("walking", frames=4, size=(320, 240), seed=0)]
for name, run in (("optimal", frames), ("adaptive", frames), ("adaptive", large)):
    make_selector(name).run(run)  # (the large frames: the adaptive's pair in two halves)
for module, m in sorted(sys.modules.items()):
    if module.startswith("akfs_log.selection"):
        for attr, value in vars(m).items():
            if isinstance(value, CPUDispatcher) and len(value.signatures) > 1:
                print(module, attr, [str(s) for s in value.signatures])
"""


def test_each_kernel_the_two_strategies_run_is_compiled_once():
    """One specialisation a kernel, whichever way in (a batch of pairs, one small pair, one
    large pair in halves called from Python): a literal argument (``f(x, 0)`` inside a kernel)
    or a second dtype compiles a kernel again, seconds of a fresh install's first run (five
    callees were compiled six times each for literal offsets before)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _SPECIALISATIONS], capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout == "", done.stdout


def test_a_large_pair_scored_in_halves_on_one_or_two_threads_is_the_oracle_s(monkeypatch):
    """A pair of at least ``SPLIT_PIXELS`` (the adaptive strategy at 640x480) is scored as its
    top and bottom halves, each with the rows of the other it needs: the same maps and errors
    on one thread as on two, and the oracle's."""
    from akfs_log.selection import fused

    frames = [r.frame for r in render_frames("walking", frames=3, size=(320, 240), seed=4)]
    key, cur = small(frames[0], 320), small(frames[2], 320)
    assert cur.gray.size >= fused.SPLIT_PIXELS
    got = []
    for threads in (1, 2):
        monkeypatch.setattr(fused.numba, "get_num_threads", lambda threads=threads: threads)
        kernel = fused.PairKernel(0.7, 0.3)
        out = np.empty(cur.gray.shape, np.float32)
        sums = kernel.score(key.gray, key.depth, key.camera, key.pose, cur.gray, cur.mu, cur.sq,
                            cur.camera, cur.pose, out)  # fmt: skip
        got.append((out, kernel.mask.copy(), kernel.ssim_map.copy(), sums))
    (out, mask, ssim, sums), again = got
    np.testing.assert_array_equal(out, again[0])
    np.testing.assert_array_equal(ssim, again[2])
    assert sums == again[3]
    cost, want_mask = oracle.pair_cost_map(frames[0], frames[2])
    np.testing.assert_array_equal(mask, want_mask)
    np.testing.assert_allclose(out[mask], cost[mask], atol=2e-5)
    g = oracle.gray(frames[2].rgb)
    warped, _ = oracle.warp_frame(frames[0], frames[2])
    assert sums[0] / sums[2] == pytest.approx(np.abs(g - warped)[mask].mean(), abs=1e-6)
    assert sums[2] == mask.sum()
