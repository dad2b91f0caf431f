"""Evaluation metrics on hand-made cases, budget matching, ablations, and eval end to end."""

import dataclasses
import itertools
import math
import os
import re
from pathlib import Path

import numpy as np
import oracle
import pytest
from click.testing import CliRunner

from akfs_log import AdaptiveSelector, CameraModel, Frame, SelectorConfig
from akfs_log.cli import main
from akfs_log.evaluation.metrics import (
    COLUMNS,
    ChangedRegions,
    Sequence3D,
    build_cloud,
    cloud_metrics,
    dynamic_coverage,
    frame_points,
    prediction_errors,
    truth_points,
)
from akfs_log.selection.budget import calibrate
from akfs_log.selection.registry import STRATEGIES, make_selector
from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def walking():
    rendered = list(render_frames("walking", frames=60, size=(96, 72), seed=1))
    return [r.frame for r in rendered], [r.moving_mask for r in rendered]


@pytest.fixture(scope="module")
def walking40():
    """A short walking sequence for the budget tests (40 frames of 64x48)."""
    return [r.frame for r in render_frames("walking", frames=40, size=(64, 48), seed=2)]


def row(strategy, figures=(), *, sequence="s", budget="b", reachable=True, **columns):
    """One row of eval's tables: a strategy's ``figures`` (metric: value) on a sequence at a
    budget, and any other ``columns``."""
    return {**dict(figures), **columns, "sequence": sequence, "budget": budget,
            "strategy": strategy, "reachable": reachable}  # fmt: skip


def plane_frame(index, z=2.0, back=0.0, size=(40, 30)):
    """A camera looking at a flat wall ``z`` m ahead, standing ``back`` m further back."""
    w, h = size
    cam = CameraModel(w, h, 30.0, 30.0, (w - 1) / 2, (h - 1) / 2)
    pose = np.eye(4)
    pose[2, 3] = -back
    return Frame(
        index,
        index * 10**8,
        np.full((h, w, 3), 100, np.uint8),
        np.full((h, w), z, np.float32),
        pose,
        cam,
    )


def test_identical_clouds_are_at_distance_zero_and_a_plane_is_normal_consistent():
    frames = [plane_frame(0), plane_frame(1)]
    parts = [frame_points(f) for f in frames]
    cloud = build_cloud(parts, 0.01)
    m = cloud_metrics(cloud, parts, [0, 1], 0.01)
    assert m["accuracy"] == 0 and m["completeness"] == 0 and m["chamfer"] == 0
    assert m["normal_consistency"] == pytest.approx(1.0)
    assert m["coverage"] == 1.0


def test_a_cloud_shifted_by_d_is_at_distance_d():
    d = 0.05
    # the same grid of points moved d along the wall's normal
    base, shifted = frame_points(plane_frame(0)), frame_points(plane_frame(1, back=d))
    tree_ref = build_cloud([base], 1e-4)
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(tree_ref.points).query(shifted[0])
    assert dist.mean() == pytest.approx(d, rel=1e-6)
    # through the metric: the all-frames cloud holds both planes, the keyframes only the near one
    parts = [base, shifted]
    m = cloud_metrics(build_cloud(parts, 1e-4), parts, [0], 1e-4)
    assert m["accuracy"] == pytest.approx(0.0, abs=1e-12)
    assert m["completeness"] == pytest.approx(d / 2, rel=1e-3)  # half the points are d away
    assert m["coverage"] == pytest.approx(0.5, abs=0.01)


def test_keeping_every_frame_predicts_perfectly(walking):
    frames, dynamic = walking
    everything = [f.index for f in frames]
    m = prediction_errors(frames, everything)
    assert m["dropped_l1"] == 0 and m["uncovered"] == 0
    seq = Sequence3D("w", frames, dynamic)
    row = seq.evaluate(calibrate("uniform", frames, len(frames)))
    assert row["keyframes"] == len(frames) and row["coverage"] == 1.0 and row["chamfer"] == 0
    assert row["dynamic_coverage"] == 1.0


def test_prediction_of_a_static_view_from_itself_is_exact():
    frames = [plane_frame(i) for i in range(4)]
    m = prediction_errors(frames, [0])
    assert m["dropped_l1"] == pytest.approx(0.0, abs=1e-7) and m["uncovered"] == 0
    assert math.isinf(m["dropped_psnr"]) or m["dropped_psnr"] > 100


