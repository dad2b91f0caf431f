"""The changed-region rule (two keyframes either side of a change do not explain its middle as a
mosaic of before and after), its ``hold`` cost, and what eval measures of what moves."""

import itertools
import math

import numpy as np
import oracle
import pytest
from helpers import make_frame

from akfs_log.evaluation.metrics import (
    ChangedRegions,
    dynamic_coverage,
    dynamic_gap,
    prediction_errors,
)
from akfs_log.frames import CameraModel
from akfs_log.selection.offline.analysis import analysis_frame, small
from akfs_log.selection.offline.scoring import PairScorer
from akfs_log.selection.offline.table import CostTable, explained
from akfs_log.synthetic import render_frames

W, H = 64, 48  # the analysis width: frames scored as they are
CAMERA = CameraModel(W, H, 50.0, 50.0, (W - 1) / 2, (H - 1) / 2)
WALL = 2.0  # m


def wall(index, shift=0.0, door=None):
    """A still camera (moved ``shift`` m sideways) before a textured wall 2 m away; ``door``: the
    columns ``(start, stop)`` a flat bright door covers in this view."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    x = (u - CAMERA.cx) / CAMERA.fx * WALL + shift  # the wall's own coordinates
    y = (v - CAMERA.cy) / CAMERA.fy * WALL
    gray = 110 + 50 * np.sin(2 * np.pi * x / 0.35) * np.cos(2 * np.pi * y / 0.3)
    if door is not None:
        gray[:, door[0] : door[1]] = 235.0
    rgb = np.repeat(np.clip(np.rint(gray), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    pose = np.eye(4)
    pose[0, 3] = shift
    return make_frame(index, rgb, np.full((H, W), WALL, np.float32), pose, CAMERA)


def maps(before, cur, after):
    """The cost maps of ``cur`` from each keyframe, as pass 1 scores them."""
    scorer = PairScorer(0.7, 0.3, 0.25)
    out = []
    for key in (before, cur, after)[::2]:
        m = np.empty((H, W), np.float32)
        scorer.score(small(key, W), small(cur, W), m)
        out.append(m)
    return out


def test_a_door_half_open_between_two_keyframes_is_not_explained_by_a_mosaic_of_them():
    # the door slides 8 columns a frame: each of its pixels in the middle frame is shown by one
    # keyframe or the other, so the mosaic explains it all; no kept frame shows it there
    before, half, after = wall(0, door=(8, 32)), wall(1, door=(16, 40)), wall(2, door=(24, 48))
    c_a, c_b = maps(before, half, after)
    mosaic, none = explained(c_a, c_b, 0.25, math.inf)
    ruled, region = explained(c_a, c_b, 0.25, 0.1)
    assert not none.any()
    # every pixel from the better of the two: what is left is SSIM's window across door edges
    assert mosaic < 0.04
    # the region where the keyframes disagree: where either shows the door and the other not
    # (widened by the SSIM window), not where both show it (27, 28) or neither does
    assert region[:, 10:22].all() and region[:, 34:46].all()
    assert not region[:, :5].any() and not region[:, 27:29].any() and not region[:, 52:].any()
    # from one keyframe as a whole, a quarter of the frame is wrong: 16 of 64 columns
    assert ruled > 0.1 and ruled > 4 * mosaic
    whole = min(c_a[region].sum(), c_b[region].sum())
    assert ruled == pytest.approx((np.minimum(c_a, c_b)[~region].sum() + whole) / c_a.size)
    # a frame that is its earlier keyframe's state is explained by it, changed region or not
    same, _ = explained(*maps(before, wall(1, door=(8, 32)), after), 0.25, 0.1)
    assert same < 0.01


def test_a_static_view_change_is_still_explained_pixel_by_pixel():
    # the camera moves 4 cm a frame past a still wall: what both keyframes see they agree on
    before, cur, after = wall(0, -0.04), wall(1, 0.0), wall(2, 0.04)
    c_a, c_b = maps(before, cur, after)
    mosaic, _ = explained(c_a, c_b, 0.25, math.inf)
    ruled, region = explained(c_a, c_b, 0.25, 0.1, hold=1.0, distance=1.0)
    assert region.mean() < 0.01
    assert ruled == pytest.approx(mosaic, abs=2e-3)
    # each keyframe alone leaves its own edge uncovered: the union explains the frame
    assert mosaic < min(np.where(c_a >= 0, c_a, 0.25).mean(), np.where(c_b >= 0, c_b, 0.25).mean())


def test_holding_a_changed_state_costs_its_pixels_times_the_distance_to_the_nearer_keyframe():
    # the door slides on, and a second one stands in the middle frame alone (neither keyframe
    # shows it: both miss it alike, so it is no disagreement, but a state they do not keep)
    before, after = wall(0, door=(8, 32)), wall(2, door=(24, 48))
    half = wall(1, door=(16, 40))
    half.rgb[:, 52:60] = 20
    c_a, c_b = maps(before, half, after)
    base, region = explained(c_a, c_b, 0.25, 0.1)
    held, _ = explained(c_a, c_b, 0.25, 0.1, hold=0.02, distance=3.0)
    missed = ~region & (np.minimum(c_a, c_b) > 0.1)  # both see every pixel here
    assert missed[:, 53:59].all() and not region[:, 53:59].any()
    assert held == pytest.approx(base + 0.02 * 3.0 * (region.mean() + missed.mean()))


@pytest.fixture(scope="module")
def doors():
    """Twelve frames of the elevator's doors opening, at the analysis width."""
    rendered = list(render_frames("elevator", frames=150, size=(W, H), seed=3))
    return [r.frame for r in rendered[66:78]]


