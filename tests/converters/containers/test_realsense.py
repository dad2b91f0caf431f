"""RealSense SDK recordings, as librealsense's recorder writes them: a ROS 1 ``.bag``
(pyrealsense2 2.57) and a rosbag2 ``.db3`` without metadata.yaml (2.58+), Z16 848x480 depth
beside RGB8 640x480 colour, a rotated and shifted extrinsic between the two, depth units of
0.001 (D4xx) and 0.0001 m (D405). With no flags, every command reads them: the colour comes out
as it was fed, the depth registered into the colour camera as the oracle registers the fed
depth with the recorded extrinsic, and the poses estimated (the recordings hold none).

The recordings are made by pyrealsense2 itself where it is importable (one version in this
interpreter, or several: AKFS_TEST_PYREALSENSE="/dir/of/2.57:/dir/of/2.59", each a
``pip install --target``; .ci/run sets it), else by tests/roswriters.py's independent writer of
the same layout."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import roswriters as rw
from helpers import message_hashes, run
from oracle import align_depth_fast as align_depth

from akfs_log.frames import CameraModel
from akfs_log.synthetic import Renderer, build_scene

FRAMES = 10
COLOR = CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0)
DEPTH = CameraModel(848, 480, 420.0, 420.0, 424.0, 240.0)
ANGLE = 0.1  # rad about y, depth to colour, and the baseline:
ROTATION = np.array(
    [[np.cos(ANGLE), 0, np.sin(ANGLE)], [0, 1, 0], [-np.sin(ANGLE), 0, np.cos(ANGLE)]]
)
TRANSLATION = np.array([0.035, 0.002, -0.001])


def _k(camera: CameraModel) -> list[float]:
    return [camera.fx, camera.fy, camera.cx, camera.cy]


@pytest.fixture(scope="module")
def fed():
    """What the camera saw: colour frames, Z16 depth of the depth camera (at 1 mm and at 0.1
    mm a step) and the colour camera's poses."""
    scene = build_scene("slow-pan", FRAMES)
    colour = Renderer(scene, COLOR, noise=False)
    depth_renderer = Renderer(scene, DEPTH, noise=False)
    T_color_depth = np.eye(4)
    T_color_depth[:3, :3], T_color_depth[:3, 3] = ROTATION, TRANSLATION
    out = {"color": [], "metres": [], "poses": []}
    for item in colour:
        f = item.frame
        t = float(scene.times[f.index])
        # p_color = T_color_depth p_depth: the depth camera sits at pose_color T_color_depth
        _, metres, _ = depth_renderer.render_view(f.pose @ T_color_depth, t)
        out["color"].append(f.rgb)
        out["metres"].append(np.where(np.isfinite(metres) & (metres > 0.3), metres, 0))
        out["poses"].append(f.pose)
    return {k: np.stack(v) for k, v in out.items()} | {"T_color_depth": T_color_depth}


def _z16(metres: np.ndarray, units: float) -> np.ndarray:
    steps = np.rint(metres / units)
    steps[(steps > 65535) | (metres <= 0)] = 0
    return steps.astype(np.uint16)


def _writers() -> dict[str, str | None]:
    """Where a pyrealsense2 of each generation is: "bag" (2.57) and "db3" (2.58+); None: the
    independent writer stands in."""
    found: dict[str, str | None] = {"bag": None, "db3": None}
    dirs = [d for d in os.environ.get("AKFS_TEST_PYREALSENSE", "").split(":") if d]
    for d in dirs or [""]:
        env = {**os.environ, "PYTHONPATH": d} if d else dict(os.environ)
        probe = subprocess.run(
            [sys.executable, "-c", "import pyrealsense2, importlib.metadata as m; "
             "print(m.version('pyrealsense2'))"],
            capture_output=True, text=True, env=env,
        )  # fmt: skip
        if probe.returncode != 0:
            if d:
                pytest.fail(f"AKFS_TEST_PYREALSENSE: no pyrealsense2 in {d}: {probe.stderr}")
            continue
        major, minor = (int(v) for v in probe.stdout.split(".")[:2])
        found["db3" if (major, minor) >= (2, 58) else "bag"] = d or "."
    return found


WRITERS = _writers()