def _judged(frames, keyframes):
    """The dropped-frame prediction written out with the oracle's warp, both rules: each pixel
    from the better of the two neighbouring keyframes that see it, or from the nearer in time
    that sees it; a pixel neither sees from the nearer keyframe as it is. Returns the pooled
    PSNR and the L1 of each rule."""
    grays = [oracle.gray(f.rgb) for f in frames]
    sq = {"best": 0.0, "nearer": 0.0}
    ab = {"best": 0.0, "nearer": 0.0}
    pixels = 0
    for i, frame in enumerate(frames):
        if i in keyframes:
            continue
        before = [k for k in keyframes if k < i]
        after = [k for k in keyframes if k > i]
        sources = ([before[-1]] if before else []) + ([after[0]] if after else [])
        nearest = min(sources, key=lambda k: (abs(k - i), k))
        errors = {}
        for k in sources:
            warped, mask = oracle.warp_frame(frames[k], frame)
            errors[k] = np.where(mask, np.abs(warped - grays[i]), np.nan)
        fill = np.abs(grays[nearest] - grays[i])
        stack = np.stack(list(errors.values()))
        seen = ~np.isnan(stack)
        best = np.where(seen.any(0), np.nanmin(np.where(seen, stack, np.inf), axis=0), fill)
        other = [errors[k] for k in sources if k != nearest]
        nearer = errors[nearest]
        if other:
            nearer = np.where(np.isnan(nearer), other[0], nearer)
        nearer = np.where(np.isnan(nearer), fill, nearer)
        for rule, err in (("best", best), ("nearer", nearer)):
            sq[rule] += float(np.sum(err**2))
            ab[rule] += float(np.sum(err))
        pixels += best.size
    psnr = {rule: 10 * math.log10(pixels / sq[rule]) for rule in sq}
    return psnr, {rule: ab[rule] / pixels for rule in ab}


@pytest.mark.parametrize("keyframes", [[0, 5, 11], [0, 1, 9], [3]])
def test_the_judge_takes_each_pixel_from_the_better_keyframe_and_the_nearer_column_in_time(
    walking, keyframes
):
    frames = walking[0][:12]
    psnr, l1 = _judged(frames, keyframes)
    # the per-pixel judge (no changed region: test_changed_region.py has the judge with one)
    m = prediction_errors(frames, keyframes, regions=ChangedRegions(frames, 64, math.inf))
    assert m["pooled_psnr"] == pytest.approx(psnr["best"], abs=2e-4)
    assert m["dropped_l1_full"] == pytest.approx(l1["best"], rel=1e-4)
    assert m["pooled_psnr_nearer"] == pytest.approx(psnr["nearer"], abs=2e-4)
    assert m["dropped_l1_full_nearer"] == pytest.approx(l1["nearer"], rel=1e-4)
    if len(keyframes) > 1:  # two keyframes around a frame: the better one is strictly better
        assert m["pooled_psnr"] > m["pooled_psnr_nearer"] + 0.01
    else:  # one keyframe: the rules agree
        assert m["pooled_psnr"] == m["pooled_psnr_nearer"]


def test_keyframes_per_phase_count_against_the_phase_s_frames():
    from akfs_log.evaluation.metrics import keyframe_phases

    phases = ["static"] * 4 + ["fast"] * 3 + ["static"] * 2
    assert keyframe_phases(phases, [0, 4, 6]) == "static 1/6, fast 2/3"
    assert keyframe_phases(None, [0]) == ""


def test_dynamic_coverage_counts_frames_with_a_dynamic_keyframe_nearby():
    frames = [plane_frame(i) for i in range(10)]  # 0.1 s apart
    dynamic = [False, False, True, True, True, True, False, False, True, False]
    assert dynamic_coverage(frames, [0, 3], dynamic) == pytest.approx(4 / 5)  # 2..5 near 3; 8 not
    assert math.isnan(dynamic_coverage(frames, [0], None))


@pytest.mark.parametrize("scene", ["walking", "elevator"])
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_budget_matching_lands_within_tolerance(scene, strategy):
    frames = [r.frame for r in render_frames(scene, frames=80, size=(64, 48), seed=2)]
    target = 8
    calibrated = calibrate(strategy, frames, target)
    tolerance = max(1, int(0.01 * len(frames)))
    gap = abs(calibrated.result.keyframes - target)
    if strategy in ("uniform", "optimal"):  # a fractional step; the programme: exactly
        assert gap == 0, calibrated.params
    elif strategy in ("interval", "pose", "fixed-threshold"):
        assert gap <= tolerance, calibrated.params
    elif strategy == "overlap":  # keyframe choices cascade: the count is not monotone in tau
        grid = [
            make_selector("overlap", tau=t).run(frames).keyframes for t in np.linspace(0.5, 1.0, 51)
        ]
        assert gap <= max(min(abs(k - target) for k in grid), tolerance) + 1, calibrated.params
    else:
        # the paper's threshold rides along with the error, so theta0 cannot reach every budget:
        # the calibration must then find (about) the closest any theta0 on a fine grid reaches
        grid = [
            make_selector(strategy, theta0=t).run(frames).keyframes
            for t in np.linspace(0.0, 0.3, 31)
        ]
        best = min(abs(k - target) for k in grid)
        assert gap <= max(best, tolerance) + 1, (calibrated.params, grid)


@pytest.mark.parametrize(
    "name, config",
    [("photo-only", {"alpha": 1.0, "beta": 0.0}), ("ssim-only", {"alpha": 0.0, "beta": 1.0})],
)
def test_ablations_equal_the_core_with_their_weights(walking, name, config):
    frames, _ = walking
    got = make_selector(name).run(frames).decisions
    want = AdaptiveSelector(SelectorConfig(**config)).run(frames).decisions
    assert [d.is_keyframe for d in got] == [d.is_keyframe for d in want]
    assert [d.error for d in got] == [d.error for d in want]


