"""The selector's behaviour on rendered scenes: what a user expects to see."""

import numpy as np
import pytest
from helpers import FLAT_CAMERA, flat_frame, make_frame, pose_from

from akfs_log import AdaptiveSelector, CameraModel, Frame, InputError, SelectorConfig
from akfs_log.synthetic import render_frames


def select(scene, frames, size=(160, 120), **config):
    rendered = list(render_frames(scene, frames=frames, size=size, seed=0))
    result = AdaptiveSelector(SelectorConfig(**config)).run(r.frame for r in rendered)
    return rendered, result


def test_static_sequence_with_sensor_noise_selects_only_the_first_frame():
    _, result = select("static", 60)
    assert result.keyframe_indices == [0]
    errors = [d.error for d in result.decisions[1:]]
    assert 0 < max(errors) < SelectorConfig().theta0  # noise is seen, and stays below theta0


def test_keyframes_appear_when_the_doors_open_and_the_camera_moves():
    rendered, result = select("elevator", 150)
    phases = [r.phase for r in rendered]
    first_dynamic = phases.index("dynamic")
    assert result.keyframe_indices[0] == 0
    waiting = [i for i in result.keyframe_indices[1:] if i < first_dynamic]
    assert waiting == []  # nothing is selected while the robot waits
    after = [i for i in result.keyframe_indices if i >= first_dynamic]
    assert len(after) >= 3


def test_people_crossing_a_still_camera_s_view_are_what_triggers_its_keyframes():
    """The walking scene seen from a camera held still at its first pose: with nobody in the
    room only the first frame is kept; with the people crossing, keyframes come where they fill
    the view (the first large one enters near frame 115) and nowhere else. Rendering is
    deterministic for a seed, so the frames are exact."""
    import dataclasses

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.scenes import _furniture

    scene = build_scene("walking", 150)
    start = scene.pose_at(0.0)
    still = dataclasses.replace(scene, pose_at=lambda t: start)
    nobody = dataclasses.replace(still, geometry_at=lambda t: _furniture())
    runs = {}
    for name, s in (("people", still), ("nobody", nobody)):
        rendered = list(Renderer(s, kinect_camera(160, 120), seed=0))
        runs[name] = rendered, AdaptiveSelector().run(r.frame for r in rendered)
    assert runs["nobody"][1].keyframe_indices == [0]
    rendered, result = runs["people"]
    assert result.keyframe_indices == [0, 120, 149]
    for k in result.keyframe_indices[1:]:
        assert rendered[k].dynamic_mask.mean() > 0.1  # people fill a tenth of the view
        assert result.decisions[k].error > SelectorConfig().theta0


def test_scale_option_runs_on_downscaled_frames():
    _, full = select("walking", 40, size=(320, 240))
    _, half = select("walking", 40, size=(320, 240), scale=0.5)
    assert half.frames == full.frames
    assert abs(half.keyframes - full.keyframes) <= max(2, full.keyframes // 2)


def test_debug_images_only_when_asked():
    rendered = list(render_frames("walking", frames=5, size=(64, 48)))
    plain = AdaptiveSelector().run(r.frame for r in rendered)
    assert all(d.debug is None for d in plain.decisions)
    debug = AdaptiveSelector(keep_debug=True).run(r.frame for r in rendered)
    d = debug.decisions[3].debug
    assert d.warped.shape == d.residual.shape == d.ssim.shape == d.mask.shape == (48, 64)
    assert d.mask.mean() == pytest.approx(debug.decisions[3].mask_ratio)
    assert debug.decisions[3].error == plain.decisions[3].error


def test_kfcr():
    _, result = select("static", 20)
    assert result.kfcr == pytest.approx(100 * (1 - 1 / 20))


CAM = FLAT_CAMERA


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rgb": np.zeros((6, 8), np.uint8)}, "HxWx3 uint8"),
        ({"rgb": np.zeros((6, 8, 3), np.float32)}, "HxWx3 uint8"),
        ({"rgb": np.zeros((5, 8, 3), np.uint8)}, "camera model"),
        ({"depth": np.zeros((6, 7), np.float32)}, "registered"),
        ({"depth": np.zeros((6, 8), np.uint16)}, "depth scale"),
        ({"pose": np.eye(3)}, "4x4"),
        ({"pose": np.full((4, 4), np.nan)}, "NaN"),
        ({"pose": np.diag([2.0, 1, 1, 1])}, "orthonormal"),
        ({"index": -1}, "non-negative"),
    ],
)
def test_frame_validation_errors_are_clear(change, message):
    args = {
        "index": 0,
        "timestamp_ns": 0,
        "rgb": np.zeros((6, 8, 3), np.uint8),
        "depth": np.ones((6, 8), np.float32),
        "pose": np.eye(4),
        "camera": CAM,
    }
    args.update(change)
    with pytest.raises(InputError, match=message):
        Frame(**args)


