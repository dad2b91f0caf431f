"""RGB-D odometry for logs without poses (converters/geometry/odometry.py, Open3D's multi-scale
tensor odometry): the estimated trajectory of a rendered scene against the renderer's truth, by the
relative pose error over one second (Sturm et al.'s RPE, as the TUM benchmark scores it)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from helpers import rpe

from akfs_log.evaluation.metrics import SUITE_SIZE
from akfs_log.synthetic import render_frames


def _odometry_or_skip():
    from akfs_log import optional

    o3d, why = optional.open3d("odometry")
    if o3d is None:
        if os.environ.get("AKFS_REQUIRE_OPEN3D"):
            pytest.fail(f"open3d is required here (AKFS_REQUIRE_OPEN3D): {why}")
        pytest.skip(f"RGB-D odometry: {why}")


def test_a_panning_camera_is_tracked_within_2_cm_and_1_degree_over_a_second():
    _odometry_or_skip()
    from akfs_log.converters.geometry.odometry import with_estimated_poses

    frames = [r.frame for r in render_frames("slow-pan", frames=60, size=SUITE_SIZE)]  # 2 s
    placeholders = [type(f)(f.index, f.timestamp_ns, f.rgb, f.depth, np.eye(4), f.camera)
                    for f in frames]  # fmt: skip
    estimated = [f.pose for f in with_estimated_poses(iter(placeholders), ("slow-pan", 60))]
    truth = [np.linalg.inv(frames[0].pose) @ f.pose for f in frames]  # from the first camera
    moved, turned = rpe(estimated, truth, 30)  # 30 frames: 1 s
    assert moved <= 0.02 and turned <= 1.0, (moved, turned)
    # the camera does turn: a still estimate would fail
    still = rpe([np.eye(4)] * len(frames), truth, 30)
    assert still[1] > 3.0, still
    # a second pass over the same stream gets the same poses
    again = [f.pose for f in with_estimated_poses(iter(placeholders), ("slow-pan", 60))]
    assert all(np.array_equal(a, b) for a, b in zip(estimated, again, strict=True))


def test_a_tum_folder_without_groundtruth_is_processed_with_estimated_poses(tmp_path):
    """A handheld capture: colour and depth, no poses. inspect, process and export run on the
    estimated poses and say so, and a second process estimates the very same poses (Open3D on
    one thread: its parallel sums differed in their last bits, 17 cm apart after 120 frames).
    How well: the sample (160x120, a person walking past a slowly moving camera) is tracked at
    4.2 cm and 0.95 degrees a second, about what standing still would score (4.2 cm, 0.97
    degrees): docs/EVALUATION.md, "Estimated poses", has the suite's figures."""
    import shutil
    import subprocess
    import sys

    from click.testing import CliRunner

    from akfs_log.cli import main
    from akfs_log.converters import open_source
    from akfs_log.samples import sample_path

    _odometry_or_skip()
    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    (seq / "groundtruth.txt").unlink()
    info = CliRunner().invoke(main, ["inspect", str(seq)])
    assert info.exit_code == 0 and "estimated by RGB-D odometry" in info.output, info.output
    estimated = np.array([f.pose for f in open_source(seq)])
    code = (
        "import sys, numpy as np\nfrom akfs_log.converters import open_source\n"
        "np.save(sys.argv[2], np.array([f.pose for f in open_source(sys.argv[1])]))"
    )
    subprocess.run([sys.executable, "-c", code, str(seq), str(tmp_path / "p.npy")], check=True)
    np.testing.assert_array_equal(np.load(tmp_path / "p.npy"), estimated)
    assert np.abs(estimated[-1] - np.eye(4)).max() > 1e-3  # it did move them
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(main, ["process", str(seq), str(out), "--keyframes", "8"])
    assert result.exit_code == 0 and "estimated by RGB-D odometry" in result.output, result.output
    exported = CliRunner().invoke(main, ["export", str(out), str(tmp_path / "tum"), "--quiet"])
    assert exported.exit_code == 0, exported.output
    assert len((tmp_path / "tum" / "groundtruth.txt").read_text().splitlines()) == 3 + 8


