"""RGB-D odometry for logs without poses (converters/odometry.py, Open3D's multi-scale tensor
odometry): the estimated trajectory of a rendered scene against the renderer's truth, by the
relative pose error over one second (Sturm et al.'s RPE, as the TUM benchmark scores it)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from akfs_log.evaluation.metrics import SUITE_SIZE
from akfs_log.synthetic import render_frames


def _odometry_or_skip():
    from akfs_log import optional

    o3d, why = optional.open3d("odometry")
    if o3d is None:
        if os.environ.get("AKFS_REQUIRE_OPEN3D"):
            pytest.fail(f"open3d is required here (AKFS_REQUIRE_OPEN3D): {why}")
        pytest.skip(f"RGB-D odometry: {why}")


def rpe(estimated, truth, step):
    """RMS translation (m) and rotation (degrees) of the relative pose error over ``step``
    frames (the TUM benchmark's evaluate_rpe.py: inv(inv(Q_i) Q_j) inv(P_i) P_j)."""
    moves, turns = [], []
    for i in range(len(estimated) - step):
        j = i + step
        error = np.linalg.inv(np.linalg.inv(truth[i]) @ truth[j]) @ (
            np.linalg.inv(estimated[i]) @ estimated[j]
        )
        moves.append(np.linalg.norm(error[:3, 3]))
        cos = np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1)
        turns.append(np.degrees(np.arccos(cos)))
    return float(np.sqrt(np.mean(np.square(moves)))), float(np.sqrt(np.mean(np.square(turns))))


def test_a_panning_camera_is_tracked_within_2_cm_and_1_degree_over_a_second():
    _odometry_or_skip()
    from akfs_log.converters.odometry import with_estimated_poses

    frames = [r.frame for r in render_frames("slow-pan", frames=90, size=SUITE_SIZE)]
    placeholders = [type(f)(f.index, f.timestamp_ns, f.rgb, f.depth, np.eye(4), f.camera)
                    for f in frames]  # fmt: skip
    estimated = [f.pose for f in with_estimated_poses(iter(placeholders), ("slow-pan", 90))]
    truth = [np.linalg.inv(frames[0].pose) @ f.pose for f in frames]  # from the first camera
    moved, turned = rpe(estimated, truth, 30)  # 30 frames: 1 s
    assert moved <= 0.02 and turned <= 1.0, (moved, turned)
    # the camera does turn: a still estimate would fail
    still = rpe([np.eye(4)] * len(frames), truth, 30)
    assert still[1] > 3.0, still
    # a second pass over the same stream gets the same poses
    again = [f.pose for f in with_estimated_poses(iter(placeholders), ("slow-pan", 90))]
    assert all(np.array_equal(a, b) for a, b in zip(estimated, again, strict=True))


def test_a_tum_folder_without_groundtruth_is_processed_with_estimated_poses(tmp_path):
    """A handheld capture: colour and depth, no poses. inspect, process and export run on the
    estimated poses and say so, and a second process estimates the very same poses (Open3D on
    one thread: its parallel sums differed in their last bits, 17 cm apart after 120 frames).
    How well: the sample (160x120, a person walking past a slowly moving camera) is tracked at
    4.2 cm and 0.94 degrees a second, about what standing still would score (4.2 cm, 0.97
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