def test_float64_depth_is_converted_and_camera_validated():
    f = Frame(0, 0, np.zeros((6, 8, 3), np.uint8), np.ones((6, 8)), np.eye(4), CAM)
    assert f.depth.dtype == np.float32
    with pytest.raises(InputError, match="focal"):
        CameraModel(8, 6, 0.0, 5.0, 3.5, 2.5)
    with pytest.raises(InputError, match="16384"):
        CameraModel(20000, 6, 5.0, 5.0, 3.5, 2.5)


def test_the_residual_the_viewer_shows_is_the_l1_on_the_mask_and_0_off_it():
    from akfs_log.selection.base import residual_map

    rng = np.random.default_rng(3)
    current = rng.random((4, 5), dtype=np.float32)
    warped = rng.random((4, 5), dtype=np.float32)
    mask = rng.random((4, 5)) < 0.6
    got = residual_map(current, warped, mask)
    assert got.dtype == np.float32
    for v in range(4):
        for u in range(5):
            want = abs(float(current[v, u]) - float(warped[v, u])) if mask[v, u] else 0.0
            assert got[v, u] == pytest.approx(want, abs=1e-7)


def test_the_dissimilarity_the_viewer_shows_is_half_of_1_minus_ssim_within_0_1():
    from akfs_log.selection.base import dissimilarity

    ssim = np.array([-1.5, -1.0, 0.0, 0.5, 1.0, 1.2], np.float32)
    got = dissimilarity(ssim)
    assert got.dtype == np.float32
    assert got.tolist() == [1.0, 1.0, 0.5, 0.25, 0.0, 0.0]


def test_a_keyframe_s_saving_is_said_in_words_for_each_kind_of_keyframe():
    from akfs_log.selection.base import KeyframeSaving

    first = KeyframeSaving(None, 9, 0.0, np.inf, 0.15)
    assert first.text() == "the first frame: every plan keeps it"
    required = KeyframeSaving(3, 40, 1.0, np.inf, 0.15)
    assert required.text() == (
        "required: without it frames 3-40 would be a longer gap than the plan allows"
    )
    last = KeyframeSaving(12, None, 0.5, 2.25, 0.15)
    assert last.saving == 1.75
    assert last.text() == "saves 1.75 (frames 12-end cost 0.5 with it, 2.25 without; price 0.15)"
    middle = KeyframeSaving(12, 20, 0.123456, 1.0, 0.0123)
    assert middle.text() == (
        "saves 0.8765 (frames 12-20 cost 0.1235 with it, 1 without; price 0.0123)"
    )


@pytest.mark.parametrize("tau_t, tau_r, scale", [(0, 15, 1), (0.3, 0, 1), (0.3, 15, 0)])
def test_the_pose_rule_refuses_a_threshold_or_scale_of_0(tau_t, tau_r, scale):
    from akfs_log.errors import ConfigError
    from akfs_log.selection.strategies import PoseSelector

    with pytest.raises(ConfigError, match="pose: `tau_t` \\(m\\), `tau_r` \\(deg\\) and"):
        PoseSelector(tau_t, tau_r, scale)


