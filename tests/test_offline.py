"""The offline strategy (``optimal``) against the oracle: its band costs, its programme and its
exact budgets."""

import dataclasses
import itertools
import math
import warnings

import numpy as np
import oracle
import pytest

from akfs_log.errors import ConfigError, ProcessingError
from akfs_log.selection.base import Plan, Reason
from akfs_log.selection.offline.programme import _programme, plan
from akfs_log.selection.offline.table import CostTable
from akfs_log.selection.registry import STRATEGIES, make_selector
from akfs_log.synthetic import render_frames


class Table:  # the arrays plan() reads, filled by hand
    def __init__(self, seg, head, tail, gap, worst=None):
        self.seg, self.head, self._tail, self.gap, self.frames = seg, head, tail, gap, len(seg)
        self.worst = np.zeros_like(seg) if worst is None else worst
        self.head_worst = np.zeros_like(head)
        self.indices = list(range(len(seg)))

    def tail(self, gap=None, worst=False):
        return np.where(np.isfinite(self._tail), 0.0, np.inf) if worst else self._tail


@pytest.fixture(scope="module")
def frames():
    # 64 px wide: the default analysis width, so pass 1 works on the frames as they are
    return [r.frame for r in render_frames("fast-rotation", frames=11, size=(64, 48), seed=2)]


# the default strategy's changed-region rule, for the oracle where a test runs the strategy as
# it comes (CostTable and the oracle alone default to the mosaic: no changed region)
RULE = {k: STRATEGIES["optimal"].params[k] for k in ("change", "hold")}

# float32 cost maps summed in float64 against the oracle's float64 throughout: the largest gap
# seen is 6.5e-9 (a band cost sums ~10 frames' means); the tolerance is a hundred times that
BAND_TOL = 6.5e-7


@pytest.mark.parametrize("uncovered", [0.25, 0.6])
def test_band_costs_match_oracle(frames, uncovered):
    gap = 4
    table = CostTable(frames, gap, 64, 0.7, 0.3, uncovered)
    seg, head, tail = oracle.band_costs(frames, gap, uncovered)
    assert table.frames == len(frames)
    np.testing.assert_allclose(table.seg, seg, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.head, head, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.tail(), tail, rtol=0, atol=BAND_TOL)
    assert seg[0, 4] > seg[0, 2] > 0  # a longer gap leaves more to explain


@pytest.fixture(scope="module")
def long_frames():
    # a still start, then a turn: long segments are cheap at the start only
    return [r.frame for r in render_frames("stop-and-go", frames=40, size=(64, 48), seed=1)]


def test_segments_past_free_join_frames_of_the_grid_and_are_scored_exactly(long_frames):
    """Segments up to ``free`` frames anywhere; longer ones (and tails, and heads) only between
    positions on the grid, ``inf`` elsewhere; every finite figure the oracle's from all pairs'
    maps; and the pairs further than ``free`` apart scored only from frames of the grid."""
    import akfs_log.selection.offline.scoring as scoring

    gap, free, grid = 12, 4, 3
    scored = []
    maps = scoring.BatchScorer.maps

    def counting(self, window, pairs):
        scored.append(len(pairs))
        return maps(self, window, pairs)

    scoring.BatchScorer.maps = counting
    try:
        table = CostTable(long_frames, gap, 64, 0.7, 0.3, 0.25, free=free, grid=grid)
    finally:
        scoring.BatchScorer.maps = maps
    seg, head, tail = oracle.band_costs(long_frames, gap, 0.25, free=free, grid=grid)
    assert (table.gap, table.free, table.grid) == (gap, free, grid)
    for got, expected in ((table.seg, seg), (table.head, head), (table.tail(), tail)):
        np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
        finite = np.isfinite(expected)
        np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-7, atol=BAND_TOL)
    assert np.isinf(seg[1, 6]) and np.isfinite(seg[3, 9]) and np.isfinite(seg[1, 4])
    pairs = oracle.pair_maps(long_frames, gap)
    worst = max(oracle.better(pairs[3, i], pairs[12, i], 0.25) for i in range(4, 12))
    assert table.worst[3, 9] == pytest.approx(worst, abs=BAND_TOL)
    n = len(long_frames)
    full = sum(min(k, gap) for k in range(n)) * 2  # every pair at most gap apart, both ways
    near = sum(min(k, free) for k in range(n)) * 2
    far = sum(1 for t in range(n) for k in range(max(0, t - gap), t - free) if k % grid == 0) * 2
    assert sum(scored) == near + far and far <= (full - near) / grid + 2 * gap  # a third


def random_table(seed, n=10, gap=4):
    rng = np.random.default_rng(seed)
    seg = np.cumsum(rng.uniform(0, 1, (n, gap + 1)), axis=1)
    seg[:, 1] = 0.0  # nothing lies between neighbours
    head = np.concatenate([[0.0], np.cumsum(rng.uniform(0, 1, gap))])
    tail = np.full(n, np.inf)
    tail[n - 1 - gap :] = np.cumsum(rng.uniform(0, 1, gap + 1))[::-1] - rng.uniform(0, 0.5)
    tail[n - 1] = 0.0
    return seg, head, tail, gap


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("price", [0.05, 0.5, 3.0])
def test_programme_is_the_brute_force_optimum(seed, price):
    seg, head, tail, gap = random_table(seed)
    flags = _programme(seg, head, tail, gap, price)
    chosen = [int(k) for k in np.flatnonzero(flags)]
    got = oracle.objective(chosen, seg, head, tail, gap) + price * len(chosen)
    expected, _ = oracle.best_keyframes(len(seg), seg, head, tail, gap, price=price)
    assert got == pytest.approx(expected, abs=1e-9)


def test_between_equal_cost_plans_the_programme_keeps_its_stated_tie_rule():
    """A stretch of zero-cost frames (a parked robot) offers many optimal plans; the programme
    picks the one its docstring states, the oracle's ``programme_order`` agrees, and the
    keyframes are pinned: the earliest last keyframe, then the latest predecessor, and a
    keyframe that can open the plan does so. (The audit's injected change of this rule passed
    every other test.)"""
    from akfs_log.selection.offline.programme import _exact

    n, gap = 8, 3
    seg = np.zeros((n, gap + 1))  # every dropped frame free: only the price and the gaps count
    head = np.zeros(n)
    tail = np.full(n, np.inf)
    tail[n - 1 - gap :] = 0.0  # the last keyframe within gap of the end
    flags = _programme(seg, head, tail, gap, 1.0)
    chosen = tuple(int(k) for k in np.flatnonzero(flags))
    value, expected = oracle.best_keyframes(n, seg, head, tail, gap, price=1.0)
    # of the 2-keyframe plans (0, 4), (1, 4), (2, 5), (3, 7) ...: the earliest last keyframe,
    # 4, and the latest predecessor of it, 3
    assert value == 2.0 and chosen == expected == (3, 4)
    exact = _exact(seg, head, tail, gap, 3)
    chosen = tuple(int(k) for k in np.flatnonzero(exact))
    _, expected = oracle.best_keyframes(n, seg, head, tail, gap, count=3)
    assert chosen == expected == (2, 3, 4)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("exact_limit", [10**6, 0])  # exact programme, penalty search