def test_the_paper_s_family_searches_theta0_in_0_1_each_with_its_selector_and_settings():
    """The paper's rule, its guarded variant and its ablations: a budget sets theta0 (fewer
    keyframes as it grows), searched in [0, 1]; the ablations fix their weights and are left out
    of eval's default list."""
    paper = {name: s for name, s in STRATEGIES.items() if s.adaptive}
    assert {name: s.factory for name, s in paper.items()} == {
        "adaptive": "selector:AdaptiveSelector",
        "adaptive+": "strategies:AdaptivePlusSelector",
        "photo-only": "selector:AdaptiveSelector",
        "ssim-only": "selector:AdaptiveSelector",
        "no-warp": "strategies:NoWarpSelector",
        "fixed-threshold": "strategies:FixedThresholdSelector",
    }
    assert all(s.name == name and s.help for name, s in paper.items())
    assert {(s.main, s.increasing, s.search, s.offline) for s in paper.values()} == {
        ("theta0", False, (0.0, 1.0), False)
    }
    assert [name for name, s in paper.items() if s.compared] == ["adaptive", "adaptive+"]
    assert paper["photo-only"].config == {"alpha": 1.0, "beta": 0.0}
    assert paper["ssim-only"].config == {"alpha": 0.0, "beta": 1.0}
    assert paper["adaptive+"].params == {
        "min_overlap": 0.5,
        "max_gap_s": 3.0,
        "max_gap_frames": None,
    }
    assert paper["adaptive"].params == paper["adaptive"].config == {}


def test_no_warp_equals_the_core_on_frames_whose_poses_are_all_the_same(walking):
    frames, _ = walking
    still = [dataclasses.replace(f, pose=frames[0].pose) for f in frames]
    got = make_selector("no-warp").run(frames).decisions
    want = AdaptiveSelector().run(still).decisions
    assert [d.is_keyframe for d in got] == [d.is_keyframe for d in want]
    np.testing.assert_allclose([d.error for d in got], [d.error for d in want], atol=1e-12)


def test_fixed_threshold_selects_exactly_where_the_error_exceeds_theta0(walking):
    frames, _ = walking
    decisions = make_selector("fixed-threshold", theta0=0.08).run(frames).decisions
    assert all(d.threshold == 0.08 for d in decisions[1:])
    assert all(d.is_keyframe == (d.error > 0.08) for d in decisions[1:])
    # no window, no refractory level: the decision's other figures say so
    assert all(d.adaptive_threshold == 0.08 and d.refractory == 0.0 for d in decisions[1:])
    assert all(math.isnan(d.window_mean) and math.isnan(d.window_std) for d in decisions[1:])
    from akfs_log.selection.strategies import _FixedThreshold

    rule = _FixedThreshold(0.08)
    assert [rule.step(e)[0] for e in (0.08, 0.0800001, 0.0)] == [False, True, False]
    assert rule.step(0.0, force=True)[0]


def test_adaptive_plus_guards():
    frames = [r.frame for r in render_frames("fast-rotation", frames=90, size=(64, 48))]
    plain = make_selector("adaptive").run(frames)
    plus = make_selector("adaptive+", min_overlap=0.5).run(frames)
    from akfs_log.selection.strategies import covisible_base

    for d in plus.decisions[1:]:
        overlap = d.mask_ratio / covisible_base(frames[d.reference_keyframe_index].depth)
        assert overlap >= 0.5 or d.is_keyframe
    assert any(d.reason.startswith("low-overlap") for d in plus.decisions)
    assert plus.keyframes >= plain.keyframes
    gaps = make_selector("adaptive+", min_overlap=0.0, max_gap_frames=10).run(frames)
    kf = gaps.keyframe_indices
    assert max(b - a for a, b in itertools.pairwise(kf)) <= 10