def test_the_pose_rule_takes_thresholds_below_1():
    from akfs_log.selection.strategies import PoseSelector

    selector = PoseSelector(0.05, 0.5, 0.5)
    assert (selector.tau_t, selector.tau_r, selector.scale) == (0.05, 0.5, 0.5)


def _posed(index, timestamp_ns, translation=(0.0, 0.0, 0.0), yaw_deg=0.0):
    return flat_frame(index, timestamp_ns, pose_from((0.0, 0.0, np.radians(yaw_deg)), translation))


def test_the_pose_rule_selects_strictly_past_its_thresholds_times_scale():
    from akfs_log.frames import rotation_angle
    from akfs_log.selection.strategies import PoseSelector

    turn = _posed(1, 1, yaw_deg=15.0)
    angle = np.degrees(rotation_angle(turn.pose[:3, :3]))
    exact = PoseSelector(tau_t=0.5, tau_r=angle, scale=1.0)
    exact.update(_posed(0, 0))
    at_turn = exact.update(turn)
    assert not at_turn.is_keyframe  # a turn of exactly the threshold is not past it
    assert at_turn.error == 0.0  # the distance moved
    at_move = exact.update(_posed(2, 2, translation=(0.3, 0.4, 0.0)))  # 0.5 m from frame 0
    assert not at_move.is_keyframe
    assert at_move.error == 0.5
    past = exact.update(_posed(3, 3, translation=(0.3, 0.4, 1e-6), yaw_deg=15.0))
    assert past.is_keyframe and past.reference_keyframe_index == 0
    assert past.detail == f"0.50 m, {angle:.1f} deg"  # said where it selects
    scaled = PoseSelector(tau_t=10.0, tau_r=10.0, scale=2.0)  # 20 deg
    scaled.update(_posed(0, 0))
    assert not scaled.update(_posed(1, 1, yaw_deg=15.0)).is_keyframe
    assert scaled.update(_posed(2, 2, yaw_deg=21.0)).is_keyframe


def test_the_interval_rule_selects_at_dt_of_log_time_to_the_nanosecond():
    from akfs_log.selection.strategies import IntervalSelector

    every_10_s = IntervalSelector(10.0)
    every_10_s.update(_posed(0, 0))
    half = every_10_s.update(_posed(1, 5_000_000_000))
    assert not half.is_keyframe and half.error == 5.0
    due = every_10_s.update(_posed(2, 10_000_000_000))
    assert due.is_keyframe and due.error == 10.0 and due.reference_keyframe_index == 0
    assert due.detail == "10.00 s"
    every_s = IntervalSelector(1.0)
    every_s.update(_posed(0, 0))
    assert not every_s.update(_posed(1, 900_000_000)).is_keyframe
    assert every_s.update(_posed(2, 999_999_999)).is_keyframe  # a stamp 1 ns early counts


def test_the_interval_rule_refuses_a_dt_of_0():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.strategies import IntervalSelector

    with pytest.raises(ConfigError, match="interval: `dt` must be > 0 s, got 0"):
        IntervalSelector(0.0)


def test_adaptive_plus_refuses_a_min_overlap_of_1():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.strategies import AdaptivePlusSelector

    with pytest.raises(ConfigError, match=r"`min_overlap` must be in \[0, 1\), got 1"):
        AdaptivePlusSelector(None, False, 1.0)
    assert AdaptivePlusSelector(None, False, 0.0).min_overlap == 0.0


def test_a_strategy_spec_builds_its_strategy_with_its_config_parameters_and_debug():
    from akfs_log.selection.registry import StrategySpec

    config = SelectorConfig(theta0=0.07)
    built = StrategySpec("adaptive", {}, config).build(keep_debug=True)
    assert built.config == config and built.keep_debug is True
    assert StrategySpec("adaptive").build().keep_debug is False
    assert StrategySpec("uniform", {"n": 7}).build().n == 7
    assert StrategySpec("uniform", {"n": 7}).build(n=3).n == 3  # a calibrated value wins


