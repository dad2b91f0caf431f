"""The fast path against the slow float64 oracle (tests/oracle.py)."""

import dataclasses
import math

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


def _kernel_errors(kernel, cur, warped, mask):
    """``(e_photo, e_ssim)`` of ``cur`` against ``warped`` over ``mask`` from the pair kernel:
    a key that the identity warp carries onto ``warped`` exactly where ``mask`` (its gray is
    ``warped``, its depth 1 m there and none elsewhere)."""
    from akfs_log.frames import CameraModel
    from akfs_log.selection.window import frame_blurs

    h, w = cur.shape
    camera = CameraModel(width=w, height=h, fx=50.0, fy=50.0, cx=w / 2, cy=h / 2)
    depth = np.where(mask, 1.0, 0.0).astype(np.float32)
    mu, sq = frame_blurs(cur)
    out = np.empty((h, w), np.float32)
    l1, ssim_sum, n = kernel.score(warped, depth, camera, np.eye(4), cur, mu, sq, camera,
                                   np.eye(4), out)  # fmt: skip
    np.testing.assert_array_equal(kernel.mask, mask)
    np.testing.assert_array_equal(kernel.warped, warped)
    return l1 / n, 1.0 - ssim_sum / n


@pytest.mark.parametrize("seen", [1, 2, 0.7, 1.0])
def test_the_pair_kernel_s_errors_are_the_oracle_s_over_a_mask_of_one_two_some_or_all_pixels(
    seen,
):
    """The errors of the pair kernel the adaptive strategy runs, against the float64 oracle's,
    for images of two sizes (the kernel's buffers made anew for the second)."""
    from akfs_log.selection.fused import PairKernel

    kernel = PairKernel(0.7, 0.3)
    for h, w, seed in [(48, 64, 5), (30, 40, 6)]:
        cur, warped, _ = _error_inputs(h, w, seed)
        rng = np.random.default_rng(seed)
        count = seen if isinstance(seen, int) else round(seen * cur.size)
        mask = np.zeros(cur.size, bool)
        mask[rng.permutation(cur.size)[:count]] = True
        mask = mask.reshape(cur.shape)
        warped = np.where(mask, warped, 0).astype(np.float32)
        want = oracle.errors(cur.astype(np.float64), warped.astype(np.float64), mask)
        assert _kernel_errors(kernel, cur, warped, mask) == pytest.approx(want, abs=TOL)
        filled = np.where(mask, warped, cur)
        np.testing.assert_allclose(kernel.ssim_map, oracle.ssim_map(cur, filled), atol=TOL)


def test_the_pair_kernel_keeps_its_buffers_for_one_image_size():
    from akfs_log.selection.fused import PairKernel

    kernel = PairKernel(0.7, 0.3)
    _kernel_errors(kernel, *_error_inputs(48, 64, 0))
    kept = [kernel.warped, kernel.mask, kernel.ssim_map]
    assert [a.dtype for a in kept] == [np.float32, np.bool_, np.float32]
    _kernel_errors(kernel, *_error_inputs(48, 64, 1))
    assert all(
        a is b for a, b in zip(kept, [kernel.warped, kernel.mask, kernel.ssim_map], strict=True)
    )
    _kernel_errors(kernel, *_error_inputs(30, 40, 1))
    assert kernel.warped is not kept[0] and kernel.mask.shape == (30, 40)


def test_a_frame_its_keyframe_does_not_reach_is_judged_over_the_whole_image():
    """An empty mask: the paper's means are taken over the whole image (the warp is 0 there and
    the filled image the current one, whose SSIM with itself is exactly 1)."""
    rgb = textured_rgb(12, 16)
    near = np.full((12, 16), 2.0)
    frames = [
        make_frame(0, rgb, np.zeros((12, 16)), np.eye(4)),
        make_frame(1, rgb, near, np.eye(4)),
    ]
    decision = AdaptiveSelector().run(frames).decisions[1]
    want = oracle.errors(oracle.gray(rgb), np.zeros((12, 16)), np.zeros((12, 16), bool))
    assert decision.mask_ratio == 0.0 and decision.ssim_error == 0.0
    assert (decision.photo_error, decision.ssim_error) == pytest.approx(want, abs=TOL)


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
