"""How well RGB-D odometry (converters/geometry/odometry.py) tracks the suite's scenes: the relative
pose error over one second against the renderer's truth, and the time a frame takes (figures for
docs/EVALUATION.md, "Estimated poses"; prints, asserts nothing).

Run: ``python tests/bench/odometry_rpe.py [SCENE ...]`` (needs ``akfs-log[odometry]``), about
three minutes for the ten scenes on two cores.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the RPE of the tests
from helpers import rpe


def tracked_suite(names: list[str]):
    """``(scene, frames with the true poses from the first camera on, the same frames with
    estimated poses, seconds the estimate took)`` of each suite scene (all without names),
    rendered as eval renders them."""
    from akfs_log.converters.geometry.odometry import with_estimated_poses
    from akfs_log.evaluation.metrics import SUITE_FRAMES, SUITE_SIZE
    from akfs_log.synthetic import SCENES, SUITE, render_frames

    for name in names or SUITE:
        n = min(SUITE_FRAMES, SCENES[name][1])
        frames = [r.frame for r in render_frames(name, frames=n, size=SUITE_SIZE)]
        first = np.linalg.inv(frames[0].pose)
        truth = [dataclasses.replace(f, pose=first @ f.pose) for f in frames]
        start = time.perf_counter()
        estimated = list(with_estimated_poses(iter(truth), (name, n)))
        yield name, truth, estimated, time.perf_counter() - start


def main(names: list[str]) -> None:
    print("| scene | frames | RPE (1 s) translation | rotation | ms a frame |")
    print("| --- | --- | --- | --- | --- |")
    for name, truth, estimated, seconds in tracked_suite(names):
        n = len(truth)
        moved, turned = rpe([f.pose for f in estimated], [f.pose for f in truth], 30)
        ms = seconds / n * 1000
        print(f"| {name} | {n} | {moved * 100:.2f} cm | {turned:.2f} deg | {ms:.0f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