BAND_TOL = 6.5e-7  # as test_offline's: float32 maps summed in float64 against float64


def test_band_costs_with_the_rule_match_the_oracle_and_only_ever_rise(doors):
    gap = 5
    ruled = CostTable(doors, gap, W, 0.7, 0.3, 0.25, change=0.1, hold=0.01)
    seg, head, tail = oracle.band_costs(doors, gap, 0.25, change=0.1, hold=0.01)
    np.testing.assert_allclose(ruled.seg, seg, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(ruled.head, head, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(ruled.tail(), tail, rtol=0, atol=BAND_TOL)
    mosaic = CostTable(doors, gap, W, 0.7, 0.3, 0.25)
    assert np.all(ruled.seg >= mosaic.seg - BAND_TOL)  # a region from one keyframe, never less
    assert np.any(ruled.seg > mosaic.seg + 1e-3)  # the doors moved: some segments cost more
    # one keyframe: no mosaic, but what it misses is held as a changed state
    assert np.all(ruled.head >= mosaic.head - BAND_TOL)
    assert np.all(ruled.tail() >= mosaic.tail() - BAND_TOL)


def test_the_second_pass_settles_each_dropped_frame_at_the_rule_s_cost_with_its_region(doors):
    from akfs_log.selection.registry import make_selector

    selector = make_selector("optimal", change=0.1, hold=0.01)
    plan = selector.analyse(doors, 2, len(doors))
    costs = {}
    for _, d in selector.decisions(doors):
        costs.update({c.frame_index: c for c in d.costs})
    keys = list(plan.keyframes)
    seg, _, _ = oracle.band_costs(doors, selector.table.gap, 0.25, change=0.1, hold=0.01)
    maps_ = oracle.pair_maps(doors, selector.table.gap)
    for a, b in itertools.pairwise(keys):
        total = 0.0
        for i in range(a + 1, b):
            want = oracle.better(maps_[a, i], maps_[b, i], 0.25, 0.1, 0.01, min(i - a, b - i))
            got = costs[doors[i].index]
            assert got.cost == pytest.approx(want, abs=1e-6)
            assert got.region is not None and got.change == pytest.approx(got.region.mean())
            total += got.cost
        assert total == pytest.approx(seg[a, b - a], abs=1e-5)
    last = keys[-1]  # after the last keyframe: that one alone, its misses held
    assert last < len(doors) - 1  # there is a tail to check
    for i in range(last + 1, len(doors)):
        want = oracle.alone(maps_[last, i], 0.25, 0.1, 0.01, i - last)
        assert costs[doors[i].index].cost == pytest.approx(want, abs=1e-6)
    assert any(c.change > 0 for c in costs.values())  # the doors were seen moving


@pytest.mark.parametrize("count", [15, 8])  # KFCR 90 and 95
def test_parked_with_nothing_moving_one_keyframe_parked_with_a_person_keyframes_on_the_person(
    count,
):
    """stop-and-go: parked for 30 frames with nothing moving, later stopped while a person
    crosses. The default keeps one keyframe of the first stretch and at least as many of the
    crossing as every n-th frame (the mosaic rule kept one)."""
    from akfs_log.selection.budget import calibrate

    rendered = list(render_frames("stop-and-go", frames=150, size=(128, 96), seed=0))
    frames, phases = [r.frame for r in rendered], [r.phase for r in rendered]

    def held(name, **params):
        kept = calibrate(name, frames, count, params=params).result.keyframe_indices
        return sum(phases[k] == "static" for k in kept), sum(phases[k] == "dynamic" for k in kept)

    parked, crossing = held("optimal")
    assert parked == 1
    assert crossing >= held("uniform")[1] > held("optimal", change=math.inf, hold=0.0)[1]


# --- what eval measures of what moves --------------------------------------------------------


def stamped(n, dt_s=0.1):
    return [make_frame(i, wall(i).rgb, wall(i).depth, np.eye(4), CAMERA, int(i * dt_s * 1e9))
            for i in range(n)]  # fmt: skip


def test_dynamic_gap_and_coverage_are_the_brute_force_mean_and_fraction():
    frames = stamped(10)
    moving = [False, False, True, True, True, True, False, False, True, False]
    keyframes = [0, 3, 9]  # 3 shows one; 0 and 9 do not
    shown = [i for i, m in enumerate(moving) if m]
    near = [min(abs(i - k) * 0.1 for k in keyframes if moving[k]) for i in shown]
    assert dynamic_gap(frames, keyframes, moving) == pytest.approx(sum(near) / len(near))
    inside = sum(d <= 0.2 + 1e-9 for d in near) / len(near)
    assert dynamic_coverage(frames, keyframes, moving) == pytest.approx(inside)
    assert dynamic_gap(frames, [0, 9], moving) == pytest.approx(0.9)  # none kept: the span
    assert math.isnan(dynamic_gap(frames, [0], [False] * 10))
    assert math.isnan(dynamic_gap(frames, [0], None))


@pytest.fixture(scope="module")
def crossing():
    rendered = list(render_frames("walking", frames=12, size=(96, 72), seed=1))
    return [r.frame for r in rendered], [r.moving_mask for r in rendered]


def _brute_dynamic_psnr(frames, keyframes, moving):
    """Each dropped frame's moving pixels from one neighbouring keyframe as a whole (warped
    where it reaches, itself as it is elsewhere), the one of least squared error; pooled."""
    grays = [oracle.gray(f.rgb) for f in frames]
    sse, pixels = 0.0, 0
    for i in range(len(frames)):
        if i in keyframes or not moving[i].any():
            continue
        before = [k for k in keyframes if k < i][-1:]
        after = [k for k in keyframes if k > i][:1]
        options = []
        for k in before + after:
            warped, mask = oracle.warp_frame(frames[k], frames[i])
            pred = np.where(mask, warped, grays[k])
            options.append(float(np.sum((pred - grays[i])[moving[i]] ** 2)))
        sse += min(options)
        pixels += int(moving[i].sum())
    return 10 * math.log10(pixels / sse)


@pytest.mark.parametrize("keyframes", [[0, 5, 11], [0, 2, 9]])
def test_dynamic_psnr_is_the_brute_force_one_keyframe_a_region(crossing, keyframes):
    frames, moving = crossing
    assert all(m.any() for m in moving)  # the balloon bobs in every frame
    got = prediction_errors(frames, keyframes, moving=moving)["dynamic_psnr"]
    assert got == pytest.approx(_brute_dynamic_psnr(frames, keyframes, moving), abs=2e-3)


def test_the_judge_takes_the_changed_region_from_one_keyframe_as_the_objective_does(crossing):
    frames, _ = crossing
    keyframes = [0, 6, 11]
    regions = ChangedRegions(frames, W, 0.1)
    judged = prediction_errors(frames, keyframes, regions=regions)
    mosaic = prediction_errors(frames, keyframes, regions=ChangedRegions(frames, W, math.inf))
    # brute force: the region found on the oracle's cost maps of the reduced frames, each of
    # its blocks spread over the full-size pixels it covers; from one keyframe there
    grays = [oracle.gray(f.rgb) for f in frames]
    sq, pixels = 0.0, 0
    for i in range(len(frames)):
        if i in keyframes:
            continue
        a = max(k for k in keyframes if k < i)
        b = min(k for k in keyframes if k > i)
        reduced = [analysis_frame(frames[k], W) for k in (a, i, b)]  # as pass 1 reduces them
        (c1, m1), (c2, m2) = (oracle.pair_cost_map(reduced[j], reduced[1]) for j in (0, 2))
        coarse = m1 & m2 & (np.abs(c1 - c2) > 0.1)
        h, w = grays[i].shape
        rows = np.arange(h) * coarse.shape[0] // h
        cols = np.arange(w) * coarse.shape[1] // w
        region = coarse[rows[:, None], cols[None, :]]
        errors, fills = {}, {}
        for k in (a, b):
            warped, mask = oracle.warp_frame(frames[k], frames[i])
            errors[k] = np.where(mask, np.abs(warped - grays[i]), np.inf)
            fills[k] = np.abs(grays[k] - grays[i])
        nearest = min((a, b), key=lambda k: (abs(k - i), k))
        best = np.minimum(errors[a], errors[b])
        full = np.where(np.isfinite(best), best, fills[nearest])
        if region.any():
            options = [
                np.where(np.isfinite(errors[k]), errors[k], fills[k])[region] for k in (a, b)
            ]
            full[region] = min(options, key=lambda p: float(np.sum(p**2)))
        sq += float(np.sum(full**2))
        pixels += full.size
    assert judged["pooled_psnr"] == pytest.approx(10 * math.log10(pixels / sq), abs=0.02)
    # people crossed: the rule had regions to judge (it differs from the mosaic's judge)
    assert abs(judged["pooled_psnr"] - mosaic["pooled_psnr"]) > 1e-3


def test_the_renderer_marks_only_objects_that_move_at_that_instant():
    rendered = list(render_frames("elevator", frames=150, size=(W, H), seed=0))
    moving = [r.moving_mask.any() for r in rendered]
    shown = [r.dynamic_mask.any() for r in rendered]
    phases = [r.phase for r in rendered]
    # the doors are in view from the start; they move only while they open
    assert sum(shown) > 100
    assert all(p == "dynamic" for p, m in zip(phases, moving, strict=True) if m and p != "slow")
    assert sum(m for p, m in zip(phases, moving, strict=True) if p == "dynamic") == 22
    assert not any(m for p, m in zip(phases, moving, strict=True) if p == "static")
    assert all((r.moving_mask <= r.dynamic_mask).all() for r in rendered)


# --- what the outputs show of it --------------------------------------------------------------


def test_the_changed_fraction_and_region_are_in_the_mcap_and_the_recording(tmp_path):
    import cv2
    from click.testing import CliRunner
    from helpers import annotations, read_rrd, series

    from akfs_log.cli import main

    def run(*args):
        result = CliRunner().invoke(main, [str(a) for a in args])
        assert result.exit_code == 0, result.output

    log, out, rrd = tmp_path / "doors", tmp_path / "out.mcap", tmp_path / "x.rrd"
    run("synth", log, "--scene", "elevator", "--frames", "150", "--size", "96x72", "--quiet")
    run("process", log, out, "--change", "0.1", "--hold", "0.01", "--target-kfcr", "90",
        "--rrd", rrd, "--quiet")  # fmt: skip
    got = annotations(out)
    plan = {m.frame_index: m for _, m in got["/akfs/plan"]}
    changed = {i: m.change for i, m in plan.items() if m.change > 0}
    assert changed and all(not plan[i].is_keyframe for i in changed)
    log_times = {t: m.frame_index for t, m in got["/akfs/plan"]}
    masks = {  # each changed region's mask, at its frame's colour log time
        log_times[t]: cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        for t, m in got["/akfs/change_mask"]
    }
    assert sorted(masks) == sorted(changed)
    for i, mask in masks.items():
        assert mask.shape == (48, 64)  # the analysis scale
        assert (mask > 0).mean() == pytest.approx(changed[i])
    data = read_rrd(rrd)
    recorded = dict(series(data["/metrics/change"]))
    assert {i: v for i, v in recorded.items() if v > 0} == pytest.approx(changed)
    assert len(data["/debug/change"]["EncodedImage:blob"]) >= len(changed)