def test_every_feasible_budget_is_met_exactly(seed, exact_limit):
    seg, head, tail, gap = random_table(seed)
    n = len(seg)
    optimal = feasible = 0
    for count in range(1, n + 1):
        expected, _ = oracle.best_keyframes(n, seg, head, tail, gap, count=count, first=True)
        result = plan(Table(seg, head, tail, gap), count, 1.0, exact_limit=exact_limit)
        assert result.keyframes[0] == 0
        if not np.isfinite(expected):  # too few keyframes for the gap: the fewest possible
            assert len(result.keyframes) > count
            continue
        assert len(result.keyframes) == count
        feasible += 1
        got = oracle.objective(list(result.keyframes), seg, head, tail, gap)
        assert got >= expected - 1e-9
        optimal += got <= expected + 1e-9
    # the penalty search misses counts on these random costs; the completion gets most of them
    assert optimal == feasible if exact_limit else optimal >= feasible // 2


def test_completing_a_plan_to_a_count_is_the_oracle_s_step_by_step():
    """Where no penalty gives the count, a plan of the programme is completed by single
    insertions or removals, then keyframe moves while they lower the cost: the oracle's steps
    exactly, from plans of every count the programme makes on these tables, to every count."""
    from akfs_log.selection.offline.programme import _complete

    moved = cases = 0
    for seed in range(8):
        seg, head, tail, gap = random_table(seed, n=12, gap=5)
        starts = {}
        for price in np.geomspace(1e-3, 30, 25):
            flags = _programme(seg, head, tail, gap, price)
            starts.setdefault(int(flags.sum()), flags)
        for flags, target in itertools.product(starts.values(), range(1, len(seg) + 1)):
            got = [int(k) for k in np.flatnonzero(_complete(flags, target, seg, head, tail, gap))]
            assert got == oracle.complete(flags, target, seg, head, tail, gap), (seed, target)
            moved += got != oracle.complete(flags, target, seg, head, tail, gap, moves=False)
            cases += 1
    assert cases > 300 and moved > 20  # the moves changed plans: tested, not only insertions


def test_selector_replays_its_plan(frames):
    selector = make_selector("optimal", max_gap_frames=5)
    result = selector.run(frames)
    chosen = selector.plan.keyframes
    assert result.keyframe_indices == [frames[i].index for i in chosen]
    assert chosen[0] == 0 and str(result.decisions[0].reason) == "first"
    for i, d in enumerate(result.decisions[1:], start=1):
        assert d.is_keyframe == (i in chosen)
        assert str(d.reason) == ("planned" if d.is_keyframe else "below-threshold")
        # compared with the last keyframe before it, as the paper's rule is
        assert d.reference_keyframe_index == max(frames[k].index for k in chosen if k < i)
        assert 0 <= d.error <= 0.25 and 0 <= d.mask_ratio <= 1


def test_each_frame_is_given_the_cost_the_plan_counted_and_each_keyframe_its_saving(frames):
    """What ``optimal`` records of its plan (docs/RERUN.md): every frame's cost once settled, as
    the oracle scores it, summing to the plan's cost; and per keyframe what dropping it alone
    would add to the oracle's objective."""
    selector = make_selector("optimal", max_gap_frames=5)
    result = selector.run(frames)
    chosen = list(selector.plan.keyframes)
    settled = [c for d in result.decisions for c in d.costs]
    assert [c.frame_index for c in settled] == [f.index for f in frames]  # each once, in order
    got = np.array([c.cost for c in settled])
    expected = oracle.frame_costs(frames, chosen, **RULE)
    np.testing.assert_allclose(got, expected, rtol=0, atol=3e-7)  # 100x the gap seen (3e-9)
    assert got.sum() == pytest.approx(selector.plan.cost, abs=1e-9)
    seg, head, tail = oracle.band_costs(frames, 5, **RULE)
    savings = [d.saving for d in result.decisions if d.is_keyframe]
    assert len(savings) == len(chosen) and savings[0].previous is None
    assert savings[0].cost_without == np.inf  # the first frame: every plan keeps it
    for c, saving in zip(chosen[1:], savings[1:], strict=True):
        rest = [k for k in chosen if k != c]
        added = oracle.objective(rest, seg, head, tail, 5) - oracle.objective(
            chosen, seg, head, tail, 5
        )
        if np.isfinite(added):
            assert saving.saving == pytest.approx(added, abs=1e-6)
            assert saving.saving > selector.price  # without a budget: kept where it pays
        else:
            assert saving.cost_without == np.inf
    assert any(np.isfinite(s.saving) for s in savings)


def test_exact_budget_on_a_rendered_sequence(frames):
    selector = make_selector("optimal")
    table = None
    for count in (2, 3, 5, 8, 11):  # the widest band first: the others reuse its table
        result = selector.analyse(frames, count, len(frames), table)
        table = selector.table
        assert len(result.keyframes) == count
        assert result.gap == selector.gap_for(len(frames), count) <= table.gap
        assert max(b - a for a, b in itertools.pairwise(result.keyframes)) <= result.gap


def test_bad_parameters_are_refused():
    from akfs_log.errors import ConfigError

    with pytest.raises(ConfigError, match="price"):
        make_selector("optimal", price=0)
    with pytest.raises(ConfigError, match="max_gap_frames"):
        make_selector("optimal", max_gap_frames=0)
    with pytest.raises(ConfigError, match="does not apply"):
        make_selector("optimal", min_overlap=0.5)


def test_a_wider_table_restricted_to_a_band_plans_as_a_table_of_that_band(frames):
    wide = CostTable(frames, 8, 64, 0.7, 0.3, 0.25)
    narrow = CostTable(frames, 3, 64, 0.7, 0.3, 0.25)
    np.testing.assert_allclose(wide.seg[:, :4], narrow.seg)
    for count in (4, 6):
        assert plan(wide, count, 1.0, gap=3) == plan(narrow, count, 1.0)


def test_a_blurred_keyframe_costs_more_and_is_avoided_when_a_sharp_one_does_as_well():
    from akfs_log.selection.offline.programme import blur_costs

    sharp = np.full(9, 100.0)
    sharp[4] = 25.0  # a quarter as sharp as its neighbours
    assert blur_costs(sharp, 3, 2.0)[4] == pytest.approx(2.0 * 0.75)
    assert blur_costs(sharp, 3, 2.0)[3] == 0 and not blur_costs(sharp, 3, 0.0).any()
    n, gap = 9, 8
    seg = np.zeros((n, gap + 1))
    for a in range(n):  # dropping a frame costs 1 whatever explains it: any keyframe will do
        for s in range(2, gap + 1):
            seg[a, s] = s - 1.0
    tail = np.array([float(n - 1 - a) for a in range(n)])
    table = Table(seg, np.zeros(gap + 1), tail, gap)
    table.sharpness = sharp
    table.seg[0, 4] -= 0.1  # frame 4 would be the best second keyframe, slightly, if sharp
    assert plan(table, 2, 1.0).keyframes == (0, 4)
    assert plan(table, 2, 1.0, blur=1.0).keyframes != (0, 4)