def record(tmp: Path, fed: dict, kind: str, units: float) -> Path:
    out = tmp / f"rec.{kind}"
    frames = {
        "color": fed["color"],
        "depth": np.stack([_z16(m, units) for m in fed["metres"]]),
        "units": units,
        "color_k": _k(COLOR),
        "depth_k": _k(DEPTH),
        "rotation": ROTATION,
        "translation": TRANSLATION,
    }
    where = WRITERS[kind]
    if where is None:
        rw.write_realsense(out, **frames)
        return out
    np.savez(tmp / "frames.npz", **frames)
    env = {**os.environ, "PYTHONPATH": where} if where != "." else dict(os.environ)
    recorder = Path(__file__).resolve().parents[2] / "realsense_recorder.py"
    done = subprocess.run(
        [sys.executable, str(recorder), str(tmp / "frames.npz"), str(out)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0 and out.is_file(), done.stderr
    return out


def recorded_extrinsic(log: Path) -> np.ndarray:
    """``T_color_depth`` as the recording stores it (float32 in 2.57's Transform, six decimals in
    2.58+'s String), read with rosbags: ``E_color E_depth^-1``, each ``E`` mapping the reference
    stream into its own (librealsense's rs2_extrinsics, rotation column-major)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    found = {}
    with AnyReader([log], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as bag:
        for conn, _, raw in bag.messages():
            if "/tf/" not in conn.topic:
                continue
            kind = "color" if "Color" in conn.topic else "depth"
            msg = bag.deserialize(raw, conn.msgtype)
            E = np.eye(4)
            if hasattr(msg, "rotation"):
                q = msg.rotation
                E[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                E[:3, 3] = [msg.translation.x, msg.translation.y, msg.translation.z]
            else:
                fields = dict(part.split("=") for part in msg.data.split(";"))
                E[:3, :3] = np.array(fields["rotation"].split(","), float).reshape(3, 3).T
                E[:3, 3] = np.array(fields["translation"].split(","), float)
            found[kind] = E
    return found["color"] @ np.linalg.inv(found["depth"])


def _every_other_command(tmp_path: Path, log: Path, out: Path, described: dict) -> None:
    """view on the recording; inspect, view and process on the output, read back as the
    recording was, its messages byte for byte the recording's."""
    viewed = run("view", log, "--rrd", tmp_path / "v.rrd", "--quiet", "--keyframes", "4")
    assert viewed.exit_code == 0 and (tmp_path / "v.rrd").stat().st_size > 0, viewed.output
    again = json.loads(run("inspect", out, "--json").stdout)
    assert again["process"] == "ready" and again["frames"] == FRAMES
    assert again["roles"] == described["roles"] and again["pose_source"] == described["pose_source"]
    viewed = run("view", out, "--rrd", tmp_path / "o.rrd", "--quiet", "--keyframes", "4")
    assert viewed.exit_code == 0 and (tmp_path / "o.rrd").stat().st_size > 0, viewed.output
    twice = tmp_path / "twice.mcap"
    assert run("process", out, twice, "--keyframes", "4", "--quiet").exit_code == 0
    before, after = message_hashes(log), message_hashes(twice)
    assert all(after[topic] == items for topic, items in before.items())  # byte for byte


@pytest.mark.parametrize("units", [0.001, 0.0001])
@pytest.mark.parametrize("kind", ["bag", "db3"])
def test_every_command_reads_a_realsense_recording_with_no_flags(tmp_path, fed, kind, units):
    log = record(tmp_path, fed, kind, units)
    info = run("inspect", log, "--json")
    assert info.exit_code == 0, info.output
    described = json.loads(info.stdout)
    assert described["process"] == "ready" and described["frames"] == FRAMES
    assert described["resolution"] == [640, 480]
    assert "estimated by RGB-D odometry" in described["pose_source"]
    out = tmp_path / "out.mcap"
    processed = run("process", log, out, "--keyframes", "4", "--quiet")
    assert processed.exit_code == 0, processed.output
    # the depth units reach the exports' depth (checked below); the other commands read the
    # recording as they read it at either units, so they run at one (a third of the time)
    every = units == 0.001
    for fmt in ("tum", "nerfstudio", "colmap", "csv") if every else ("tum", "nerfstudio"):
        result = run("export", out, tmp_path / fmt, "--format", fmt, "--quiet")
        assert result.exit_code == 0, (fmt, result.output)
    if every:
        _every_other_command(tmp_path, log, out, described)

    # what came out against what was fed: the TUM export (5000 per metre) and nerfstudio (mm)
    T = recorded_extrinsic(log)  # the fed one, at the precision the recorder kept
    np.testing.assert_allclose(T, fed["T_color_depth"], atol=1e-6)
    tum = tmp_path / "tum"
    rows = [
        ln.split()
        for ln in (tum / "associations.txt").read_text().splitlines()
        if not ln.startswith("#")
    ]
    nerf = json.loads((tmp_path / "nerfstudio" / "transforms.json").read_text())
    assert len(rows) == len(nerf["frames"]) == 4
    stamps = [float(r[0]) for r in rows]
    first = stamps[0]
    for (rgb_t, rgb_file, _, depth_file), n in zip(rows, nerf["frames"], strict=True):
        index = round((float(rgb_t) - first) * 30) + nerf["frames"][0]["akfs_frame_index"]
        assert index == n["akfs_frame_index"]
        colour = cv2.cvtColor(cv2.imread(str(tum / rgb_file)), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(colour, fed["color"][index])  # byte for byte
        steps = _z16(fed["metres"][index], units)
        # the fed steps in metres as a reader of 16-bit depth makes them (float32, "steps per
        # metre" 1 / units), registered by the oracle (align.cpp's footprint, the default) with
        # the extrinsic fed to the recorder
        metres = steps.astype(np.float32) / np.float32(round(1 / units))
        expected = align_depth(metres, DEPTH, COLOR, T)
        # in the colour camera a point may lie farther than 16 bits hold at these units: none
        expected[np.trunc(expected.astype(np.float64) * round(1 / units) + 0.5) > 65535] = 0
        got = cv2.imread(str(tum / depth_file), cv2.IMREAD_UNCHANGED) / 5000.0
        np.testing.assert_array_equal(got > 0, expected > 0)
        both = expected > 0
        assert np.abs(got - expected)[both].max() <= 1e-3
        mm = cv2.imread(str(tmp_path / "nerfstudio" / n["depth_file_path"]), -1) / 1000.0
        assert np.abs(mm - got)[both].max() <= 1e-3
        # (one colour pixel per depth pixel, as depth_image_proc registers: a grid of holes)
        assert (expected > 0).mean() > 0.3
