"""The SHA-256 of ``process``'s outputs on a fixed set of inputs: run it before and after a change
that must not change behaviour, and compare (issue 22's byte-identity check).

Inputs (made in a temporary folder, deterministic): the shipped sample (a TUM folder), a converted
60-frame 160x120 corridor MCAP, the same cut at 70 % (with ``--allow-truncated``), a rosbags-written
raw ROS 2 MCAP and a ROS 1 bag of 50 walking frames; each processed with the default strategy,
``--keyframes-only`` and ``--annotations-only``, and the ROS 2 log with ``--strategy adaptive
--target-kfcr 90`` too; then the camera drivers' layouts ``synth --layout`` writes
(realsense2_camera compressed, raw and unaligned, usb_cam's YUYV, H.264 video in
ffmpeg_image_transport and Foxglove messages) and two RealSense SDK recordings (ROS 1 ``.bag``
and 2.58+ ``.db3``, by
tests/roswriters.py's writer of librealsense's layout), each processed the same three ways; last,
``inspect`` of every ROS fixture in ../shared/data (its printed text; a rosbag2 folder's .db3
alone too), where that folder is.

Run: ``python tests/bench/output_identity.py [--tree DIR] [--inputs DIR]`` (``--tree``: the source
tree to run, e.g. a ``git worktree`` of the commit before; default: the installed akfs-log;
``--inputs``: where the inputs are made once and kept, default ``$TMPDIR/akfs-identity-inputs``:
outputs record their input's path, so both runs must read the same files). ~1 min.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]


def make_inputs(root: Path, env: dict[str, str]) -> None:
    sys.path.insert(0, str(TESTS))
    import roswriters as rw

    from akfs_log.synthetic import render_frames

    def akfs(*args: str) -> None:
        subprocess.run([sys.executable, "-m", "akfs_log", *args], check=True, env=env)

    corridor = root / "corridor"
    akfs("synth", str(corridor), "--scene", "corridor", "--frames", "60", "--size", "160x120",
         "--quiet")  # fmt: skip
    converted = root / "corridor.mcap"
    akfs("convert", str(corridor), str(converted), "--quiet", "--chunk-size", "65536")
    data = converted.read_bytes()
    (root / "cut.mcap").write_bytes(data[: int(len(data) * 0.7)])
    frames = [r.frame for r in render_frames("walking", frames=50, size=(160, 120))]
    rw.write_rosbag2(root / "ros2raw", frames)
    rw.write_rosbag1(root / "ros1.bag", frames, compressed=True)
    for layout in LAYOUTS:
        akfs("synth", str(root / f"{layout}.mcap"), "--layout", layout, "--scene", "slow-pan",
             "--frames", "24", "--size", "160x120", "--quiet")  # fmt: skip
    for kind in ("bag", "db3"):
        realsense(root / f"realsense.{kind}")


LAYOUTS = ("realsense", "realsense-raw", "realsense-unaligned", "usb-yuyv", "ros2-ffmpeg",
           "foxglove-h264")  # fmt: skip


def realsense(out: Path) -> None:
    """A RealSense SDK recording of 12 frames: 160x120 colour, 212x120 Z16 depth at 1 mm a step
    from a depth camera turned 0.1 rad and shifted 35 mm from the colour camera."""
    import numpy as np
    import roswriters as rw

    from akfs_log.frames import CameraModel
    from akfs_log.synthetic import Renderer, build_scene

    color, depth = CameraModel(160, 120, 150, 150, 80, 60), CameraModel(212, 120, 105, 105, 106, 60)
    a = 0.1
    rotation = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation, (0.035, 0.002, -0.001)
    scene = build_scene("slow-pan", 12)
    seen, far = Renderer(scene, color, noise=False), Renderer(scene, depth, noise=False)
    rgb, z16 = [], []
    for item in seen:
        f = item.frame
        _, metres, _ = far.render_view(f.pose @ T, float(scene.times[f.index]))
        steps = np.rint(np.where(np.isfinite(metres), metres, 0) / 0.001)
        steps[(steps > 65535) | (steps < 300)] = 0
        rgb.append(f.rgb)
        z16.append(steps.astype(np.uint16))
    k = [[c.fx, c.fy, c.cx, c.cy] for c in (color, depth)]
    rw.write_realsense(out, np.stack(rgb), np.stack(z16), 0.001, *k, rotation, T[:3, 3])


def listed(root: Path) -> dict[str, list[str]]:
    """The inputs made in ``root`` and the arguments each is processed with."""
    from akfs_log.samples import sample_path

    ros2 = str(next((root / "ros2raw").glob("*.mcap")))
    return {
        "sample": [str(sample_path())],
        "convmcap": [str(root / "corridor.mcap")],
        "ros2raw": [ros2],
        "ros1bag": [str(root / "ros1.bag")],
        "cut": [str(root / "cut.mcap"), "--allow-truncated"],
        "ros2adaptive": [ros2, "--strategy", "adaptive", "--target-kfcr", "90"],
        **{layout: [str(root / f"{layout}.mcap")] for layout in LAYOUTS},
        "realsense-bag": [str(root / "realsense.bag")],
        "realsense-db3": [str(root / "realsense.db3")],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tree", type=Path, default=None)
    parser.add_argument(
        "--inputs", type=Path, default=Path(tempfile.gettempdir()) / "akfs-identity-inputs"
    )
    args = parser.parse_args(argv)
    env = dict(os.environ)
    if args.tree is not None:
        env["PYTHONPATH"] = str(args.tree.resolve())
    if not (args.inputs / "realsense.db3").is_file():
        args.inputs.mkdir(parents=True, exist_ok=True)
        make_inputs(args.inputs, env)
    inputs = listed(args.inputs)
    with tempfile.TemporaryDirectory(prefix="akfs-identity-") as folder:
        root = Path(folder)
        for mode in ("default", "keyframes-only", "annotations-only"):
            flag = [] if mode == "default" else [f"--{mode}"]
            for name, given in inputs.items():
                out = root / f"{name}-{mode}.mcap"
                subprocess.run(
                    [sys.executable, "-m", "akfs_log", "process", given[0], str(out), "--quiet",
                     *given[1:], *flag],
                    check=True, env=env, stdout=subprocess.DEVNULL,
                )  # fmt: skip
                print(hashlib.sha256(out.read_bytes()).hexdigest(), f"{name}-{mode}", flush=True)
    shared = TESTS.parent.parent / "shared" / "data" / "ros"
    there = shared.is_dir()
    fixtures = [*sorted(shared.iterdir()), *sorted(shared.rglob("*.db3"))] if there else []
    for fixture in fixtures:  # (a folder, a bag, an MCAP, and a folder's storage file alone)
        shown = subprocess.run(
            [sys.executable, "-m", "akfs_log", "inspect", str(fixture)],
            env=env, capture_output=True, check=True,
        ).stdout  # fmt: skip
        print(hashlib.sha256(shown).hexdigest(), f"inspect {fixture.name}", flush=True)


if __name__ == "__main__":
    main()