@pytest.mark.parametrize(("gap", "weight"), [(2, 1.5), (1, 0.3), (20, 1.0), (3, 0.0), (3, -1.0)])
def test_blur_costs_are_the_oracle_s(gap, weight):
    """Each frame's blur cost against its neighbours' median, on sharpness values below 1 (a
    dark, soft log) and a stretch of zeros (a median of 0 costs nothing); a weight of 0 or less
    costs nothing at all."""
    from akfs_log.selection.offline.programme import blur_costs

    rng = np.random.default_rng(gap)
    sharpness = rng.uniform(0.0, 0.9, 15)
    sharpness[9:14] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by a median of 0, not even with a warning
        got = blur_costs(sharpness, gap, weight)
    np.testing.assert_allclose(got, oracle.blur_costs(sharpness, gap, weight), rtol=1e-12)
    assert (got > 0).any() == (weight > 0)
    assert blur_costs(np.array([]), gap, weight).size == 0


def _gray_frame(gray):
    from helpers import make_frame

    rgb = np.repeat(gray[:, :, None], 3, axis=2)
    return make_frame(0, rgb, np.ones(gray.shape), np.eye(4))


def test_sharpness_is_the_laplacian_variance_of_the_gray_image_at_most_320_wide():
    """The oracle's Laplacian on a gray image; one 960 wide is measured at 320, averaged over
    3x3 blocks (an area resize, not a sample of every third pixel: 9x the variance here)."""
    from akfs_log.selection.offline.analysis import laplacian_variance

    rng = np.random.default_rng(7)
    gray = rng.integers(0, 256, (48, 64)).astype(np.uint8)
    got = laplacian_variance(_gray_frame(gray))
    assert got == pytest.approx(oracle.laplacian_variance(gray), rel=1e-6)
    wide = rng.integers(0, 256, (720, 960)).astype(np.uint8)
    means = np.round(wide.reshape(240, 3, 320, 3).mean(axis=(1, 3)))  # never a half: k / 9
    got = laplacian_variance(_gray_frame(wide))
    assert got == pytest.approx(oracle.laplacian_variance(means), rel=1e-6)
    assert laplacian_variance(_gray_frame(wide), width=960) == pytest.approx(
        oracle.laplacian_variance(wide), rel=1e-6
    )


def test_sharpness_is_measured_only_for_a_blur_cost(frames):
    plain = make_selector("optimal")
    plain.analyse(frames, 5, len(frames))
    assert plain.table.sharpness is None  # the default (blur 0) pays nothing for it
    blurred = make_selector("optimal", blur=0.5)
    result = blurred.analyse(frames, 5, len(frames), plain.table)  # reused only if measured
    assert blurred.table is not plain.table and len(blurred.table.sharpness) == len(frames)
    assert len(result.keyframes) == 5
    with pytest.raises(ProcessingError, match="sharpness"):
        plan(plain.table, 5, 1.0, blur=0.5)


@pytest.mark.parametrize("change", ["zoom", "aspect"])
def test_band_costs_match_oracle_when_the_camera_model_changes(frames, change):
    """A log whose camera changes part-way, from frame 6 on (fx, fy 3 % larger; or 64x40
    images, another aspect ratio, so other analysis frame sizes): pass 1 scores such windows
    pair by pair, and still matches the oracle."""
    if change == "zoom":
        c = frames[0].camera
        zoomed = dataclasses.replace(c, fx=c.fx * 1.03, fy=c.fy * 1.03)
        later = [dataclasses.replace(f, camera=zoomed) for f in frames]
    else:
        later = [r.frame for r in render_frames("fast-rotation", len(frames), (64, 40), seed=2)]
        assert [f.index for f in later] == [f.index for f in frames]
    changed = frames[:6] + later[6:]
    gap = 4
    table = CostTable(changed, gap, 64, 0.7, 0.3, 0.25)
    seg, head, tail = oracle.band_costs(changed, gap, 0.25)
    np.testing.assert_allclose(table.seg, seg, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.head, head, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.tail(), tail, rtol=0, atol=BAND_TOL)
    assert not np.allclose(seg, CostTable(frames, gap, 64, 0.7, 0.3, 0.25).seg, atol=1e-4)


def test_a_frame_already_at_the_analysis_width_is_kept_as_it_is(frames):
    from akfs_log.frames import CameraModel
    from akfs_log.selection.offline.analysis import analysis_frame

    f = frames[0]
    odd = CameraModel(64, 48, 50.0, 50.0, 0.1, 23.5)  # (0.1 + 0.5) - 0.5 is not 0.1 in floats
    f = dataclasses.replace(f, camera=odd)
    kept = analysis_frame(f, 64)
    assert kept.camera == odd and kept.rgb is f.rgb and kept.depth is f.depth
    reduced = analysis_frame(f, 32)
    assert reduced.camera == odd.scaled(0.5) and reduced.rgb.shape == (24, 32, 3)


def _stepped(n, steps):
    """A programme whose keyframe count falls as the penalty rises: ``steps`` are (penalty,
    count) pairs, the count from that penalty on (the first from 0). Records every penalty."""
    calls = []

    def solve(price):
        calls.append(price)
        k = [count for at, count in steps if price >= at][-1]
        flags = np.zeros(n, bool)
        flags[:k] = True
        return flags

    return solve, calls


def test_the_penalty_search_brackets_a_count_it_cannot_meet_in_sixty_halvings():
    from akfs_log.selection.offline.programme import _search

    solve, calls = _stepped(10, [(0.0, 7), (0.01, 3)])
    fewer, more, price = _search(solve, 5, 10)
    assert (int(fewer.sum()), int(more.sum())) == (3, 7)
    assert calls[:3] == [1e-9, 1e4, math.sqrt(1e-9 * 1e4)]  # the range, its geometric middle
    assert len(calls) == 2 + 60
    assert price == min(c for c in calls if c >= 0.01) and price == pytest.approx(0.01, rel=1e-12)


def test_the_penalty_search_stops_at_a_penalty_that_meets_the_count():
    from akfs_log.selection.offline.programme import _search

    solve, calls = _stepped(10, [(0.0, 7), (0.01, 5), (1.0, 3)])
    fewer, more, price = _search(solve, 5, 10)
    assert fewer is more and int(fewer.sum()) == 5
    assert price == calls[-1] and 0.01 <= price < 1.0


def test_the_penalty_search_takes_an_end_of_its_range_that_meets_the_count():
    from akfs_log.selection.offline.programme import _search

    solve, calls = _stepped(1, [(0.0, 1)])  # one frame: one keyframe at any penalty
    fewer, more, price = _search(solve, 1, 1)
    assert calls == [1e-9, 1e3] and price == 1e-9 and fewer is more and int(more.sum()) == 1
    solve, calls = _stepped(10, [(0.0, 7), (1e4, 4)])  # 4 only at the top of the range
    fewer, more, price = _search(solve, 4, 10)
    assert calls == [1e-9, 1e4] and price == 1e4 and fewer is more and int(fewer.sum()) == 4


def test_the_second_pass_refuses_frames_its_analysis_did_not_see(frames):
    selector = make_selector("optimal")
    with pytest.raises(ProcessingError) as refused:
        selector.update(frames[0])
    assert str(refused.value) == "the optimal strategy needs its analysis pass first"
    selector.analyse(frames[:3])
    selector.reset()
    for f in frames[:3]:
        selector.update(f)
    with pytest.raises(ProcessingError) as refused:
        selector.update(frames[3])
    assert str(refused.value) == (
        "the input gave more frames the second time (4) than in the analysis pass (3)"
    )


