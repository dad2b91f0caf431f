"""The SHA-256 of ``process``'s outputs on a fixed set of inputs: run it before and after a change
that must not change behaviour, and compare (issue 22's byte-identity check).

Inputs (made in a temporary folder, deterministic): the shipped sample (a TUM folder), a converted
60-frame 160x120 corridor MCAP, the same cut at 70 % (with ``--allow-truncated``), a rosbags-written
raw ROS 2 MCAP and a ROS 1 bag of 50 walking frames; each processed with the default strategy,
``--keyframes-only`` and ``--annotations-only``, and the ROS 2 log with ``--strategy adaptive
--target-kfcr 90`` too: 18 outputs.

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
    if not (args.inputs / "ros1.bag").is_file():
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


if __name__ == "__main__":
    main()
