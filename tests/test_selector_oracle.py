"""The fast path against the slow float64 oracle (tests/oracle.py)."""

import dataclasses
import math
import os

import numpy as np
import oracle
import pytest
from helpers import make_frame, pose_from, textured_rgb
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from akfs_log import AdaptiveSelector, SelectorConfig
from akfs_log.synthetic import render_frames

TOL = 1e-5


def assert_matches_oracle(frames, **params):
    expected = oracle.select(frames, **params)
    result = AdaptiveSelector(SelectorConfig(**params)).run(frames)
    assert [d.is_keyframe for d in result.decisions] == [e["keyframe"] for e in expected]
    for got, exp in zip(result.decisions, expected, strict=True):
        assert got.reason == exp["reason"]
        assert got.reference_keyframe_index == exp["reference"]
        assert got.error == pytest.approx(exp["error"], abs=TOL)
        assert got.photo_error == pytest.approx(exp["photo"], abs=TOL)
        assert got.ssim_error == pytest.approx(exp["ssim"], abs=TOL)
        assert got.mask_ratio == pytest.approx(exp["mask_ratio"], abs=1e-9)
        if not math.isnan(exp["threshold"]):
            assert got.threshold == pytest.approx(exp["threshold"], abs=TOL)
    return result


@pytest.mark.parametrize("scene", ["walking", "elevator", "fast-rotation", "slow-pan"])
def test_rendered_sequences_match_oracle(scene):
    frames = [r.frame for r in render_frames(scene, frames=45, size=(160, 120), seed=3)]
    result = assert_matches_oracle(frames)
    assert result.keyframes >= 1