def test_each_decision_of_the_plan_has_the_oracle_s_figures_and_debug_images(frames):
    selector = make_selector("optimal", keep_debug=True, max_gap_frames=5)
    result = selector.run(frames)
    plan = selector.plan
    chosen = plan.keyframes
    first = result.decisions[0]
    assert (first.error, first.photo_error, first.ssim_error, first.mask_ratio) == (0, 0, 0, 1)
    assert first.detail == "" and first.reference_keyframe_index is None
    np.testing.assert_array_equal(first.debug.warped, first.debug.current)
    assert first.debug.mask.dtype == np.bool_ and first.debug.mask.all()
    assert first.debug.ssim_map.shape == (48, 64) and (first.debug.ssim_map == 1.0).all()
    assert all(d.saving is None for d in result.decisions if not d.is_keyframe)
    for i, (frame, d) in enumerate(zip(frames, result.decisions, strict=True)):
        assert d.frame_index == frame.index and d.timestamp_ns == frame.timestamp_ns
        for value in (d.threshold, d.adaptive_threshold, d.window_mean, d.window_std):
            assert math.isnan(value)
        assert d.refractory == 0.0
        if i == 0:
            continue
        key = max(k for k in chosen if k < i)
        cost, mask = oracle.pair_cost_map(frames[key], frame)
        g = oracle.gray(frame.rgb)
        warped, _ = oracle.warp_frame(frames[key], frame)
        filled = np.where(mask, warped, g)
        ssim = oracle.ssim_map(g, filled)
        assert d.error == pytest.approx(np.where(mask, cost, 0.25).mean(), abs=1e-6)
        assert d.photo_error == pytest.approx(np.abs(g - warped)[mask].mean(), abs=1e-6)
        assert d.ssim_error == pytest.approx(1 - ssim[mask].mean(), abs=1e-5)
        assert d.mask_ratio == mask.mean()
        np.testing.assert_array_equal(d.debug.mask, mask)
        np.testing.assert_allclose(d.debug.warped, warped, atol=1e-6)
        np.testing.assert_allclose(d.debug.current, g, atol=1e-6)
        # float32 blurs: the largest gap seen at a pixel is 1.2e-5 (the means' are below 1e-6)
        np.testing.assert_allclose(d.debug.ssim_map, ssim, atol=1e-4)
        assert d.debug.ssim_map.dtype == d.debug.warped.dtype == np.float32
        planned = (
            f"{len(chosen)} of {plan.frames}, price {plan.price:.3g}, frame cost worst "
            f"{plan.worst:.3g} mean {plan.mean:.3g}"
        )
        assert d.detail == (planned if d.is_keyframe else "")
    idx = plan.indices
    for k, saving in enumerate(d.saving for d in result.decisions if d.is_keyframe):
        assert saving.previous == (idx[k - 1] if k else None)
        assert saving.next == (idx[k + 1] if k + 1 < len(idx) else None)
        assert (saving.cost_with, saving.cost_without) == plan.savings[k]
        assert saving.price == plan.price
    plain = make_selector("optimal", max_gap_frames=5).run(frames).decisions
    assert all(d.debug is None for d in plain)
    assert [d.error for d in plain] == [d.error for d in result.decisions]


def test_band_costs_match_oracle_past_the_table_s_first_64_and_128_rows():
    """140 frames: the table grows twice (past 64 rows and 128) while they stream; each frame
    counted once (progress), its own index kept; the tail at a narrower gap than the table's."""
    long = [r.frame for r in render_frames("slow-pan", frames=140, size=(24, 18), seed=4)]
    calls = []
    table = CostTable(long, 2, 64, 0.7, 0.3, 0.25, on_frame=lambda: calls.append(1))
    seg, head, tail = oracle.band_costs(long, 2)
    assert table.frames == 140 == len(calls) and table.indices == [f.index for f in long]
    assert table.seg.shape == (140, 3) and table.sharpness is None
    np.testing.assert_allclose(table.seg, seg, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.head, head, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.tail(), tail, rtol=0, atol=BAND_TOL)
    one = oracle.band_costs(long, 1)[2]
    np.testing.assert_allclose(table.tail(1), one, rtol=0, atol=BAND_TOL)  # a narrower gap
    np.testing.assert_allclose(table.tail(5), tail, rtol=0, atol=BAND_TOL)  # at most its own


def test_a_table_of_no_more_frames_than_its_band_costs_every_end_and_none_of_its_seg(frames):
    """As many frames as the band plus one, and fewer: every frame may be the last keyframe,
    the first frame's tail (all the others) included."""
    for count in (5, 3, 1):
        table = CostTable(frames[:count], 4, 64, 0.7, 0.3, 0.25)
        seg, head, tail = oracle.band_costs(frames[:count], 4)
        assert np.isfinite(table.tail()).all() and table.tail()[-1] == 0.0
        np.testing.assert_allclose(table.tail(), tail, rtol=0, atol=BAND_TOL)
        np.testing.assert_allclose(table.seg, seg, rtol=0, atol=BAND_TOL)
        np.testing.assert_allclose(table.head, head, rtol=0, atol=BAND_TOL)


def test_band_costs_at_an_analysis_width_below_the_frames_are_the_oracle_s_of_reduced_frames(
    frames,
):
    from akfs_log.selection.offline.analysis import analysis_frame

    table = CostTable(frames, 3, 32, 0.7, 0.3, 0.25)
    reduced = [analysis_frame(f, 32) for f in frames]
    assert reduced[0].camera.width == 32
    seg, head, tail = oracle.band_costs(reduced, 3)
    np.testing.assert_allclose(table.seg, seg, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.head, head, rtol=0, atol=BAND_TOL)
    np.testing.assert_allclose(table.tail(), tail, rtol=0, atol=BAND_TOL)


def test_each_keyframe_s_saving_is_what_the_objective_loses_without_it():
    from akfs_log.selection.offline.programme import savings

    rng = np.random.default_rng(11)
    checked = finite = 0
    for seed in range(6):
        seg, head, tail, gap = random_table(seed, n=10, gap=4)
        for _ in range(20):
            rest = sorted(rng.choice(np.arange(1, 10), rng.integers(1, 6), replace=False))
            chosen = [0, *(int(k) for k in rest)]
            total = oracle.objective(chosen, seg, head, tail, gap)
            if not np.isfinite(total):
                continue
            got = savings(tuple(chosen), seg, head, tail, gap)
            assert len(got) == len(chosen)
            for i, (c, (with_it, without)) in enumerate(zip(chosen, got, strict=True)):
                a = chosen[i - 1] if i else None
                b = chosen[i + 1] if i + 1 < len(chosen) else None
                left = head[c] if a is None else seg[a, c - a]
                right = tail[c] if b is None else seg[c, b - c]
                assert with_it == left + right
                others = [k for k in chosen if k != c]
                lost = oracle.objective(others, seg, head, tail, gap) - total
                if i == 0:
                    assert without == np.inf  # the first frame: every plan keeps it
                elif np.isfinite(lost):
                    assert without - with_it == pytest.approx(lost, abs=1e-12)
                    finite += 1
                else:
                    assert without == np.inf
                checked += 1
    assert checked > 200 and finite > 50


