"""Algorithm 2 by hand-computed sequences."""

import math

import numpy as np
import pytest
from helpers import make_frame, pose_from, textured_rgb

from akfs_log import AdaptiveSelector, SelectorConfig
from akfs_log.selection.threshold import MomentumThreshold


def make(mode="refractory", **kw):
    params = {
        "theta0": 0.05,
        "theta_init": 0.15,
        "window": 5,
        "k": 1.5,
        "decay": 0.95,
        "decay_mode": mode,
    }
    params.update(kw)
    return MomentumThreshold(**params)


def test_warm_up_blends_theta_init_into_theta0():
    th = make()
    # t = 2..5: f = t / 5, theta = 0.05 f + 0.15 (1 - f)
    for _t, expected in zip(range(2, 6), (0.11, 0.09, 0.07, 0.05), strict=True):
        selected, state = th.step(0.0)
        assert not selected
        assert state.adaptive_threshold == pytest.approx(expected)
        assert math.isnan(state.window_mean) and math.isnan(state.window_std)


def test_full_window_uses_mean_plus_k_population_std():
    th = make()
    errors = [0.02, 0.04, 0.06, 0.08]
    for e in errors:
        th.step(e)
    selected, state = th.step(0.10)  # t = 6: window [0.02 .. 0.10] is full
    mean, std = 0.06, math.sqrt(0.0008)  # population std of 0.02, 0.04, .., 0.10
    assert state.window_mean == pytest.approx(mean)
    assert state.window_std == pytest.approx(std)
    assert state.adaptive_threshold == pytest.approx(mean + 1.5 * std)
    assert not selected  # 0.10 < 0.06 + 1.5 * 0.0283 = 0.1024


def test_theta0_is_a_floor():
    th = make()
    for _ in range(6):
        _, state = th.step(0.001)
    assert state.adaptive_threshold == 0.05


def test_error_appended_before_threshold_so_a_spike_raises_its_own_bar():
    th = make(k=1.5)
    for _ in range(5):
        th.step(0.01)
    # window [0.01, 0.01, 0.01, 0.01, 0.2]: mean 0.048, std 0.076 -> theta 0.162 < 0.2: selected
    selected, state = th.step(0.2)
    assert state.window_mean == pytest.approx(0.048)
    assert state.adaptive_threshold == pytest.approx(0.048 + 1.5 * 0.076)
    assert selected


def test_refractory_floor_after_a_selection_then_decays():
    th = make(theta0=0.05, window=10, theta_init=0.05)  # warm-up pinned at 0.05
    selected, s1 = th.step(0.06)
    assert selected and s1.threshold == pytest.approx(0.05) and s1.refractory == 0.0
    # the next frame faces the threshold that fired, then it fades by gamma per frame
    selected, s2 = th.step(0.055)
    assert s2.refractory == pytest.approx(0.05)
    assert s2.threshold == pytest.approx(0.05)
    assert selected  # 0.055 > 0.05
    _, s3 = th.step(0.0)
    assert s3.refractory == pytest.approx(0.05)  # re-armed by the selection of frame 3
    _, s4 = th.step(0.0)
    assert s4.refractory == pytest.approx(0.05 * 0.95)
    _, s5 = th.step(0.0)
    assert s5.refractory == pytest.approx(0.05 * 0.95**2)
    assert s5.threshold == pytest.approx(0.05)  # theta_a (0.05) dominates the faded floor


def test_refractory_floor_blocks_what_paper_mode_selects():
    # window 2, k 0: theta_a = max(0.01, mean of the last two errors)
    errors = [0.01, 0.5, 0.02, 0.03]  # frames t = 2..5
    fired = {}
    states = {}
    for mode in ("refractory", "paper"):
        th = make(mode, theta0=0.01, theta_init=0.01, window=2, k=0.0, decay=0.95)
        steps = [th.step(e) for e in errors]
        fired[mode] = [sel for sel, _ in steps]
        states[mode] = [state for _, state in steps]
    # t=3 fires at mean(0.01, 0.5) = 0.255; t=5 sees mean(0.02, 0.03) = 0.025 < 0.03
    assert fired["paper"] == [False, True, False, True]
    # ...but the refractory floor, 0.255 faded once (0.255 * 0.95), still holds at t=5
    assert fired["refractory"] == [False, True, False, False]
    t5 = states["refractory"][3]
    assert t5.adaptive_threshold == pytest.approx(0.025)
    assert t5.refractory == pytest.approx(0.255 * 0.95)
    assert t5.threshold == pytest.approx(0.255 * 0.95)
    assert states["paper"][3].refractory == 0.0


def test_paper_mode_decay_changes_nothing():
    errors = list(np.random.default_rng(0).uniform(0, 0.3, 40))
    a = make("paper", decay=0.95)
    b = make("paper", decay=0.5)
    assert [a.step(e) for e in errors] == [b.step(e) for e in errors]


def test_first_frame_and_no_overlap_decisions():
    h, w = 16, 20
    rgb = textured_rgb(h, w)
    depth = np.full((h, w), 1.0)
    frames = [
        make_frame(0, rgb, depth, np.eye(4)),
        make_frame(1, rgb, depth, np.eye(4)),
        # turned around: nothing of the keyframe is in view
        make_frame(2, rgb, depth, pose_from(rotvec=(0, np.pi, 0))),
    ]
    d = AdaptiveSelector(SelectorConfig()).run(frames).decisions
    assert (d[0].is_keyframe, d[0].reason, d[0].error, d[0].reference_keyframe_index) == (
        True,
        "first",
        0.0,
        None,
    )
    assert (d[1].is_keyframe, d[1].reason) == (False, "below-threshold")
    assert d[1].error == pytest.approx(0.0, abs=1e-6)
    assert (d[2].is_keyframe, d[2].reason, d[2].mask_ratio) == (True, "no-overlap", 0.0)
    # the whole-image fallback: photo = mean gray, SSIM error 0
    gray = (rgb.astype(float) @ [0.299, 0.587, 0.114] / 255).mean()
    assert d[2].photo_error == pytest.approx(gray, abs=1e-6)
    assert d[2].ssim_error == pytest.approx(0.0, abs=1e-6)
