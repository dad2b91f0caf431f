"""How well RGB-D odometry (converters/odometry.py) tracks the suite's scenes: the relative pose
error over one second against the renderer's truth, and the time a frame takes (figures for
docs/EVALUATION.md, "Estimated poses"; prints, asserts nothing).

Run: ``python tests/bench/odometry_rpe.py [SCENE ...]`` (needs ``akfs-log[odometry]``), about
three minutes for the ten scenes on two cores.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the RPE of the tests
from test_odometry import rpe


def main(names: list[str]) -> None:
    from akfs_log.converters.odometry import with_estimated_poses
    from akfs_log.evaluation.metrics import SUITE_FRAMES, SUITE_SIZE
    from akfs_log.synthetic import SCENES, SUITE, render_frames

    print("| scene | frames | RPE (1 s) translation | rotation | ms a frame |")
    print("| --- | --- | --- | --- | --- |")
    for name in names or SUITE:
        n = min(SUITE_FRAMES, SCENES[name][1])
        frames = [r.frame for r in render_frames(name, frames=n, size=SUITE_SIZE)]
        start = time.perf_counter()
        estimated = [f.pose for f in with_estimated_poses(iter(frames), (name, n))]
        ms = (time.perf_counter() - start) / n * 1000
        truth = [np.linalg.inv(frames[0].pose) @ f.pose for f in frames]
        moved, turned = rpe(estimated, truth, 30)
        print(f"| {name} | {n} | {moved * 100:.2f} cm | {turned:.2f} deg | {ms:.0f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