def test_settled_costs_are_the_oracle_s_where_a_keyframe_explains_a_pixel_at_no_cost():
    """A black plane seen sliding sideways (3 of 8 columns a frame): wherever a keyframe sees a
    pixel its cost is exactly 0, which must still count as explained (not fall to the other
    keyframe or to ``uncovered``); frame indices from 100, so positions and indices differ."""
    from helpers import flat_frame, pose_from

    frames = [flat_frame(100 + i, i, pose_from(translation=(0.6 * i, 0, 0))) for i in range(7)]
    for target in (2, 3):
        selector = make_selector("optimal", max_gap_frames=6)
        selector.analyse(frames, target)
        selector.reset()
        decisions = [selector.update(f) for f in frames]
        chosen = list(selector.plan.keyframes)
        settled = sorted((c.frame_index, c.cost) for d in decisions for c in d.costs)
        assert [i for i, _ in settled] == [f.index for f in frames]
        expected = oracle.frame_costs(frames, chosen)
        np.testing.assert_allclose([c for _, c in settled], expected, rtol=0, atol=1e-9)
        assert any(0 < c < 0.25 for c in expected)  # frames part seen at no cost, part not


def test_settled_costs_count_positions_in_the_stream_not_frame_indices(frames):
    """A log read from part-way (frame indices from 100): the nearer keyframe of a dropped frame
    is the nearer in the stream."""
    later = [dataclasses.replace(f, index=f.index + 100) for f in frames]
    selector = make_selector("optimal", max_gap_frames=5)
    result = selector.run(later)
    chosen = list(selector.plan.keyframes)
    assert result.keyframe_indices == [100 + k for k in chosen]
    got = [c.cost for d in result.decisions for c in d.costs]
    np.testing.assert_allclose(got, oracle.frame_costs(frames, chosen, **RULE), rtol=0, atol=3e-7)


def test_a_second_pass_that_differs_from_the_first_is_given_no_saving_it_did_not_earn(frames):
    selector = make_selector("optimal", max_gap_frames=5)
    chosen = list(selector.analyse(frames).keyframes)
    assert len(chosen) >= 3
    dropped = [f for i, f in enumerate(frames) if i != chosen[1]]  # a keyframe missing
    selector.reset()
    keys = [d for d in (selector.update(f) for f in dropped) if d.is_keyframe]
    assert keys[0].saving is not None and keys[1].frame_index == frames[chosen[2]].index
    assert keys[1].saving is None  # the plan's second keyframe was not this one
    j = next(i for i in range(chosen[1], len(frames)) if i not in chosen)
    repeated = [*frames[:j], frames[chosen[1]], *frames[j + 1 :]]  # a keyframe given twice
    selector.reset()
    keys = [d for d in (selector.update(f) for f in repeated) if d.is_keyframe]
    assert len(keys) == len(chosen) + 1  # one more than the plan has savings for
    assert keys[1].saving is not None and keys[2].saving is None and keys[-1].saving is None
    selector.reset()  # a second pass without the first frame: none is a keyframe till the next
    later = [selector.update(f) for f in frames[1:]]
    assert [d.is_keyframe for d in later] == [i in chosen for i in range(1, len(frames))]
    assert later[0].reference_keyframe_index is None and not later[0].costs


def _first_keyframe_head(head, gap):
    """The head ``plan`` uses: the first frame is always a keyframe, so no other may start."""
    forced = np.full(gap + 1, np.inf)
    forced[0] = head[0]
    return forced


def _solver(seg, first, tail, gap):
    """The programme at a penalty, as ``plan`` hands it to the penalty search."""
    return lambda price: _programme(seg, first, tail, gap, price)


@pytest.mark.parametrize("seed", range(4))
def test_a_plan_is_the_brute_force_optimum_with_every_field_filled(seed):
    """Every count to past the frames (more than there are: all of them), and no count at a
    price: the oracle's least-cost keyframes holding frame 0, at its cost, the frames' own
    indices (from 100 here), the band, the price, and each keyframe's saving."""
    from akfs_log.selection.offline.programme import savings

    seg, head, tail, gap = random_table(seed)
    n = len(seg)
    table = Table(seg, head, tail, gap)
    table.indices = [100 + 3 * k for k in range(n)]
    first = _first_keyframe_head(head, gap)
    for count in range(1, n + 3):
        expected, chosen = oracle.best_keyframes(
            n, seg, first, tail, gap, min(count, n), first=True
        )
        got = plan(table, count, 1.0)
        if not np.isfinite(expected):  # fewer than the gap allows: more, tested above
            continue
        assert (got.keyframes, got.frames, got.gap) == (chosen, n, gap), count
        assert got.indices == tuple(100 + 3 * k for k in chosen)
        assert got.cost == pytest.approx(expected, abs=1e-12)
        assert got.savings == savings(chosen, seg, first, tail, gap)
    for price in (0.05, 0.5, 3.0):
        expected, chosen = oracle.best_keyframes(n, seg, first, tail, gap, price=price)
        got = plan(table, None, price)
        assert (got.keyframes, got.price) == (chosen, price)
        assert got.cost + price * len(chosen) == pytest.approx(expected, abs=1e-12)


def test_a_plan_of_no_frames_is_empty_at_its_band():
    empty = Table(np.zeros((0, 5)), np.zeros(5), np.zeros(0), 4)
    assert plan(empty, 3, 2.5) == plan(empty, None, 2.5) == Plan((), 0, (), 2.5, 0.0, 4, (), 0, 0)
    assert plan(empty, 3, 2.5, gap=2).gap == 2


def test_a_budget_s_plan_is_at_a_penalty_that_gives_its_count_or_just_gives_fewer():
    """The plan's price is the penalty its programme was solved at: solving at it again gives
    the plan itself (a penalty met the count, or the count is below the fewest the gap allows),
    or, where no penalty gives the count, the plan just below it that was completed."""
    itself = below = 0
    for seed in range(5):
        seg, head, tail, gap = random_table(seed)
        first = _first_keyframe_head(head, gap)
        for count in range(2, len(seg)):
            got = plan(Table(seg, head, tail, gap), count, 1.0, exact_limit=0)
            again = tuple(
                int(k) for k in np.flatnonzero(_programme(seg, first, tail, gap, got.price))
            )
            if again == got.keyframes:
                itself += 1
            else:
                assert len(again) < count == len(got.keyframes), (seed, count)
                below += 1
    assert itself > 10 and below > 3