def halved(frame):
    """``frame`` at half size as ``--scale 0.5`` sees it, done plainly: colour as the mean of each
    2x2 block rounded half up (OpenCV's INTER_AREA at an exact factor of 2), depth the pixel that
    INTER_NEAREST_EXACT picks (the lower right of each block), the camera's pixel centres moved
    as ``u' = (u + 0.5) / 2 - 0.5``."""
    import dataclasses

    h, w = frame.depth.shape
    blocks = frame.rgb.reshape(h // 2, 2, w // 2, 2, 3).astype(np.int64).sum(axis=(1, 3))
    c = frame.camera
    camera = dataclasses.replace(
        c, width=w // 2, height=h // 2, fx=c.fx / 2, fy=c.fy / 2,
        cx=(c.cx + 0.5) / 2 - 0.5, cy=(c.cy + 0.5) / 2 - 0.5,
    )  # fmt: skip
    rgb = ((blocks + 2) // 4).astype(np.uint8)
    return dataclasses.replace(frame, rgb=rgb, depth=frame.depth[1::2, 1::2], camera=camera)


def test_scale_half_is_the_oracle_on_frames_of_half_the_size():
    """``--scale 0.5`` runs the paper's math on frames halved: decision for decision the oracle's
    on frames halved by hand."""
    frames = [r.frame for r in render_frames("walking", frames=45, size=(160, 120), seed=3)]
    expected = oracle.select([halved(f) for f in frames])
    result = AdaptiveSelector(SelectorConfig(scale=0.5)).run(frames)
    assert [d.is_keyframe for d in result.decisions] == [e["keyframe"] for e in expected]
    for got, exp in zip(result.decisions, expected, strict=True):
        assert got.error == pytest.approx(exp["error"], abs=TOL)
        assert got.mask_ratio == pytest.approx(exp["mask_ratio"], abs=1e-9)
    full = AdaptiveSelector(SelectorConfig()).run(frames)
    assert [d.error for d in full.decisions] != pytest.approx(
        [e["error"] for e in expected], abs=TOL
    )


def test_rendered_sequence_matches_oracle_in_paper_mode():
    frames = [r.frame for r in render_frames("walking", frames=40, size=(128, 96), seed=1)]
    assert_matches_oracle(frames, decay_mode="paper", theta0=0.03)


@st.composite
def sequences(draw):
    h = draw(st.integers(12, 28))
    w = draw(st.integers(12, 36))
    n = draw(st.integers(2, 12))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    frames = []
    pose = np.eye(4)
    for i in range(n):
        rgb = textured_rgb(h, w, seed + i if draw(st.booleans()) else seed)
        depth = rng.uniform(0.5, 4.0, (h, w))
        depth[rng.random((h, w)) < 0.1] = 0.0
        depth[rng.random((h, w)) < 0.05] = np.nan
        step = pose_from(
            rng.normal(0, draw(st.sampled_from([0.0, 0.02, 0.2, 1.5])), 3),
            rng.normal(0, draw(st.sampled_from([0.0, 0.05, 0.5])), 3),
        )
        pose = pose @ step
        frames.append(make_frame(i, rgb, depth, pose))
    params = {
        "theta0": draw(st.sampled_from([0.0, 0.02, 0.05, 0.2])),
        "window": draw(st.integers(1, 6)),
        "k": draw(st.sampled_from([0.0, 1.5, 3.0])),
        "decay": draw(st.sampled_from([0.5, 0.95, 1.0])),
        "decay_mode": draw(st.sampled_from(["refractory", "paper"])),
        "alpha": draw(st.sampled_from([0.7, 1.0, 0.0])),
        "beta": draw(st.sampled_from([0.3, 1.0])),
    }
    return frames, params


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences())
def test_random_sequences_match_oracle(case):
    frames, params = case
    assert_matches_oracle(frames, **params)


def test_oracle_warp_agrees_on_nan_and_out_of_range_depth():
    h, w = 10, 12
    rgb = textured_rgb(h, w)
    depth = np.full((h, w), 2.0)
    depth[0, :] = np.nan
    depth[1, :] = 1e5  # beyond MAX_DEPTH
    depth[2, :] = 5e-4  # below MIN_DEPTH
    frames = [make_frame(0, rgb, depth, np.eye(4)), make_frame(1, rgb, depth, np.eye(4))]
    result = assert_matches_oracle(frames)
    assert result.decisions[1].mask_ratio == pytest.approx((h - 3) / h)


def test_the_blurs_get_one_helper_thread_where_there_are_two_cores_or_more(monkeypatch):
    """SSIM's blurs are split with one worker thread on a machine of 2 cores or more, none on
    one core or where the count is unknown."""
    import os
    import threading

    from akfs_log.selection import metrics

    for cores in (1, None):
        monkeypatch.setattr(os, "cpu_count", lambda cores=cores: cores)
        assert metrics._make_pool() is None
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    pool = metrics._make_pool()
    try:
        name = pool.submit(lambda: threading.current_thread().name).result()
        assert name.startswith("akfs-blur") and pool._max_workers == 1
    finally:
        pool.shutdown()


def test_the_debug_images_are_the_oracle_s_warp_and_ssim_map():
    frames = [r.frame for r in render_frames("walking", frames=6, size=(64, 48), seed=1)]
    result = AdaptiveSelector(keep_debug=True).run(frames)
    first = result.decisions[0].debug
    g0 = oracle.gray(frames[0].rgb)
    np.testing.assert_allclose(first.current, g0, atol=1e-6)
    np.testing.assert_array_equal(first.warped, first.current)  # the first frame is its own key
    assert first.mask.dtype == np.bool_ and first.mask.all()
    assert first.ssim_map.dtype == np.float32 and (first.ssim_map == 1.0).all()
    key = frames[0]
    for frame, decision in zip(frames[1:], result.decisions[1:], strict=True):
        debug = decision.debug
        g = oracle.gray(frame.rgb)
        warped, mask = oracle.warp_frame(key, frame)
        assert debug.mask.dtype == np.bool_ and debug.warped.dtype == np.float32
        np.testing.assert_array_equal(debug.mask, mask)
        np.testing.assert_allclose(debug.warped, warped, atol=1e-6)
        np.testing.assert_allclose(debug.current, g, atol=1e-6)
        assert debug.ssim_map.dtype == np.float32
        filled = np.where(mask, warped, g)
        np.testing.assert_allclose(debug.ssim_map, oracle.ssim_map(g, filled), atol=TOL)
        if decision.is_keyframe:
            key = frame


def test_the_first_decision_says_what_a_first_frame_is():
    frame = make_frame(7, textured_rgb(48, 64), np.ones((48, 64)), pose_from(), timestamp_ns=123)
    d = AdaptiveSelector().update(frame)
    assert (d.frame_index, d.timestamp_ns, d.is_keyframe, d.reference_keyframe_index) == (
        7,
        123,
        True,
        None,
    )
    assert (d.error, d.photo_error, d.ssim_error, d.refractory, d.mask_ratio) == (0, 0, 0, 0, 1)
    for value in (d.threshold, d.adaptive_threshold, d.window_mean, d.window_std):
        assert isinstance(value, float) and math.isnan(value)
    assert d.reason.value == "first" and d.detail == "" and d.debug is None


def test_a_later_decision_says_its_frame_s_time_and_no_detail_of_its_own():
    frames = [r.frame for r in render_frames("fast-rotation", frames=12, size=(64, 48), seed=1)]
    decisions = AdaptiveSelector().run(frames).decisions
    assert [d.timestamp_ns for d in decisions] == [f.timestamp_ns for f in frames]
    assert {d.reason.value for d in decisions[1:]} == {"error>threshold", "below-threshold"}
    assert all(d.detail == "" for d in decisions)


def _error_inputs(h, w, seed):
    rng = np.random.default_rng(seed)
    cur = rng.random((h, w)).astype(np.float32)
    warped = np.clip(cur + rng.normal(0, 0.1, (h, w)), 0, 1).astype(np.float32)
    mask = rng.random((h, w)) < 0.7
    return cur, np.where(mask, warped, 0).astype(np.float32), mask


def test_the_errors_are_the_oracle_s_with_or_without_the_helper_thread(monkeypatch):
    from akfs_log.selection import metrics

    blurs = []
    blur = metrics.ssim_blur
    monkeypatch.setattr(metrics, "ssim_blur", lambda *a: blurs.append(1) or blur(*a))
    computer = metrics.ErrorComputer()
    for h, w, seed in [(48, 64, 0), (48, 64, 1), (30, 40, 2), (48, 64, 3)]:  # a size changes
        cur, warped, mask = _error_inputs(h, w, seed)
        want = oracle.errors(cur.astype(np.float64), warped.astype(np.float64), mask)
        for pool in (metrics._pool, None):  # None: a one-core machine, no helper thread
            monkeypatch.setattr(metrics, "_pool", pool)
            blurs.clear()
            assert computer.errors(cur, warped, mask) == pytest.approx(want, abs=TOL)
            assert len(blurs) == 5  # each of the five SSIM blurs once
    assert metrics._make_pool() is not None or (os.cpu_count() or 1) < 2


def test_the_error_buffers_are_float32_and_kept_for_one_image_size():
    from akfs_log.selection import metrics

    computer = metrics.ErrorComputer()
    computer.errors(*_error_inputs(48, 64, 0))
    scratch = computer._s
    buffers = [v for v in vars(scratch).values() if isinstance(v, np.ndarray)]
    assert len(buffers) == 11 and all(b.dtype == np.float32 for b in buffers)
    computer.errors(*_error_inputs(48, 64, 1))
    assert computer._s is scratch  # the same size: nothing allocated
    computer.errors(*_error_inputs(30, 40, 1))
    assert computer._s is not scratch and computer._s.shape == (30, 40)


@pytest.mark.parametrize("seen", [0, 1, 2, 48 * 64])
def test_the_errors_over_a_mask_of_none_one_or_all_pixels_are_the_oracle_s(seen):
    from akfs_log.selection.metrics import ErrorComputer

    cur, warped, _ = _error_inputs(48, 64, 5)
    mask = np.zeros(cur.size, bool)
    mask[np.random.default_rng(6).permutation(cur.size)[:seen]] = True
    mask = mask.reshape(cur.shape)
    warped = np.where(mask, warped, 0).astype(np.float32)
    want = oracle.errors(cur.astype(np.float64), warped.astype(np.float64), mask)
    ssim_map = np.full(cur.shape, np.nan, np.float32)
    assert ErrorComputer().errors(cur, warped, mask) == pytest.approx(want, abs=TOL)
    assert ErrorComputer().errors(cur, warped, mask, ssim_map) == pytest.approx(want, abs=TOL)
    filled = np.where(mask, warped, cur)
    np.testing.assert_allclose(ssim_map, oracle.ssim_map(cur, filled), atol=TOL)


def test_a_prepared_frame_is_float32_and_contiguous_whatever_its_depth_came_as():
    """``prepare``: the gray image and the depth the kernels read, float32 and C-contiguous,
    from a float64 depth (which the frame makes float32) and a strided float32 one (which it
    keeps as it is), at full scale and reduced."""
    from akfs_log.selection.selector import prepare

    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    strided = rng.uniform(0.5, 4.0, (12, 32)).astype(np.float32)[:, ::2]
    for depth in (rng.uniform(0.5, 4.0, (12, 16)), strided):
        frame = dataclasses.replace(make_frame(0, rgb, np.ones((12, 16)), np.eye(4)), depth=depth)
        assert frame.depth.flags.c_contiguous == (depth is not strided)
        for scale in (1.0, 0.5):
            p = prepare(frame, scale)
            assert p.gray.dtype == p.depth.dtype == np.float32
            assert p.gray.flags.c_contiguous and p.depth.flags.c_contiguous
            assert p.depth.shape == p.gray.shape == (round(12 * scale), round(16 * scale))
            if scale == 1.0:
                np.testing.assert_array_equal(p.depth, depth.astype(np.float32))