def test_eval_end_to_end_on_two_short_scenes(tmp_path):
    inputs = []
    for scene in ("walking", "slow-pan"):
        folder = tmp_path / scene
        assert (
            CliRunner()
            .invoke(
                main,
                [
                    "synth",
                    str(folder),
                    "--scene",
                    scene,
                    "--frames",
                    "30",
                    "--size",
                    "64x48",
                    "--quiet",
                ],
            )
            .exit_code
            == 0
        )
        inputs.append(str(folder))
    out = tmp_path / "results"
    result = CliRunner().invoke(
        main,
        [
            "eval",
            *inputs,
            "--strategies",
            "adaptive,uniform,overlap",
            "--target-kfcr",
            "80",
            "--out",
            str(out),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "…" not in result.output  # not a terminal: plain text, no name cut at 80 columns
    assert "adaptive" in result.output.split() and "overlap" in result.output.split()
    import csv
    import json

    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert list(rows[0]) == list(COLUMNS)
    assert {r["strategy"] for r in rows} == {"adaptive", "uniform", "overlap"}
    assert {r["budget"] for r in rows} == {"KFCR 80"}
    for r in rows:  # 30 frames at KFCR 80: 6 keyframes; uniform meets it exactly
        assert r["target"] == "6"
        assert (r["reachable"] == "True") == (abs(int(r["keyframes"]) - 6) <= 1)
        if r["strategy"] == "uniform":
            assert r["keyframes"] == "6"
    assert len(json.loads((out / "results.json").read_text())) == 6
    for png in ("rd_pooled_psnr.png", "rd_uncovered.png", "trace_walking.png"):
        assert (out / png).stat().st_size > 1000
    report = (out / "RESULTS.md").read_text()
    assert "## walking" in report and "rd_pooled_psnr.png" in report
    assert "## Wins against `uniform`" in report
    # the commentary: a link that works from wherever the report lies (it was "EVALUATION.md",
    # broken outside docs/) where akfs-log runs from a checkout; from a wheel, where to find it

    import akfs_log.evaluation.report as module

    docs = Path(module.__file__).resolve().parents[2] / "docs" / "EVALUATION.md"
    if docs.is_file():
        link = re.search(r"\[EVALUATION\.md\]\(([^)]+)\)", report).group(1)
        assert (out / link).resolve() == docs
    else:
        assert "Commentary: docs/EVALUATION.md in the akfs-log repository." in report


def _open3d_or_skip():
    from akfs_log.evaluation.tsdf import open3d

    if open3d() is None:
        if os.environ.get("AKFS_REQUIRE_OPEN3D"):
            pytest.fail("open3d is required here (AKFS_REQUIRE_OPEN3D) but cannot be imported")
        from akfs_log.evaluation.tsdf import missing

        try:
            import open3d
        except ImportError as exc:
            pytest.skip(f"TSDF metric: {missing(exc)}")


def test_eval_says_which_system_library_open3d_misses(tmp_path):
    """Open3D's wheel loads libusb-1.0 at import; without it, eval leaves the TSDF metric out and
    says the library and the system package, not to install the extra that is installed. The
    stand-in open3d raises what the wheel raised on this machine with libusb-1.0.so.0 moved
    away (the ImportError of its native module's dlopen)."""
    import subprocess
    import sys

    from akfs_log.samples import sample_path

    fake = tmp_path / "site" / "open3d"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        "raise ImportError('libusb-1.0.so.0: cannot open shared object file: "
        "No such file or directory')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    out = str(tmp_path / "r")
    command = [sys.executable, "-m", "akfs_log", "eval", str(sample_path()), "--strategies",
               "uniform", "--target-kfcr", "90", "--out", out, "--quiet"]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr
    warned = [ln for ln in result.stderr.splitlines() if ln.startswith("warning:")]
    assert warned == [
        "warning: TSDF metrics left out: open3d is installed but the system library "
        "libusb-1.0.so.0 is missing: install the system package libusb-1.0-0 "
        "(apt-get install libusb-1.0-0)"
    ], result.stderr
    assert "pip install" not in result.stderr
    # a log has no masks of what moves: said once the figures are written, not as a warning
    assert result.stderr.count("note: dynamic_coverage, dynamic_gap and dynamic_psnr need a "
                                "synthetic scene") == 1  # fmt: skip


def test_tsdf_of_every_frame_matches_the_truth_better_than_of_one(walking):
    _open3d_or_skip()
    from akfs_log.evaluation.tsdf import Reference, fuse, surface_metrics

    rendered = list(render_frames("walking", frames=20, size=(128, 96), seed=1))
    truth = Reference(truth_points(rendered))
    frames = [r.frame for r in rendered]
    all_frames = surface_metrics(fuse(frames), truth)
    one = surface_metrics(fuse(frames[:1]), truth)
    assert 0 < one["recall"] < all_frames["recall"] <= 1
    assert all_frames["fscore"] > one["fscore"] > 0
    assert surface_metrics(truth.points, truth)["fscore"] == 1.0  # the truth against itself
    shifted = surface_metrics(truth.points + 0.05, truth)  # 5 cm off every axis-aligned plane
    assert shifted["precision"] < 0.2 and shifted["accuracy"] > 0.02


def test_the_mini_suite_compares_at_exactly_equal_budgets(tmp_path):
    """What CI runs of the suite: two scenes, two budgets, the default against uniform."""
    _open3d_or_skip()
    out = tmp_path / "suite"
    args = ["eval", "--suite", "synthetic", "--scenes", "stop-and-go,blur-turns", "--kfcr",
            "90,95", "--strategies", "optimal,uniform", "--suite-frames", "40", "--out",
            str(out), "--quiet"]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    import json

    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 2 * 2 * 2
    for r in rows:
        assert r["keyframes"] == r["target"] == {"KFCR 90": 4, "KFCR 95": 2}[r["budget"]]
        assert 0 <= r["tsdf_fscore"] <= 1 and r["tsdf_chamfer"] > 0
        assert r["pooled_psnr"] > 10
    report = (out / "RESULTS.md").read_text()
    assert "| TSDF F-score at 2 cm | KFCR 90 | " in report
    assert "Where `optimal` (the default) does not beat `uniform`" in report
    assert (out / "rd_tsdf_fscore.png").stat().st_size > 1000


def test_open3d_beside_numba_prints_no_threading_warning():
    """Open3D loads a TBB older than numba's TBB layer accepts; numba tried it first and printed
    a NumbaWarning in every eval run. OpenMP comes first now (akfs_log.jit)."""
    _open3d_or_skip()
    import subprocess
    import sys

    code = (
        "import open3d, numpy as np\n"
        "from akfs_log.selection.metrics import to_gray\n"
        "to_gray(np.zeros((480, 640, 3), np.uint8))  # a parallel kernel: the layer starts\n"
        "import numba\n"
        "print(numba.threading_layer())\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING")}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "Warning" not in result.stderr, result.stderr
    assert result.stdout.split() in (["omp"], ["workqueue"])  # workqueue: no libgomp there


def test_beats_is_better_by_more_than_a_tie_in_the_metric_s_direction():
    from akfs_log.evaluation.report import TIE, beats

    assert beats(30.0, 29.0, high=True) and not beats(29.0, 30.0, high=True)  # PSNR: higher
    assert beats(0.01, 0.02, high=False) and not beats(0.02, 0.01, high=False)  # L1: lower
    assert not beats(1.0 + TIE / 2, 1.0, high=True) and not beats(1.0, 1.0 + TIE / 2, high=False)
    assert beats(1.0 + 2 * TIE, 1.0, high=True) and beats(1.0, 1.0 + 2 * TIE, high=False)
    assert not beats(TIE, 0.0, high=True) and not beats(0.0, TIE, high=False)  # TIE itself ties


def test_the_win_counts_readme_quotes_are_those_of_the_committed_suite_run():
    """README: at KFCR 90 and 95 optimal beats uniform on pooled PSNR in 20 of the 20 (sequence,
    budget) pairs and on the TSDF F-score in 10, counted by ``wins`` from the suite's committed
    results (docs/results/results.json, written by eval)."""
    import json

    from akfs_log.evaluation.report import HEADLINE, wins

    root = Path(__file__).resolve().parents[1]
    rows = json.loads((root / "docs" / "results" / "results.json").read_text())
    counted = {}
    for metric in ("pooled_psnr", "tsdf_fscore"):
        got = wins(rows, metric, HEADLINE[metric][1])
        won = [got[(budget, "optimal")] for budget in ("KFCR 90", "KFCR 95")]
        counted[metric] = (sum(w for w, _ in won), sum(n for _, n in won))
    assert counted == {"pooled_psnr": (20, 20), "tsdf_fscore": (10, 20)}
    readme = (root / "README.md").read_text()
    said = re.search(r"PSNR in (\d+) of the (\d+) .*?\((\d+) wins of (\d+)\)", readme, re.S)
    assert said is not None
    assert said.groups() == ("20", "20", "10", "20")


def test_results_md_lists_every_loss_the_committed_rows_give():
    """RESULTS.md's "does not beat uniform" list is what ``_losses`` makes of the committed rows,
    line for line: each (sequence, budget, metric) where the default is not better, or
    unreachable."""
    import json

    from akfs_log.evaluation.report import _losses

    root = Path(__file__).resolve().parents[1]
    rows = json.loads((root / "docs" / "results" / "results.json").read_text())
    got = _losses(rows, "optimal")
    text = (root / "docs" / "RESULTS.md").read_text().splitlines()
    start = text.index("Where `optimal` (the default) does not beat `uniform`:")
    assert got == text[start : start + len(got)] and text[start + len(got) - 1] == ""
    assert len(got) > 40 and "- corridor, KFCR 80, pooled dropped-frame PSNR (dB): " in (
        "\n".join(got)
    )
    from akfs_log.evaluation.report import HEADLINE

    def scored(strategy, better):  # better (or worse) than the other on every headline metric
        figures = {m: float(better == high) for m, (_, high) in HEADLINE.items()}
        return row(strategy, figures, keyframes=3)

    assert _losses([scored("optimal", True), scored("uniform", False)], "optimal")[2:] == [
        "- nowhere",
        "",
    ]
    lost = _losses([scored("optimal", False), scored("uniform", True)], "optimal")
    assert len(lost) == 2 + len(HEADLINE) + 1


@pytest.mark.parametrize(
    ("n", "target"), [(10, 3), (100, 7), (45, 4), (31, 30), (50, 5), (10, 1), (4, 9)]
)
def test_uniform_meets_a_budget_at_exactly_the_frames_its_step_names(n, target):
    """The baseline every budget is judged against: ``target`` keyframes over ``n`` frames, the
    m-th at the first frame at or after ``m n / target`` (a fractional step where it must be)."""
    from helpers import make_frame

    rgb, depth = np.full((4, 4, 3), 128, np.uint8), np.ones((4, 4))
    frames = [make_frame(i, rgb, depth, np.eye(4)) for i in range(n)]
    calibrated = calibrate("uniform", frames, target)
    expected = [math.ceil(m * n / target - 1e-9) for m in range(target)]
    if target > n:  # a budget of more than the frames: every frame
        expected = list(range(n))
    assert calibrated.result.keyframe_indices == expected
    step = calibrated.params["n"]
    assert step == pytest.approx(max(1, n / target), rel=1e-15)
    assert type(step) is (int if step == int(step) else float)  # "n": 5 in the tables, not 5.0
    assert calibrated.runs == 1


def test_the_budget_tolerance_is_one_percent_of_the_frames_at_least_one():
    from akfs_log.selection.budget import tolerance

    assert [tolerance(n) for n in (1, 99, 100, 199, 250, 1000)] == [1, 1, 1, 1, 2, 10]


def test_an_offline_budget_uses_the_given_config_and_band_and_keeps_one_table_per_params(
    walking40,
):
    """``calibrate`` of an offline strategy: the selector's config as given (not the default),
    the band of the budget (5x the mean gap, not max_gap_frames), and a table kept per set of
    parameters (other than the price) for the next budget, never another's."""
    from akfs_log.selection.budget import calibrate
    from akfs_log.selection.registry import make_selector

    frames = walking40
    config = SelectorConfig(alpha=0.2, beta=0.8)
    tables: dict = {}
    got = calibrate("optimal", frames, 2, config, tables=tables)
    direct = make_selector("optimal", config)
    direct.analyse(frames, 2, len(frames))
    expected = direct.run(frames)
    assert got.result.keyframe_indices == expected.keyframe_indices
    assert [d.error for d in got.result.decisions] == [d.error for d in expected.decisions]
    default = calibrate("optimal", frames, 2).result
    assert [d.error for d in default.decisions] != [d.error for d in expected.decisions]
    (table,) = tables.values()
    assert table is not None and table.gap == math.ceil(5 * 40 / 2) == 100  # not 30
    assert (table.free, table.grid) == (math.ceil(1.25 * 40 / 2), math.ceil(0.25 * 40 / 2))
    narrow = calibrate("optimal", frames, 2, config, params={"width": 32}, tables=tables)
    alone = calibrate("optimal", frames, 2, config, params={"width": 32})
    assert len(tables) == 2
    assert [d.error for d in narrow.result.decisions] == [d.error for d in alone.result.decisions]
    assert [d.error for d in narrow.result.decisions] != [d.error for d in got.result.decisions]


def test_an_offline_budget_says_its_price_and_time_and_reuses_only_its_own_frames_analysis(
    walking40,
):
    """What ``calibrate`` of an offline strategy reports (the plan's price, one run, the time it
    took, no debug images) and which analysis it reuses: the one of the same frames at any
    price, never another log's."""
    import time

    from akfs_log.selection.budget import calibrate

    frames = walking40
    other = [r.frame for r in render_frames("fast-rotation", frames=40, size=(64, 48), seed=3)]
    tables: dict = {}
    start = time.perf_counter()
    first = calibrate("optimal", frames, 3, tables=tables)
    took = time.perf_counter() - start
    direct = make_selector("optimal")
    assert first.params == {"price": direct.analyse(frames, 3, len(frames)).price}
    assert first.runs == 1 and 0 < first.seconds <= took and first.keyframes == 3
    assert all(d.debug is None for d in first.result.decisions)
    ((key, table),) = tables.items()
    again = calibrate("optimal", frames, 3, params={"price": 0.5}, tables=tables)
    assert list(tables) == [key] and tables[key] is table  # reused: the price is not the table's
    assert again.result.keyframe_indices == first.result.keyframe_indices
    more = calibrate("optimal", frames, 5, tables=tables)  # its grid (2) is not on 3's (4)
    assert list(tables) == [key] and tables[key] is not table
    assert more.result.keyframe_indices == calibrate("optimal", frames, 5).result.keyframe_indices
    theirs = calibrate("optimal", other, 3, tables=tables)
    assert len(tables) == 2
    assert [d.error for d in theirs.result.decisions] == [
        d.error for d in calibrate("optimal", other, 3).result.decisions
    ]
    free = calibrate("optimal", frames, None)
    assert free.params == {} and free.runs == 1


def test_losses_skip_what_cannot_be_compared_and_say_what_was_unreachable():
    from akfs_log.evaluation.report import HEADLINE, _losses

    def every(strategy, value, reachable=True):  # the same value on every headline metric
        return row(strategy, dict.fromkeys(HEADLINE, value), reachable=reachable, keyframes=3)

    assert _losses([every("optimal", math.nan), every("uniform", 1.0)], "optimal")[2:] == [
        "- nowhere",
        "",
    ]
    lines = _losses([every("optimal", 1.0, reachable=False), every("uniform", 1.0)], "optimal")
    assert len(lines) == 2 + len(HEADLINE) + 1
    assert all(line.endswith(" (unreachable: 3 keyframes)") for line in lines[2:-1])


def test_the_tables_are_strict_json_and_the_csv_s_columns_in_a_new_nested_folder(tmp_path):
    """results.json is strict JSON (``jq`` and JavaScript refuse NaN): numpy scalars become
    numbers and a NaN or infinite figure null, nested params too; results.csv has exactly the
    columns of COLUMNS, extra fields left out."""
    import csv
    import json

    from akfs_log.evaluation.metrics import COLUMNS
    from akfs_log.evaluation.report import write_tables

    row = dict.fromkeys(COLUMNS, 1) | {"sequence": "s", "strategy": "optimal", "extra": "x"}
    row |= {"kfcr": np.float32(90.5), "keyframes": np.int64(7), "chamfer": math.inf}
    row |= {"dynamic_coverage": math.nan, "params": {"price": np.float64(0.25), "n": math.nan}}
    out = tmp_path / "new" / "results"
    write_tables([row], out)
    text = (out / "results.json").read_text()
    (got,) = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in results.json"))
    assert got["kfcr"] == 90.5 and got["keyframes"] == 7 and type(got["keyframes"]) is int
    assert got["chamfer"] is None and got["dynamic_coverage"] is None
    assert got["params"] == {"price": 0.25, "n": None} and got["extra"] == "x"
    assert text.startswith('[\n  {\n    "sequence": "s",') and text.endswith("}\n]\n")
    with open(out / "results.csv", newline="") as f:
        lines = f.read().split("\r\n")  # the csv module's line ends, untranslated
    assert lines[0].split(",") == list(COLUMNS) and len(lines) == 3 and lines[2] == ""
    (read,) = csv.DictReader(lines[:2])
    assert read["kfcr"] == "90.5" and read["strategy"] == "optimal"


def test_results_md_is_what_markdown_makes_of_the_committed_rows(monkeypatch):
    """docs/RESULTS.md, byte for byte, from docs/results/results.json (written by the same eval
    run): the win table, the losses, every sequence's tables, unreachable counts and the links.
    results.json has null where the run had NaN; the report shows both as a dash."""
    import json

    from akfs_log.evaluation import report as module
    from akfs_log.evaluation.report import markdown

    root = Path(__file__).resolve().parents[1]
    # as run from this checkout, where the commentary links docs/EVALUATION.md (installed
    # elsewhere, as in CI, it names the file instead)
    monkeypatch.setattr(module, "__file__", str(root / "akfs_log" / "evaluation" / "report.py"))
    rows = json.loads((root / "docs" / "results" / "results.json").read_text())
    rows = [{k: math.nan if v is None else v for k, v in r.items()} for r in rows]
    report = root / "docs" / "RESULTS.md"
    text = report.read_text()
    command = re.search(r"Generated by `([^`]+)` \(budgets: ([^)]+)\)", text)
    plots = [report.parent / p for p in re.findall(r"^!\[[^]]*\]\(([^)]+)\)$", text, re.M)]
    # the default against every n-th frame over the suite, 8 rate-distortion plots (the 3 of
    # what moves with a panel for each dynamic scene only) and the adaptive trace of each of the
    # 10 scenes
    assert len(plots) == 19 and all(p.is_file() for p in plots)
    assert any("(unreachable)" in line for line in text.splitlines())
    assert markdown(rows, plots, report, command[1], command[2], "optimal") == text


def test_the_report_of_a_partial_run_shows_what_it_has(monkeypatch, tmp_path):
    """A run without uniform has no win table, one without the default no loss list; a sequence
    missing a budget still shows the next; one strategy alone is a table of one row; outside a
    checkout the commentary says where EVALUATION.md is."""
    from akfs_log.evaluation import report as module

    def ones(seq, budget, strategy):  # 1.0 in every column, 3 keyframes of 30
        figures = dict.fromkeys(module.TABLE, 1.0)
        return row(strategy, figures, sequence=seq, budget=budget, target=3, frames=30)

    rows = [ones("b", "KFCR 80", "adaptive"), ones("b", "KFCR 90", "adaptive")]
    rows.append(ones("a", "KFCR 90", "adaptive"))
    monkeypatch.setattr(module, "__file__", str(tmp_path / "site" / "evaluation" / "report.py"))
    text = module.markdown(rows, [], tmp_path / "R.md", "cmd", "KFCR 80, 90 %", "optimal")
    assert "## Wins" not in text and "does not beat" not in text
    assert "Commentary: docs/EVALUATION.md in the akfs-log repository. Every" in text
    assert "## a\n\nKFCR 90 (3 keyframes of 30):\n\n| strategy |" in text
    assert text.count("(3 keyframes of 30):") == 3 and text.count("| adaptive | 1 |") == 3
    rows += [ones("b", "KFCR 80", "uniform"), ones("b", "KFCR 90", "uniform")]
    text = module.markdown(rows, [], tmp_path / "R.md", "cmd", "KFCR 80, 90 %", "optimal")
    assert "## Wins against `uniform`" in text and "does not beat" not in text
    assert "does not beat" in module.markdown(rows, [], tmp_path / "R.md", "c", "t", "adaptive")


def test_wins_count_only_pairs_both_reached_with_both_figures_finite():
    from akfs_log.evaluation.report import _fmt, wins

    def m(seq, strategy, value, reachable=True):  # one metric, "m"
        return row(strategy, {"m": value}, sequence=seq, reachable=reachable)

    rows = [m("s1", "uniform", 1.0), m("s1", "optimal", 2.0)]  # a win
    rows += [m("s2", "uniform", 1.0), m("s2", "optimal", math.nan)]  # not comparable
    rows += [m("s3", "uniform", math.inf), m("s3", "optimal", 0.5)]  # nor this
    rows += [m("s4", "uniform", 1.0, reachable=False), m("s4", "optimal", 3.0)]  # nor this
    rows += [m("s5", "uniform", 2.0), m("s5", "optimal", 1.0)]  # a loss
    rows += [m("s6", "optimal", 9.0)]  # no uniform to compare with
    assert wins(rows, "m", True) == {("b", "optimal"): (1, 2)}
    assert wins(rows, "m", False) == {("b", "optimal"): (1, 2)}
    assert [_fmt(v) for v in (math.inf, -math.inf, math.nan, 0.123456, 3, "x")] == [
        "inf", "-inf", "–", "0.1235", "3", "x"]  # fmt: skip


@pytest.mark.parametrize("target", [None, 4])
def test_an_online_budget_runs_the_given_config(walking40, target):
    """``calibrate`` of a threshold strategy runs the selector's config as given, with or without
    a budget to match (not the default config, whose keyframes differ here)."""
    import time

    frames = walking40
    config = SelectorConfig(alpha=0.0, beta=1.0)
    start = time.perf_counter()
    got = calibrate("adaptive", frames, target, config)
    took = time.perf_counter() - start
    assert got.strategy == "adaptive" and 0 < got.seconds <= took
    if target is None:  # the defaults, run once
        assert (got.runs, got.params) == (1, {})
    else:
        assert list(got.params) == ["theta0"] and 1 <= got.runs <= 16
    assert all(d.debug is None for d in got.result.decisions)  # none kept: no memory for them
    default = calibrate("adaptive", frames, target)
    params = dict(got.params)
    expected = make_selector("adaptive", config, **params).run(frames)
    assert [d.error for d in got.result.decisions] == [d.error for d in expected.decisions]
    assert [d.error for d in got.result.decisions] != [d.error for d in default.result.decisions]


def test_an_unreachable_budget_stops_after_sixteen_runs_at_the_closest_count():
    """A still camera gives adaptive 3 keyframes at most (first reached at theta0 = 2^-8),
    so 10 is out of reach: bisection gives up after its 16 runs (``max_runs``) and returns the
    closest count it saw, which the evaluation then marks unreachable."""
    frames = [r.frame for r in render_frames("static", frames=30, size=(64, 48), seed=2)]
    got = calibrate("adaptive", frames, 10)
    assert (got.runs, got.keyframes) == (16, 3) and got.params == {"theta0": 2.0**-8}
    assert calibrate("adaptive", frames, 10, max_runs=3).runs == 3


def test_bisection_halves_a_positive_range_in_log_space_and_one_from_zero_linearly():
    """The first value tried is the middle of the search range: the geometric mean where the
    range is positive (interval's dt: 1e-3 to 3600 s, so 1.9 s, not 1800 s), the plain mean
    where it starts at zero (theta0: 0 to 1)."""
    frames = [r.frame for r in render_frames("walking", frames=20, size=(64, 48), seed=2)]
    assert calibrate("interval", frames, 5, max_runs=1).params == {
        "dt": pytest.approx(math.sqrt(1e-3 * 3600.0), rel=1e-12)
    }
    assert calibrate("adaptive", frames, 5, max_runs=1).params == {"theta0": 0.5}


def test_bisection_stops_at_the_first_count_within_tolerance(monkeypatch):
    """Budget matching takes the first count within 1 % of the frames (at least one keyframe),
    a gap of exactly the tolerance included, and otherwise moves theta0 up for fewer keyframes."""
    from types import SimpleNamespace

    from akfs_log.selection import budget

    def fake(counts):
        tried = []

        def run(name, frames, config, params):
            tried.append(params["theta0"])
            return SimpleNamespace(keyframes=counts[len(tried) - 1]), 0.001

        return tried, run

    tried, run = fake([51])
    monkeypatch.setattr(budget, "_run", run)
    got = budget.calibrate("adaptive", [None] * 100, 50)  # tolerance 1: 51 will do
    assert (tried, got.runs, got.keyframes) == ([0.5], 1, 51)
    tried, run = fake([60, 40, 52, 49])
    monkeypatch.setattr(budget, "_run", run)
    got = budget.calibrate("adaptive", [None] * 100, 50)
    assert tried == [0.5, 0.75, 0.625, 0.6875] and (got.runs, got.keyframes) == (4, 49)


def test_the_suite_plot_shows_the_default_against_every_n_th_frame_where_both_ran(tmp_path):
    """One figure of the whole run (the README's): drawn where the default and uniform both have
    pooled PSNR at two budgets or more on every sequence, left out otherwise."""
    from akfs_log.evaluation.plots import plot

    def figures(strategy, seq, budget, kfcr, psnr):
        return row(strategy, {"pooled_psnr": psnr}, sequence=seq, budget=budget, kfcr=kfcr)

    rows = [figures(s, q, f"KFCR {k}", k, 30.0 - k / 10 + (s == "optimal") + i)
            for s in ("optimal", "uniform") for i, q in enumerate("ab")
            for k in (80, 90)]  # fmt: skip
    made = {p.name for p in plot(rows, {}, tmp_path)}
    assert "suite_pooled_psnr.png" in made and (tmp_path / "suite_pooled_psnr.png").stat().st_size
    alone = tmp_path / "alone"
    alone.mkdir()
    made = {p.name for p in plot([r for r in rows if r["strategy"] == "optimal"], {}, alone)}
    assert "suite_pooled_psnr.png" not in made and "rd_pooled_psnr.png" in made