def _flat(index, timestamp_ns, tx=0.0, valid_columns=8):
    """:func:`helpers.flat_frame` moved ``tx`` m sideways (0.4 m: 2 of its 8 columns)."""
    return flat_frame(index, timestamp_ns, pose_from(translation=(tx, 0.0, 0.0)), valid_columns)


def _plus(frames, min_overlap=0.0, max_gap_s=None, max_gap_frames=None):
    from akfs_log.selection.strategies import AdaptivePlusSelector

    selector = AdaptivePlusSelector(None, False, min_overlap, max_gap_s, max_gap_frames)
    return [selector.update(f) for f in frames]


def test_adaptive_plus_forces_a_keyframe_every_max_gap_frames():
    decisions = _plus([_flat(i, i) for i in range(12)], max_gap_frames=5)
    assert [d.frame_index for d in decisions if d.is_keyframe] == [0, 5, 10]
    assert {d.reason.value for d in decisions[1:] if d.is_keyframe} == {"max-gap"}
    assert decisions[5].detail == "5 frames"


def test_adaptive_plus_forces_a_keyframe_at_max_gap_s_of_log_time():
    quarter = 250_000_000
    decisions = _plus([_flat(i, i * quarter) for i in range(10)], max_gap_s=1.0)
    assert [d.frame_index for d in decisions if d.is_keyframe] == [0, 4, 8]
    assert decisions[4].reason.value == "max-gap" and decisions[4].detail == "1.0 s"


def test_adaptive_plus_forces_a_keyframe_below_min_overlap_not_at_it():
    two_columns = [_flat(0, 0), _flat(1, 1, tx=0.4)]  # 6 of 8 columns still seen: 0.75
    at = _plus(two_columns, min_overlap=0.75)[1]
    assert at.mask_ratio == 0.75 and not at.is_keyframe
    below = _plus(two_columns, min_overlap=0.76)[1]
    assert below.is_keyframe and below.reason.value == "low-overlap"
    assert below.detail == "0.75 < 0.76"


def test_adaptive_plus_measures_overlap_against_each_keyframe_s_own_depth():
    # keyframe 1 has depth in half its columns: a view seeing all of them overlaps it fully
    frames = [_flat(0, 0), _flat(1, 1, valid_columns=4), _flat(2, 2, valid_columns=4)]
    decisions = _plus(frames, min_overlap=0.6, max_gap_frames=1)
    assert decisions[2].mask_ratio == 0.5
    assert [d.reason.value for d in decisions] == ["first", "max-gap", "max-gap"]


def test_the_overlap_rule_takes_tau_in_0_1():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.strategies import OverlapSelector

    for tau in (0.0, 1.5):
        with pytest.raises(ConfigError, match=f"overlap: `tau` must be in \\(0, 1\\], got {tau}"):
            OverlapSelector(tau)
    assert OverlapSelector(1.0).tau == 1.0


def test_the_overlap_rule_measures_the_keyframe_s_share_the_view_still_sees():
    from akfs_log.selection.strategies import OverlapSelector

    rule = OverlapSelector(0.75)
    decisions = [rule.update(f) for f in (_flat(0, 0), _flat(1, 1, tx=0.4))]
    assert decisions[1].error == decisions[1].mask_ratio == 0.75  # 6 of 8 columns
    assert not decisions[1].is_keyframe  # at tau, not below it
    below = OverlapSelector(0.76)
    moved = [below.update(f) for f in (_flat(0, 0), _flat(1, 1, tx=0.4))][1]
    assert moved.is_keyframe and moved.reason.value == "overlap" and moved.detail == "0.75 < 0.76"
    # a keyframe with depth in one pixel: that pixel seen is all of it
    one = np.zeros((6, 8), np.float32)
    one[2, 3] = 1.0
    rule = OverlapSelector(0.6)
    seen = [rule.update(f) for f in (flat_frame(0, 0, depth=one), _flat(1, 1))][1]
    assert seen.error == 1.0 and seen.mask_ratio == 1.0 and not seen.is_keyframe