def test_a_budget_is_solved_exactly_up_to_the_limit_and_completed_beyond():
    """Where the penalty search and its completion miss the optimum, a limit of exactly frames
    x keyframes still solves the budget exactly; one less completes the closer of the two
    plans either side of the count (the oracle's completion of each, the cheaper taken)."""
    from akfs_log.selection.offline.programme import _search

    boundary = 0
    for seed in range(8):
        seg, head, tail, gap = random_table(seed, n=12, gap=5)
        n, table = len(seg), Table(seg, head, tail, gap)
        first = _first_keyframe_head(head, gap)
        for count in range(2, n):
            expected, chosen = oracle.best_keyframes(n, seg, first, tail, gap, count, first=True)
            if not np.isfinite(expected):
                continue
            assert plan(table, count, 1.0, exact_limit=n * count).keyframes == chosen
            fewer, more, _ = _search(_solver(seg, first, tail, gap), count, n)
            if int(fewer.sum()) == count:
                continue  # a penalty gives the count: no completion
            options = [oracle.complete(f, count, seg, first, tail, gap) for f in (fewer, more)]
            options = [o for o in options if len(o) == count] or options
            best = min(options, key=lambda o: oracle.objective(o, seg, first, tail, gap))
            got = plan(table, count, 1.0, exact_limit=n * count - 1)
            assert list(got.keyframes) == best, (seed, count)
            boundary += tuple(best) != chosen
    assert boundary > 3  # the limit changed the plan: both sides of it tested


@pytest.mark.parametrize("weight", [0.4, 2.0])
def test_a_plan_with_a_blur_cost_is_the_optimum_of_the_blurred_band_costs(weight):
    """A keyframe's blur cost joins the segment it ends (the first frame's, which every plan
    keeps, none): the brute force over the band costs so raised, its cost and keyframes."""
    from akfs_log.selection.offline.programme import blur_costs

    rng = np.random.default_rng(5)
    for seed in range(4):
        seg, head, tail, gap = random_table(seed)
        n, original = len(seg), seg.copy()
        table = Table(seg, head, tail, gap)
        table.sharpness = rng.uniform(10.0, 100.0, n)
        extra = oracle.blur_costs(table.sharpness, gap, weight)
        blurred = seg.copy()
        for a, s in itertools.product(range(n), range(1, gap + 1)):
            if a + s < n:
                blurred[a, s] += extra[a + s]
        first = _first_keyframe_head(head, gap)
        for count in range(2, n):
            expected, chosen = oracle.best_keyframes(
                n, blurred, first, tail, gap, count, first=True
            )
            if not np.isfinite(expected):
                continue
            got = plan(table, count, 1.0, blur=weight)
            assert got.keyframes == chosen and got.cost == pytest.approx(expected, abs=1e-12)
        assert np.array_equal(table.seg, original)  # the table's own costs untouched
        np.testing.assert_allclose(blur_costs(table.sharpness, gap, weight), extra, rtol=1e-12)


def _optimal(**changes):
    """An ``OptimalSelector`` built directly (its own checks, not the registry's)."""
    from akfs_log.selection.offline.selector import OptimalSelector

    params = {"config": None, "keep_debug": False, "price": 1.0, "max_gap_frames": 5}
    params |= {"width": 64, "uncovered": 0.25, "blur": 0.0, **changes}
    return OptimalSelector(**params)


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("price", 0.0, "`price` must be a number > 0, got 0.0"),
        ("price", -1.0, "`price` must be a number > 0, got -1.0"),
        ("price", math.nan, "`price` must be a number > 0, got nan"),
        ("price", math.inf, "`price` must be a number > 0, got inf"),
        ("max_gap_frames", 0, "`max_gap_frames` must be an integer >= 1, got 0"),
        ("max_gap_frames", 2.0, "`max_gap_frames` must be an integer >= 1, got 2.0"),
        ("width", 7, "`width` must be an integer >= 8, got 7"),
        ("width", 64.0, "`width` must be an integer >= 8, got 64.0"),
        ("uncovered", -0.01, "`uncovered` must be a number >= 0, got -0.01"),
        ("uncovered", math.inf, "`uncovered` must be a number >= 0, got inf"),
        ("blur", -1.0, "`blur` must be a number >= 0, got -1.0"),
        ("blur", math.nan, "`blur` must be a number >= 0, got nan"),
    ],
)
def test_each_bad_optimal_parameter_is_refused_by_name(name, value, message):
    from akfs_log.errors import ConfigError

    with pytest.raises(ConfigError) as raised:
        _optimal(**{name: value})
    assert str(raised.value) == message


def test_optimal_parameters_at_their_bounds_are_kept_as_given():
    from akfs_log.selection.base import SelectorConfig

    s = _optimal(price=1e-300, max_gap_frames=1, width=8, uncovered=0.0, blur=0.0)
    assert (s.price, s.max_gap, s.width, s.uncovered, s.blur) == (1e-300, 1, 8, 0.0, 0.0)
    assert s.config == SelectorConfig() and s.keep_debug is False
    assert s.table is None and s.plan is None and s.mask is None
    config = SelectorConfig(alpha=0.5, beta=0.5)
    s = _optimal(config=config, keep_debug=True, uncovered=0.6, blur=0.3)
    assert (s.config, s.keep_debug, s.uncovered, s.blur) == (config, True, 0.6, 0.3)


@pytest.mark.parametrize(
    ("frames", "target", "gap", "free", "grid"),
    [
        (None, 5, 7, 7, 1),
        (100, None, 7, 7, 1),
        (100, 10, 50, 13, 3),
        (100, 7, 72, 18, 4),
        (100, 0, 500, 125, 25),
        (3, 10, 2, 2, 1),
    ],
)
def test_the_band_is_the_longest_gap_without_a_budget_and_a_spread_of_the_mean_gap_with_one(
    frames, target, gap, free, grid
):
    """With a budget the band is 5 mean gaps, segments up to 1.25 of them free and the longer
    ones on a grid of a quarter mean gap; without one, ``max_gap_frames``, all of it free."""
    s = _optimal(max_gap_frames=7)
    assert s.gap_for(frames, target) == gap
    assert (s.free_for(frames, target), s.grid_for(frames, target)) == (free, grid)


def test_pass_one_scores_with_the_strategy_s_weights_width_and_uncovered_cost(frames):
    from akfs_log.selection.base import SelectorConfig

    config = SelectorConfig(alpha=0.4, beta=0.6)
    s = _optimal(config=config, width=32, uncovered=0.6)
    calls = []
    table = s.costs(frames, 3, lambda: calls.append(1))
    direct = CostTable(frames, 3, 32, 0.4, 0.6, 0.6)
    assert len(calls) == len(frames) and table.gap == 3 and table.sharpness is None
    np.testing.assert_array_equal(table.seg, direct.seg)
    np.testing.assert_array_equal(table.tail(), direct.tail())
    sharp = _optimal(blur=0.5).costs(frames, 3)
    assert sharp.sharpness is not None and len(sharp.sharpness) == len(frames)