def _slow_pyrdown_depth(depth, diff):
    """Open3D's PyrDownDepth kernel (ImageImpl.h), pixel by pixel: the oracle of the NumPy one."""
    taps = np.array([0.375, 0.25, 0.0625], np.float32)
    rows, cols = depth.shape
    out = np.empty((rows // 2, cols // 2), np.float32)
    for y in range(rows // 2):
        for x in range(cols // 2):
            centre = depth[2 * y, 2 * x]
            v_sum, w_sum = np.float32(0), np.float32(0)
            for yk in range(max(0, 2 * y - 2), min(rows - 1, 2 * y + 2) + 1):
                for xk in range(max(0, 2 * x - 2), min(cols - 1, 2 * x + 2) + 1):
                    v = depth[yk, xk]
                    if abs(v - centre) < np.float32(diff):  # False for NaN on either side
                        w = taps[abs(xk - 2 * x)] * taps[abs(yk - 2 * y)]
                        v_sum = np.float32(v_sum + w * v)
                        w_sum = np.float32(w_sum + w)
            out[y, x] = np.nan if w_sum == 0 else v_sum / w_sum
    return out


def test_the_depth_pyramid_is_open3d_s_pyrdown_depth_to_the_bit():
    from akfs_log.converters.geometry.rgbd_align import pyrdown_depth

    rng = np.random.default_rng(3)
    frame = next(iter(render_frames("walking", frames=1, size=(64, 48)))).frame
    depth = frame.depth.astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = np.nan  # holes, as the clipped depth has
    depth[:, 20:23] += 0.5  # an edge within the window: the neighbours past diff are left out
    for shape in ((48, 64), (47, 63)):  # odd sizes drop the last row and column
        d = depth[: shape[0], : shape[1]]
        np.testing.assert_array_equal(pyrdown_depth(d, 0.14), _slow_pyrdown_depth(d, 0.14))


def _pair(size):
    """The odometry of a slow pan and two of its frames at its tracking scale, as (source,
    target): each (colour, metres)."""
    from akfs_log.converters.geometry.odometry import Odometry

    frames = [r.frame for r in render_frames("slow-pan", frames=4, size=size)]
    odometry = Odometry(frames[0].camera)
    return odometry, tuple(odometry._scaled(f.rgb, f.depth) for f in (frames[3], frames[0]))


def _aligned(odometry, pair, criteria):
    """rgbd_align's ``(T_target_source, fitness)`` of ``pair`` from the identity."""
    from akfs_log.converters.geometry import rgbd_align
    from akfs_log.converters.geometry.odometry import DEPTH_MAX

    o3d, n = odometry.o3d, len(criteria)
    levels = [rgbd_align.pyramid(o3d, c, m, odometry.K, n, DEPTH_MAX, odometry.params)
              for c, m in pair]  # fmt: skip
    return rgbd_align.align(o3d, *levels, np.eye(4), criteria, odometry.params)


@pytest.mark.parametrize("size", [(160, 120), (640, 480)])  # two pyramid levels; three
def test_the_alignment_is_open3d_s_multi_scale_hybrid_odometry(size):
    """rgbd_align drives Open3D's levels itself (Open3D's own pyramid blur gives another result
    by where malloc put the image). On one level (no pyramid) it is rgbd_odometry_multi_scale
    to the bit, early exits and all; one iteration a level, within the blur's last bits; at the
    tracker's iterations, within 0.2 mm: an iteration that moves a pixel across the depth
    outlier bound changes the next one's inliers, so those last bits grow (both are runs of
    Open3D's solver, from pyramids an ulp apart). The intensity pyramid is within an ulp."""
    _odometry_or_skip()
    from akfs_log.converters.geometry import rgbd_align
    from akfs_log.converters.geometry.odometry import DEPTH_MAX

    odometry, pair = _pair(size)
    o3d = odometry.o3d
    assert len(odometry.criteria) == (2 if size[0] == 160 else 3)
    image, solver = o3d.t.geometry, o3d.t.pipelines.odometry
    rgbd = [image.RGBDImage(image.Image(c), image.Image(m)) for c, m in pair]
    K = o3d.core.Tensor(odometry.K)
    one = [solver.OdometryConvergenceCriteria(1)] * len(odometry.criteria)
    o3d.utility.set_max_threads(1)
    try:
        for criteria, atol in (
            ([solver.OdometryConvergenceCriteria(20)], 1e-15),
            (one, 1e-7),
            (odometry.criteria, 2e-4),
        ):
            theirs = solver.rgbd_odometry_multi_scale(
                *rgbd, K, o3d.core.Tensor(np.eye(4)), 1.0, DEPTH_MAX, criteria,
                solver.Method.Hybrid, odometry.params,
            )  # fmt: skip
            T, fitness = _aligned(odometry, pair, criteria)
            assert np.abs(T - np.eye(4)).max() > 1e-3  # the camera did pan
            np.testing.assert_allclose(T, theirs.transformation.numpy(), rtol=0, atol=atol)
            assert abs(fitness - theirs.fitness) <= (0 if atol < 1e-6 else 1e-3)
    finally:
        o3d.utility.set_max_threads(0)
    gray = image.Image(pair[1][0]).rgb_to_gray()
    mine = rgbd_align.pyrdown_intensity(o3d, gray.as_tensor().numpy()[..., 0]).as_tensor()
    np.testing.assert_allclose(mine.numpy(), gray.pyrdown().as_tensor().numpy(), atol=2.4e-7)


def test_the_alignment_repeats_itself_wherever_malloc_puts_the_images():
    """Open3D 0.20's PyrDown (IPP's Gaussian) gave two results by the output's address mod 32;
    the alignment here, with the heap stirred between calls, gives one."""
    _odometry_or_skip()
    odometry, pair = _pair((160, 120))
    rng = np.random.default_rng(0)
    results, stir = set(), []
    odometry.o3d.utility.set_max_threads(1)
    try:
        for _ in range(12):
            stir.append(np.empty(int(rng.integers(1, 40000)), np.uint8))
            T, _ = _aligned(odometry, pair, odometry.criteria)
            results.add(T.tobytes())
    finally:
        odometry.o3d.utility.set_max_threads(0)
    assert len(results) == 1


def _motion(metres_x: float, degrees_y: float) -> np.ndarray:
    """A camera motion T_previous_current: a turn about its y axis, then a step along x."""
    a = np.radians(degrees_y)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[0, 3] = metres_x
    return T


def _scripted(monkeypatch, trajectory, fitness=0.9):
    """An Odometry whose alignment answers with ``trajectory``'s true motion (so its own rules
    alone decide the guess and the references); returns it and the calls it got: (frame,
    reference frame number, guess)."""
    from akfs_log.converters.geometry import odometry

    calls = []
    frame = {"k": 0}

    def align(self, color, metres, target, guess):
        k = frame["k"]
        calls.append((k, target.number, guess.copy()))
        return np.linalg.inv(target.pose) @ trajectory[k], fitness

    monkeypatch.setattr(odometry.Odometry, "_align", align)
    (f0,) = render_frames("static", frames=1, size=(64, 48), seed=0)
    tracker = odometry.Odometry(f0.frame.camera, width=64)

    def add(k):
        frame["k"] = k
        return tracker.add(f0.frame.rgb, f0.frame.depth)

    return add, calls


def test_the_guess_continues_the_last_motion_forward(monkeypatch):
    """Pinned: an audit's reversed constant-velocity prediction (P_prev V^-1) moved the poses by
    up to 1.1 cm over 40 frames, within every tolerance. On a camera moving at one constant
    velocity V (2 cm and 1 degree a frame) the guess for frame k is exactly V^k, against the
    reference (frame 0 here, before any renewal), from frame 2 on (frame 1: no motion yet)."""
    _odometry_or_skip()
    V = _motion(0.02, 1.0)
    trajectory = [np.linalg.matrix_power(V, k) for k in range(5)]
    add, calls = _scripted(monkeypatch, trajectory)
    for k in range(4):
        add(k)
    k1, k2, k3 = calls[:3]
    assert (k1[0], k1[1]) == (1, 0) and np.allclose(k1[2], np.eye(4))
    assert (k2[0], k2[1]) == (2, 0) and np.allclose(k2[2], trajectory[2], atol=1e-12)
    assert k3[0] == 3 and np.allclose(k3[2], trajectory[3], atol=1e-12)


@pytest.mark.parametrize(
    ("metres", "degrees", "fitness", "references"),
    [
        (0.001, 0.1, 0.9, [0] * 10 + [10] * 10 + [20] * 4),  # every 10 frames
        (0.03, 0.0, 0.9, [0] * 4 + [4] * 4 + [8] * 4),  # 12 cm > 10 cm from it at frame 4
        (0.0, 2.0, 0.9, [0] * 3 + [3] * 3 + [6] * 3),  # 6 degrees > 5 at frame 3
        (0.001, 0.0, 0.3, list(range(9))),  # fitness below 0.35: each frame the next reference
    ],
)  # fmt: skip
def test_the_reference_is_renewed_at_these_frames(
    monkeypatch, metres, degrees, fitness, references
):
    """Pinned: an audit's changed renewal rule (frame count) passed every test. The frame each
    frame is tracked against, by the module's constants (10 frames, 10 cm, 5 degrees, fitness
    0.35), on hand-made motions."""
    _odometry_or_skip()
    V = _motion(metres, degrees)
    frames = len(references) + 1
    trajectory = [np.linalg.matrix_power(V, k) for k in range(frames)]
    add, calls = _scripted(monkeypatch, trajectory, fitness)
    for k in range(frames):
        add(k)
    assert [ref for _, ref, _ in calls] == references