def test_the_overlap_rule_selects_a_view_that_sees_nothing_of_the_keyframe():
    from akfs_log.selection.strategies import OverlapSelector

    rule = OverlapSelector(0.6)
    lost = [rule.update(f) for f in (_flat(0, 0), _flat(1, 1, tx=100.0))][1]
    assert lost.is_keyframe and lost.reason.value == "no-overlap" and lost.detail == ""
    assert lost.error == 0.0


def test_the_overlap_rule_follows_a_keyframe_of_another_size():
    from akfs_log.selection.strategies import OverlapSelector

    big = CameraModel(16, 12, 10.0, 10.0, 7.5, 5.5)  # CAM's view at twice the pixels

    def sized(index):
        rgb, depth = np.zeros((12, 16, 3), np.uint8), np.ones((12, 16))
        return make_frame(index, rgb, depth, np.eye(4), big, timestamp_ns=index)

    rule = OverlapSelector(0.6)
    decisions = [rule.update(f) for f in (_flat(0, 0), sized(1), sized(2))]
    assert decisions[1].is_keyframe and decisions[1].error == 0.25  # 48 of 192 pixels
    assert decisions[2].error == 1.0 and not decisions[2].is_keyframe


def test_the_measured_share_of_a_depth_image_is_its_pixels_strictly_in_range():
    from akfs_log.selection.strategies import covisible_base
    from akfs_log.selection.warp import MAX_DEPTH, MIN_DEPTH

    edges = np.array([[0.0, MIN_DEPTH, 0.5], [MAX_DEPTH, 2e4, np.nan]], np.float32)
    assert covisible_base(edges) == 1 / 6  # only 0.5 m is measured
    assert covisible_base(np.zeros((2, 3), np.float32)) == 1 / 6  # at least one pixel
    assert covisible_base(np.ones((2, 4), np.float32)) == 1.0


def test_the_selector_s_mask_is_the_last_update_s_valid_pixels():
    selector = AdaptiveSelector()
    first = selector.update(_flat(0, 0))
    assert first.mask_ratio == 1.0 and selector.mask.dtype == np.bool_ and selector.mask.all()
    moved = selector.update(_flat(1, 1, tx=0.4))  # 6 of 8 columns still seen
    assert moved.mask_ratio == 0.75
    assert selector.mask.shape == (6, 8) and selector.mask.sum() == 36
    assert selector.mask.sum(axis=0).tolist() in ([6] * 6 + [0] * 2, [0] * 2 + [6] * 6)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"alpha": -0.1}, "`alpha` must be a finite number >= 0, got -0.1"),
        ({"beta": float("nan")}, "`beta` must be a finite number >= 0, got nan"),
        ({"k": float("inf")}, "`k` must be a finite number >= 0, got inf"),
        ({"theta0": "0.05"}, "`theta0` must be a finite number >= 0, got '0.05'"),
        ({"theta_init": -1}, "`theta_init` must be a finite number >= 0, got -1"),
        ({"alpha": 1.5}, "`alpha` must be in [0, 1], got 1.5"),
        ({"beta": 1.01}, "`beta` must be in [0, 1], got 1.01"),
        (
            {"alpha": 0.0, "beta": 0.0},
            "`alpha` and `beta` cannot both be 0: the error would always be 0",
        ),
        ({"window": 0}, "`window` must be an integer >= 1, got 0"),
        ({"window": 2.0}, "`window` must be an integer >= 1, got 2.0"),
        ({"decay": 0.0}, "`decay` must be in (0, 1], got 0.0"),
        ({"decay": 1.01}, "`decay` must be in (0, 1], got 1.01"),
        ({"decay_mode": "x"}, "`decay_mode` must be one of refractory, paper, got 'x'"),
        ({"scale": 0.0}, "`scale` must be in (0, 1], got 0.0"),
        ({"scale": 1.5}, "`scale` must be in (0, 1], got 1.5"),
    ],
)
def test_the_paper_s_parameters_are_refused_out_of_range_with_their_name(change, message):
    from akfs_log.errors import ConfigError

    with pytest.raises(ConfigError) as refused:
        SelectorConfig(**change)
    assert str(refused.value) == message