def test_an_analysis_reuses_a_table_wide_enough_and_measured_enough_and_replans_it(frames):
    s = _optimal(max_gap_frames=4)
    calls = []
    first = s.analyse(frames, None, len(frames), on_frame=lambda: calls.append(1))
    wide = s.table
    assert len(calls) == len(frames) and (wide.gap, wide.free, wide.grid) == (4, 4, 1)
    assert first == plan(wide, None, 1.0, gap=4)
    s.analyse(frames, None, len(frames), table=wide)  # a band of exactly the table's: reused
    assert s.table is wide
    budget = s.analyse(frames, 6, len(frames), table=wide)  # gap_for(11, 6) = 10 > 4: again
    table = s.table
    assert table is not wide and (table.gap, table.free, table.grid) == (10, 3, 1)
    assert budget == s.plan == plan(table, 6, 1.0, gap=10)
    assert s._position == 0 and s._chosen == set(budget.indices)  # reset for pass 2
    more = s.analyse(frames, 8, len(frames), table=table)  # band 7, free 2, grid 1: reused
    assert s.table is table and more == plan(table, 8, 1.0, gap=7)
    gridded = s.costs(frames, 10, free=3, grid=2)  # long enough, but its grid lacks frames
    s.analyse(frames, 6, len(frames), table=gridded)
    assert s.table is not gridded and (s.table.free, s.table.grid) == (3, 1)
    blurred = _optimal(max_gap_frames=4, blur=0.5)
    blurred.analyse(frames, None, len(frames), table=wide)  # no sharpness measured: again
    assert blurred.table is not wide and blurred.table.sharpness is not None
    assert blurred.plan == plan(blurred.table, None, 1.0, gap=4, blur=0.5)


def test_a_second_run_over_a_stream_repeats_the_first(frames):
    """Pass 2 starts afresh on every run; frames that are no list are held for both passes."""
    s = _optimal(max_gap_frames=4)
    first = s.run(iter(frames))  # a plan made from an iterator's frames
    assert s.plan == plan(s.table, None, 1.0, gap=4)  # at its price: no budget
    assert 1 < len(first.keyframe_indices) < len(frames) == s.plan.frames
    second = s.run(frames)
    assert first.decisions == second.decisions
    assert [d.costs for d in first.decisions] == [d.costs for d in second.decisions]


def test_a_plan_in_a_band_narrower_than_its_table_s_leaves_no_longer_gap_at_the_end(frames):
    """A table scored for gaps of 8 planned for gaps of 3 (a budget's band): at a price that
    wants few keyframes the last still lies within 3 frames of the end, as the table of that
    band plans it."""
    wide = CostTable(frames, 8, 64, 0.7, 0.3, 0.25)
    narrow = CostTable(frames, 3, 64, 0.7, 0.3, 0.25)
    got = plan(wide, None, 50.0, gap=3)
    assert got == plan(narrow, None, 50.0)
    assert got.keyframes[-1] >= len(frames) - 1 - 3
    assert max(np.diff(got.keyframes)) <= 3
    assert len(plan(wide, None, 50.0).keyframes) < len(got.keyframes)  # as the wide band would not


def test_a_blur_cost_without_measured_sharpness_is_refused_by_what_it_needs():
    table = Table(*random_table(0))
    table.sharpness = None
    with pytest.raises(ProcessingError) as raised:
        plan(table, 3, 1.0, blur=0.5)
    assert str(raised.value) == "a blur cost needs a cost table that measured sharpness"


def test_of_two_completions_the_one_that_meets_the_count_is_taken_even_if_dearer(monkeypatch):
    """The completion of the plan above the count can stop short of it (each removal would
    leave too long a gap); the plan is then the completion from below, which meets the count,
    however much cheaper the other."""
    from akfs_log.selection.offline import programme

    complete = programme._complete

    def stuck_above(flags, target, *costs):
        return complete(flags, target, *costs) if flags.sum() < target else flags.copy()

    monkeypatch.setattr(programme, "_complete", stuck_above)
    seg, head, tail, gap = random_table(1)
    table = Table(seg, head, tail, gap)
    first = _first_keyframe_head(head, gap)
    solve = _solver(seg, first, tail, gap)
    taken = 0
    for count in range(3, len(seg)):
        got = plan(table, count, 1.0, exact_limit=0)
        assert len(got.keyframes) == count
        fewer, more, _ = programme._search(solve, count, len(seg))
        if int(fewer.sum()) != count:
            cheaper = oracle.objective(list(np.flatnonzero(more)), seg, first, tail, gap)
            taken += cheaper < got.cost
    assert taken > 0


def test_a_batch_of_pairs_scores_each_pair_as_the_pair_scorer_does(frames):
    """``BatchScorer.maps`` (pass 1's one parallel call a frame) against ``PairScorer.score``
    (pass 2's pair by pair) for batches of one, two and three pairs, and in a window whose
    frames have two camera models (scored pair by pair): float32 maps, one per pair, in order,
    equal to the last bit (the batch pads each pair's SSIM inputs as the blur's border would)."""
    from akfs_log.selection.offline.analysis import small
    from akfs_log.selection.offline.scoring import BatchScorer, FrameWindow, PairScorer

    c = frames[0].camera
    zoomed = dataclasses.replace(c, fx=c.fx * 1.03, fy=c.fy * 1.03)
    mixed = [*frames[:2], dataclasses.replace(frames[2], camera=zoomed), frames[3]]
    for stream in (frames[:4], mixed):
        smalls = [small(f, 64) for f in stream]
        window = FrameWindow(4)
        for n, f in enumerate(smalls):
            window.put(n, f)
        assert window.mixed == (stream is mixed)
        batch = BatchScorer(0.7, 0.3, 0.25)
        for pairs in ([(0, 1)], [(1, 0), (3, 2)], [(0, 3), (2, 1), (1, 2)]):
            maps = batch.maps(window, pairs)
            assert len(maps) == len(pairs)
            for (i, j), got in zip(pairs, maps, strict=True):
                expected = np.empty(smalls[j].gray.shape, np.float32)
                PairScorer(0.7, 0.3, 0.25).score(smalls[i], smalls[j], expected)
                assert got.dtype == np.float32 and got.shape == (expected.size,)
                np.testing.assert_array_equal(got, expected.ravel())


def test_the_pair_scorer_keeps_its_buffers_for_one_size_and_its_mask_is_a_boolean_image(frames):
    """Pass 2 scores a pair a frame into buffers it keeps while the size does not change (made
    anew for another size); the valid mask it hands the optimal strategy, which shows it, is a
    boolean image as the adaptive strategy's."""
    from akfs_log.selection.offline.analysis import small
    from akfs_log.selection.offline.scoring import PairScorer

    smalls = [small(f, 64) for f in frames[:3]]
    scorer = PairScorer(0.7, 0.3, 0.25)
    out = np.empty(smalls[1].gray.shape, np.float32)
    scorer.score(smalls[0], smalls[1], out)
    kept = [scorer.warped, scorer.mask, scorer.ssim_map]
    scorer.score(smalls[1], smalls[2], out)
    now = [scorer.warped, scorer.mask, scorer.ssim_map]
    assert all(a is b for a, b in zip(kept, now, strict=True))  # the same arrays
    assert scorer.mask.dtype == np.bool_ and scorer.warped.dtype == np.float32
    reduced = small(frames[0], 32)
    scorer.score(reduced, reduced, np.empty(reduced.gray.shape, np.float32))
    assert scorer.warped is not kept[0] and scorer.mask.shape == reduced.gray.shape
    selector = make_selector("optimal", max_gap_frames=4)
    selector.analyse(frames)
    for f in frames[:3]:
        selector.update(f)
        assert selector.mask.dtype == np.bool_ and selector.mask.shape == smalls[0].gray.shape