def test_the_paper_s_parameters_are_taken_at_the_ends_of_their_ranges():
    edges = {"alpha": 1.0, "beta": 0.0, "k": 0.0, "theta0": 0.0, "theta_init": 0.0}
    assert SelectorConfig(**edges, window=1, decay=1.0, scale=1.0).alpha == 1.0
    assert SelectorConfig(alpha=0.0, beta=1.0, decay=1e-9, scale=1e-3).beta == 1.0
    assert SelectorConfig(decay_mode="paper").decay_mode == "paper"


def test_an_unknown_strategy_is_refused_with_the_names_there_are():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.registry import strategy

    with pytest.raises(ConfigError) as refused:
        strategy("nope")
    assert str(refused.value) == (
        "unknown strategy 'nope'; choose one of adaptive, adaptive+, optimal, uniform, interval, "
        "pose, overlap, photo-only, ssim-only, no-warp, fixed-threshold"
    )
    assert strategy("pose").factory == "strategies:PoseSelector"


def test_a_strategy_s_parameters_are_its_defaults_with_what_was_given():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.registry import resolve_params

    assert resolve_params("uniform", {}) == {"n": 10}
    assert resolve_params("uniform", {"n": 3, "tau": None}) == {"n": 3}  # None: not given
    assert resolve_params("adaptive+", {"max_gap_frames": 7}) == {
        "min_overlap": 0.5,
        "max_gap_s": 3.0,
        "max_gap_frames": 7,
    }
    assert resolve_params("adaptive+", {}) == {"min_overlap": 0.5, "max_gap_s": 3.0}
    assert resolve_params("photo-only", {"theta0": 0.1}) == {"theta0": 0.1}
    for name, params, message in [
        (
            "uniform",
            {"tau": 0.5},
            "`tau` does not apply to strategy uniform (a parameter of overlap)",
        ),
        ("uniform", {"theta0": 0.1}, "`theta0` does not apply to strategy uniform"),
        ("pose", {"n": 2, "zz": 1}, "`n` does not apply to strategy pose (a parameter of uniform)"),
        (
            "adaptive",
            {"max_gap_frames": 3},
            "`max_gap_frames` does not apply to strategy adaptive (a parameter of adaptive+, "
            "optimal)",
        ),
    ]:
        with pytest.raises(ConfigError) as refused:
            resolve_params(name, params)
        assert str(refused.value) == message


def test_make_selector_builds_each_kind_with_its_config_and_parameters():
    from akfs_log.selection.offline.selector import OptimalSelector
    from akfs_log.selection.registry import make_selector
    from akfs_log.selection.strategies import FixedThresholdSelector, UniformSelector

    config = SelectorConfig(alpha=0.4, beta=0.6, theta0=0.2)
    offline = make_selector("optimal", config, True, price=0.5)
    assert isinstance(offline, OptimalSelector) and offline.keep_debug is True
    assert offline.config == config and offline.price == 0.5
    assert make_selector("optimal").config == SelectorConfig()
    plain = make_selector("uniform", config, n=4)
    assert type(plain) is UniformSelector and plain.n == 4
    ablation = make_selector("photo-only", config, True, theta0=0.3)
    assert ablation.name == "photo-only" and ablation.keep_debug is True
    assert ablation.config == SelectorConfig(alpha=1.0, beta=0.0, theta0=0.3)  # its own weights
    fixed = make_selector("fixed-threshold")
    assert type(fixed) is FixedThresholdSelector and fixed.name == "fixed-threshold"
    assert fixed.config == SelectorConfig() and fixed.keep_debug is False
    plus = make_selector("adaptive+", config, min_overlap=0.25)
    assert (plus.min_overlap, plus.max_gap_s, plus.max_gap_frames) == (0.25, 3.0, None)
    assert plus.config == config and plus.name == "adaptive+"


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"keyframes": 5, "target_kfcr": 90.0}, "`target_kfcr` and `keyframes` are alternatives"),
        ({"keyframes": 0}, "`keyframes` must be >= 1, got 0"),
        ({"target_kfcr": 100.0}, "`target_kfcr` must be in [0, 100), got 100.0"),
        ({"target_kfcr": -1.0}, "`target_kfcr` must be in [0, 100), got -1.0"),
        ({"name": "uniform", "params": {"tau": 0.5}}, "`tau` does not apply to strategy uniform"),
    ],
)
def test_a_strategy_spec_refuses_a_budget_it_cannot_mean(fields, message):
    from akfs_log.errors import ConfigError
    from akfs_log.selection.registry import StrategySpec

    with pytest.raises(ConfigError) as refused:
        StrategySpec(**fields)
    assert str(refused.value).startswith(message)