def test_a_pair_s_cost_is_the_float64_mean_of_its_map_and_one_that_sees_nothing_is_nan():
    """``PairScorer.score``: the cost is the mean, summed in float64, of the map with
    ``uncovered`` where the keyframe does not reach (float32 sums are ~1e-8 off); the photometric
    and SSIM errors of a pair that shares no pixel are NaN, its cost ``uncovered``."""
    from akfs_log.selection.offline.analysis import small
    from akfs_log.selection.offline.scoring import UNSEEN, PairScorer

    rendered = [r.frame for r in render_frames("fast-rotation", frames=4, size=(64, 48), seed=5)]
    key, cur = small(rendered[0], 64), small(rendered[3], 64)
    out = np.empty(cur.gray.shape, np.float32)
    got = PairScorer(0.7, 0.3, 0.4).score(key, cur, out)
    assert 0 < (out == UNSEEN).sum() < out.size  # some pixels out of the keyframe's view
    explained = np.where(out == UNSEEN, 0.4, out.astype(np.float64))
    assert got.cost == pytest.approx(explained.mean(), rel=0, abs=1e-12)
    assert got.mask_ratio == pytest.approx((out != UNSEEN).mean(), abs=1e-12)
    pose = key.pose.copy()
    pose[:3, 3] = [0.0, 0.0, -1000.0]  # a keyframe far behind the current camera: nothing seen
    got = PairScorer(0.7, 0.3, 0.4).score(dataclasses.replace(key, pose=pose), cur, out)
    assert (out == UNSEEN).all() and got.mask_ratio == 0.0
    assert got.cost == pytest.approx(0.4, rel=0, abs=1e-12)
    assert math.isnan(got.photo) and math.isnan(got.ssim)


@pytest.fixture(scope="module")
def short_go():
    """Ten frames of stop-and-go at the analysis width: a parked start, then motion."""
    return [r.frame for r in render_frames("stop-and-go", frames=60, size=(64, 48), seed=0)][22:32]


def _bounds(frames, gap, rule=None):
    """Three bounds well between the oracle's frame costs (none on a knife's edge)."""
    maps = oracle.pair_maps(frames, gap)
    n = len(frames)
    rule = rule or {}
    costs = sorted(
        {
            round(
                oracle.better(
                    maps[a, i], maps[a + s, i], 0.25, **rule, distance=min(i - a, a + s - i)
                ),
                9,
            )
            for a in range(n)
            for s in range(2, gap + 1)
            if a + s < n
            for i in range(a + 1, a + s)
        }
    )
    return [(costs[k] + costs[k + 1]) / 2 for k in (len(costs) // 5, len(costs) // 2, -3)]


@pytest.mark.parametrize("rule", [{}, RULE], ids=["mosaic", "default rule"])
def test_a_bounded_plan_is_the_fewest_keyframes_that_meet_the_bound_by_brute_force(short_go, rule):
    """``bounded``: the fewest keyframes with which no frame costs more than the bound, of
    those the cheapest, against every subset of a ten-frame log scored by the oracle (with the
    mosaic rule, and with the default's changed region and hold)."""
    from akfs_log.selection.offline.programme import bounded

    gap = 4
    table = CostTable(short_go, gap, 64, 0.7, 0.3, 0.25, **rule)
    for bound in _bounds(short_go, gap, rule):
        chosen, costs = oracle.fewest_keyframes(short_go, bound, gap, **rule)
        got = bounded(table, bound)
        assert got.keyframes == chosen and got.bound == bound and got.price == 0.0
        dropped = [c for k, c in enumerate(costs) if k not in chosen]
        assert got.worst == pytest.approx(max(dropped), abs=BAND_TOL) and got.worst <= bound
        assert got.mean == pytest.approx(np.mean(dropped), abs=BAND_TOL)
        assert got.cost == pytest.approx(costs.sum(), abs=BAND_TOL)
    assert bounded(table, 0.0).keyframes == tuple(range(len(short_go)))  # only all frames
    assert len(bounded(table, 10.0).keyframes) == math.ceil((len(short_go) - 1) / gap)
    with pytest.raises(ProcessingError, match="a bound on a frame's cost must be a number >= 0"):
        bounded(table, -1.0)


@pytest.mark.parametrize("scene", ["stop-and-go", "walking", "elevator"])
def test_a_bounded_plan_meets_its_bound_on_every_dropped_frame_by_the_oracle(scene):
    from akfs_log.selection.offline.analysis import analysis_frame

    # rendered at the suite's size and reduced as pass 1 reduces them (a 64x48 render is noisier)
    rendered = render_frames(scene, frames=40, size=(256, 192), seed=0)
    frames = [analysis_frame(r.frame, 64) for r in rendered]
    selector = _optimal(max_frame_error=0.06, max_gap_frames=12, **RULE)
    result = selector.run(frames)
    chosen = sorted(f.index for f, d in zip(frames, result.decisions, strict=True) if d.is_keyframe)
    costs = oracle.frame_costs(frames, chosen, **RULE)
    dropped = np.delete(costs, chosen)
    assert dropped.max() <= 0.06 + 1e-6
    assert selector.plan.worst == pytest.approx(dropped.max(), abs=BAND_TOL)
    assert 1 < len(chosen) < len(frames)  # the bound, not the band, set the count
    planned = [d for d in result.decisions if d.reason is Reason.PLANNED]
    assert planned and planned[0].detail.startswith(f"{len(chosen)} of 40, bound 0.06, frame cost")


def test_a_bound_and_a_budget_are_alternatives():
    from akfs_log.selection.registry import StrategySpec

    with pytest.raises(ConfigError, match="`max_frame_error` and a keyframe budget"):
        StrategySpec("optimal", {"max_frame_error": 0.05}, keyframes=4)
    with pytest.raises(ConfigError, match="`max_frame_error` must be a number >= 0"):
        _optimal(max_frame_error=-0.1)


def test_a_selection_s_worst_and_mean_frame_cost_count_the_frames_before_its_first_keyframe(
    short_go,
):
    from akfs_log.selection.offline.programme import figures

    gap = 4
    table = CostTable(short_go, gap, 64, 0.7, 0.3, 0.25)
    maps = oracle.pair_maps(short_go, gap)
    chosen = (2, 5, 8)
    costs = [oracle.alone(maps[2, 0], 0.25), oracle.alone(maps[2, 1], 0.25)]
    costs += [oracle.better(maps[a, i], maps[b, i], 0.25) for a, b in ((2, 5), (5, 8))
              for i in range(a + 1, b)]  # fmt: skip
    costs.append(oracle.alone(maps[8, 9], 0.25))
    worst, mean = figures(chosen, table)
    assert worst == pytest.approx(max(costs), abs=BAND_TOL)
    assert mean == pytest.approx(np.mean(costs), abs=BAND_TOL)
    assert figures(tuple(range(10)), table) == (0.0, 0.0)
    assert all(math.isnan(x) for x in figures((0, 6), table))  # a gap past the band
    assert all(math.isnan(x) for x in figures((5, 9), table))  # a first keyframe past it
    gridded = CostTable(short_go, gap, 64, 0.7, 0.3, 0.25, free=2, grid=2)
    assert all(math.isnan(x) for x in figures((0, 3, 6, 9), gridded))  # off its grid
    assert figures((0, 4, 8, 9), gridded) == pytest.approx(figures((0, 4, 8, 9), table))