def test_a_strategy_spec_s_budget_is_a_keyframe_count():
    from akfs_log.selection.registry import StrategySpec

    assert StrategySpec().target(100) is None and not StrategySpec().has_budget
    assert StrategySpec(keyframes=1).target(100) == 1 and StrategySpec(keyframes=1).has_budget
    assert (
        StrategySpec(target_kfcr=0.0).target(30) == 30 and StrategySpec(target_kfcr=0.0).has_budget
    )
    assert StrategySpec(target_kfcr=90.0).target(100) == 10
    assert StrategySpec(target_kfcr=60.0).target(7) == 3  # 2.8 rounds to 3
    assert StrategySpec(target_kfcr=99.9).target(100) == 1  # at least one
    spec = StrategySpec("uniform", {"n": 4})
    assert spec.resolved() == {"n": 4} and spec.params == {"n": 4}


def test_uniform_keeps_every_n_th_frame_a_fraction_too():
    from akfs_log.errors import ConfigError
    from akfs_log.selection.strategies import UniformSelector

    frames = [_flat(i, i) for i in range(11)]
    whole = UniformSelector(3.0)
    assert type(whole.n) is int and whole.n == 3
    decisions = whole.run(frames).decisions
    assert [d.frame_index for d in decisions if d.is_keyframe] == [0, 3, 6, 9]
    assert decisions[3].detail == "3 frames" and decisions[3].reason.value == "every-n"
    assert decisions[3].reference_keyframe_index == 0 and decisions[4].reference_keyframe_index == 3
    assert decisions[4].reason.value == "below-threshold" and decisions[4].detail == ""
    first = decisions[0]
    assert (first.reason.value, first.reference_keyframe_index, first.detail) == ("first", None, "")
    assert (first.mask_ratio, first.error, first.refractory) == (1.0, 0.0, 0.0)
    assert np.isnan(decisions[4].error) and np.isnan(decisions[4].threshold)
    fraction = UniformSelector(2.5)
    picked = [d.frame_index for d in fraction.run(frames).decisions if d.is_keyframe]
    assert picked == [0, 3, 5, 8, 10] and fraction.n == 2.5  # the multiples of 2.5, rounded up
    again = [d.frame_index for d in fraction.run(frames).decisions if d.is_keyframe]
    assert again == picked  # a run starts afresh
    with pytest.raises(ConfigError, match=r"uniform: `n` must be >= 1, got 0\.5"):
        UniformSelector(0.5)
    assert UniformSelector(1).run(frames[:3]).keyframe_indices == [0, 1, 2]
    # frame m x n to a billionth of a frame: 2 x n - 1e-9 is exactly 2.0 here (the tolerance is
    # inclusive), 3 x n - 1e-9 is past 3
    assert UniformSelector(1.0000000005).run(frames[:4]).keyframe_indices == [0, 1, 2]


def test_the_paper_s_rule_selects_a_view_that_sees_nothing_of_the_keyframe():
    lost = AdaptiveSelector().run([_flat(0, 0), _flat(1, 1, tx=100.0)]).decisions[1]
    assert lost.is_keyframe and lost.reason.value == "no-overlap" and lost.detail == ""
    assert lost.mask_ratio == 0.0
