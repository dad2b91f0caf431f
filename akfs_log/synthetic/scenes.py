"""The named synthetic scenes. Each builder takes the number of frames and returns a Scene.

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import ConfigError, InputError
from .scene import FPS, Geometry, Scene, box_row, capsule_row, look_pose, rotation_z, sphere_row

ROOM = (-4.0, -4.0, 0.0, 4.0, 4.0, 3.0)
ROOM_TEXTURES = (
    ("brick", 1.2),
    ("coffee", 1.5),
    ("astronaut", 1.6),
    ("chelsea", 1.4),
    ("gravel", 1.0),
    ("camera", 2.0),
)


def _furniture() -> Geometry:
    """Static boxes and spheres that give the room parallax."""
    g = Geometry()
    g.boxes.append(box_row((1.5, 2.2, 0.45), (0.6, 0.4, 0.45), "rocket", 0.8))
    g.boxes.append(
        box_row((-2.0, 1.0, 0.35), (0.35, 0.35, 0.35), "grass", 0.7, rotation=rotation_z(0.5))
    )
    g.boxes.append(box_row((-0.6, 3.2, 1.1), (0.5, 0.25, 1.1), "chelsea", 1.0))
    g.spheres.append(sphere_row((0.4, 1.6, 0.35), 0.35, "coffee", 0.9))
    g.spheres.append(sphere_row((2.6, -1.0, 1.2), 0.4, "brick", 0.6))
    return g


def _times(frames: int) -> np.ndarray:
    return np.arange(frames, dtype=np.float64) / FPS


def _static_geometry(t: float) -> Geometry:
    return _furniture()


def scene_static(frames: int) -> Scene:
    pose = look_pose((0.0, -2.5, 1.3), math.radians(90), math.radians(-8))
    return Scene(
        "static",
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        lambda t: pose.copy(),
        _static_geometry,
        description={"camera": "still", "objects": "none moving"},
    )


def _pan(name: str, frames: int, rate_deg: float, phase: str) -> Scene:
    rate = math.radians(rate_deg)
    start = math.radians(60)

    def pose_at(t: float) -> np.ndarray:
        return look_pose((0.0, -1.5, 1.3), start + rate * t, math.radians(-6))

    return Scene(
        name,
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        pose_at,
        _static_geometry,
        phase_at=lambda t: phase,
        description={"camera": f"yaw pan at {rate_deg} deg/s about a fixed point"},
    )


def scene_slow_pan(frames: int) -> Scene:
    return _pan("slow-pan", frames, 8.0, "slow")


def scene_fast_rotation(frames: int) -> Scene:
    return _pan("fast-rotation", frames, 120.0, "fast")


# People-like capsules crossing in front of the camera: (start time s, y, speed m/s, texture)
_WALKERS = (
    (0.3, 0.6, 1.3, "astronaut"),
    (1.6, 1.6, -1.1, "rocket"),
    (3.0, 0.2, 1.5, "grass"),
    (4.2, 1.2, -1.2, "coffee"),
)


def _walking_geometry(t: float) -> Geometry:
    g = _furniture()
    for i, (t0, y, speed, tex) in enumerate(_WALKERS, start=1):
        x = (-3.6 if speed > 0 else 3.6) + speed * (t - t0)
        if t >= t0 and -3.7 <= x <= 3.7:
            g.capsules.append(capsule_row(x, y, 0.0, 1.75, 0.25, tex, 0.8, obj=i))
    # a balloon bobbing above the sphere
    g.spheres.append(
        sphere_row(
            (0.4, 1.6, 1.6 + 0.25 * math.sin(2 * math.pi * 0.6 * t)),
            0.2,
            "rocket",
            0.5,
            obj=len(_WALKERS) + 1,
        )
    )
    return g


def _walking_phase(t: float) -> str:
    for t0, _, speed, _ in _WALKERS:
        if t0 <= t <= t0 + 7.2 / abs(speed):
            return "dynamic"
    return "slow"


def scene_walking(frames: int) -> Scene:
    def pose_at(t: float) -> np.ndarray:
        return look_pose(
            (0.15 * math.sin(0.4 * t), -3.0, 1.35),
            math.radians(90 + 4 * math.sin(0.3 * t)),
            math.radians(-10),
        )

    return Scene(
        "walking",
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        pose_at,
        _walking_geometry,
        phase_at=_walking_phase,
        description={
            "camera": "slow sway",
            "objects": "people-like capsules crossing, a bobbing balloon",
        },
    )


def scene_lights(frames: int) -> Scene:
    duration = frames / FPS
    steps = (0.25 * duration, 0.5 * duration)
    flicker = (0.7 * duration, 0.85 * duration)

    def gain_at(t: float) -> float:
        gain = 1.0
        if t >= steps[0]:
            gain = 0.7
        if t >= steps[1]:
            gain = 1.15
        if flicker[0] <= t < flicker[1]:
            gain *= 1.0 + 0.12 * math.sin(2 * math.pi * 7.0 * t)
        return gain

    def phase_at(t: float) -> str:
        near_step = any(0 <= t - s < 0.2 for s in steps)
        return "lighting" if near_step or flicker[0] <= t < flicker[1] else "static"

    pose = look_pose((0.0, -2.5, 1.3), math.radians(90), math.radians(-8))
    return Scene(
        "lights",
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        lambda t: pose.copy(),
        _static_geometry,
        gain_at=gain_at,
        phase_at=phase_at,
        description={
            "camera": "still",
            "light": f"gain steps at {steps} s, flicker in {flicker} s",
        },
    )


def scene_elevator(frames: int) -> Scene:
    duration = frames / FPS
    t_open, t_drive = 0.45 * duration, 0.6 * duration
    open_time = t_drive - t_open
    hall = (-4.0, -4.0, 0.0, 4.0, 8.0, 3.0)

    def geometry_at(t: float) -> Geometry:
        g = _furniture()
        g.boxes = [
            box_row((1.5, 5.2, 0.45), (0.6, 0.4, 0.45), "rocket", 0.8),
            box_row((-2.0, 4.0, 0.35), (0.35, 0.35, 0.35), "grass", 0.7),
        ]
        g.spheres = [sphere_row((0.4, 3.6, 0.35), 0.35, "coffee", 0.9)]
        # the cabin: side walls, back wall and a front wall with a 1.2 m doorway
        g.boxes += [
            box_row((-1.05, -2.0, 1.5), (0.05, 1.0, 1.5), "camera", 1.0),
            box_row((1.05, -2.0, 1.5), (0.05, 1.0, 1.5), "camera", 1.0),
            box_row((0.0, -3.05, 1.5), (1.1, 0.05, 1.5), "camera", 1.0),
            box_row((-0.85, -0.95, 1.5), (0.25, 0.05, 1.5), "gravel", 1.0),
            box_row((0.85, -0.95, 1.5), (0.25, 0.05, 1.5), "gravel", 1.0),
            box_row((0.0, -0.95, 2.6), (0.6, 0.05, 0.4), "gravel", 1.0),
        ]
        opened = min(max((t - t_open) / open_time, 0.0), 1.0)
        for i, side in enumerate((-1.0, 1.0), start=1):
            x = side * (0.3 + 0.6 * opened)
            g.boxes.append(box_row((x, -0.9, 1.1), (0.3, 0.03, 1.1), "brick", 0.6, obj=i))
        return g

    def pose_at(t: float) -> np.ndarray:
        y = -2.4 + 0.9 * max(0.0, t - t_drive)
        return look_pose((0.0, y, 1.2), math.radians(90), math.radians(-5))

    def phase_at(t: float) -> str:
        if t < t_open:
            return "static"
        return "dynamic" if t < t_drive else "slow"

    return Scene(
        "elevator",
        hall,
        ROOM_TEXTURES,
        _times(frames),
        pose_at,
        geometry_at,
        phase_at=phase_at,
        description={
            "camera": f"waits {t_open:.1f} s, doors open, drives out at {t_drive:.1f} s, 0.9 m/s"
        },
    )


CORRIDOR = (-1.2, -2.0, 0.0, 1.2, 30.0, 2.6)
CORRIDOR_TEXTURES = (
    ("brick", 1.0),
    ("chelsea", 1.3),
    ("camera", 1.5),
    ("astronaut", 1.5),
    ("gravel", 0.8),
    ("coffee", 1.5),
)


def _corridor_geometry(t: float) -> Geometry:
    g = Geometry()
    for k in range(6):  # doorframes, pillars and crates along the walls, every 4 m
        y = 2.0 + 4.0 * k
        side = -1.0 if k % 2 else 1.0
        g.boxes.append(box_row((side * 1.05, y, 1.1), (0.15, 0.2, 1.1), "rocket", 0.8))
        g.boxes.append(box_row((-side * 0.85, y + 1.5, 0.3), (0.3, 0.3, 0.3), "grass", 0.6))
    return g


def scene_corridor(frames: int) -> Scene:
    """Walking along a corridor at 1.2 m/s with a slight head bob and sway."""

    def pose_at(t: float) -> np.ndarray:
        bob = 0.03 * math.sin(2 * math.pi * 1.8 * t)
        return look_pose(
            (0.1 * math.sin(0.9 * t), -1.5 + 1.2 * t, 1.5 + bob),
            math.radians(90 + 3 * math.sin(0.9 * t)),
            math.radians(-4),
        )

    return Scene(
        "corridor",
        CORRIDOR,
        CORRIDOR_TEXTURES,
        _times(frames),
        pose_at,
        _corridor_geometry,
        phase_at=lambda t: "slow",
        description={"camera": "walks along a 2.4 m wide corridor at 1.2 m/s"},
    )


def read_tum_trajectory(path: Path) -> np.ndarray:
    """Rows ``[t, tx, ty, tz, qx, qy, qz, qw]`` of a TUM trajectory file, sorted by time."""
    from ..converters.containers.tum_lists import iter_rows

    values = []
    for number, fields in iter_rows(path, 8):
        try:
            values.append([float(f) for f in fields[:8]])
        except ValueError:
            raise InputError(
                f"{path}:{number}: not a TUM pose line: {' '.join(fields)[:60]!r}"
            ) from None
    if len(values) < 2:
        raise InputError(f"{path}: needs at least two poses")
    arr = np.array(values)
    return arr[np.argsort(arr[:, 0], kind="stable")]


def trajectory_interpolator(traj: np.ndarray) -> Callable[[float], np.ndarray]:
    """Pose at absolute time t: linear translation, SLERP rotation (scipy), clamped at the ends."""
    slerp = Slerp(traj[:, 0], Rotation.from_quat(traj[:, 4:8]))
    t_lo, t_hi = traj[0, 0], traj[-1, 0]

    def pose_at(t: float) -> np.ndarray:
        t = min(max(t, t_lo), t_hi)
        pose = np.eye(4)
        pose[:3, :3] = slerp([t]).as_matrix()[0]
        pose[:3, 3] = [np.interp(t, traj[:, 0], traj[:, i]) for i in (1, 2, 3)]
        return pose

    return pose_at


def scene_trajectory(
    frames: int,
    trajectory: Path | None = None,
    stamps: Path | None = None,
    name: str = "trajectory",
) -> Scene:
    """The room seen along a real camera trajectory (TUM format, camera-to-world, optical frame).

    Frame times are the stamps of ``stamps`` (another TUM file, e.g. the rgbdslam estimate whose
    stamps are the real depth-frame times) inside the ground truth's span, else 30 Hz. The room is
    placed so that the first camera stands 2.5 m in front of the +y wall, upright, looking into it.
    """
    if trajectory is None:
        raise ConfigError(
            "the trajectory scene needs `trajectory` FILE (a TUM trajectory: "
            "'timestamp tx ty tz qx qy qz qw', camera-to-world, optical frame)"
        )
    gt = read_tum_trajectory(trajectory)
    if stamps is not None:
        t_abs = read_tum_trajectory(stamps)[:, 0]
        t_abs = t_abs[(t_abs >= gt[0, 0]) & (t_abs <= gt[-1, 0])]
    else:
        t_abs = np.arange(gt[0, 0], gt[-1, 0], 1.0 / FPS)
    t_abs = t_abs[:frames]
    if len(t_abs) == 0:
        raise InputError(f"{stamps}: no stamp falls inside the trajectory's time span")
    interp = trajectory_interpolator(gt)
    first = interp(float(t_abs[0]))
    # room axes in world: up = -y_cam, forward = z_cam made horizontal, right = forward x up
    up = -first[:3, 1]
    forward = first[:3, 2] - up * (first[:3, 2] @ up)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    world_from_room = np.eye(4)
    world_from_room[:3, :3] = np.column_stack([right, forward, up])
    world_from_room[:3, 3] = first[:3, 3] - world_from_room[:3, :3] @ np.array([0.0, -1.5, 1.3])
    start = float(t_abs[0])
    in_span = gt[(gt[:, 0] >= t_abs[0] - 0.05) & (gt[:, 0] <= t_abs[-1] + 0.05)]
    return Scene(
        name,
        ROOM,
        ROOM_TEXTURES,
        t_abs - start,
        lambda t: interp(start + t),
        _static_geometry,
        phase_at=lambda t: "slow",
        start_time=start,
        ground_truth=in_span,
        world_from_room=world_from_room,
        description={
            "camera": f"real trajectory {Path(trajectory).name}",
            "stamps": None if stamps is None else Path(stamps).name,
        },
    )


def _drive(segments: tuple[tuple[float, float, float], ...], duration: float, start, yaw0: float):
    """A ground robot's path: ``segments`` of (start as a fraction of ``duration``, speed m/s,
    yaw rate deg/s), integrated on a 1 ms grid; returns (x, y, yaw) at any time."""
    grid = np.arange(0.0, duration + 0.002, 0.001)
    speed = np.zeros_like(grid)
    rate = np.zeros_like(grid)
    for begin, v, w in segments:
        on = grid >= begin * duration
        speed[on], rate[on] = v, math.radians(w)
    yaw = yaw0 + np.concatenate([[0.0], np.cumsum(rate[:-1] * 0.001)])
    x = start[0] + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(yaw[:-1]) * 0.001)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(yaw[:-1]) * 0.001)])

    def state(t: float) -> tuple[float, float, float]:
        return (
            float(np.interp(t, grid, x)),
            float(np.interp(t, grid, y)),
            float(np.interp(t, grid, yaw)),
        )

    return state


def scene_stop_and_go(frames: int) -> Scene:
    """A robot's log: waits, drives, turns in place, stops while a person crosses, drives on."""
    duration = frames / FPS
    segments = (
        (0.0, 0.0, 0.0),  # waiting
        (0.2, 0.8, 0.0),  # drives
        (0.38, 0.0, 110.0),  # turns in place
        (0.55, 0.0, 0.0),  # stops; a person crosses
        (0.8, 0.7, -15.0),  # drives on, bending left
    )
    state = _drive(segments, duration, (0.5, -3.0), math.radians(90))
    crossing = 0.55 * duration

    def pose_at(t: float) -> np.ndarray:
        x, y, yaw = state(t)
        return look_pose((x, y, 0.7), yaw, math.radians(-5))

    def geometry_at(t: float) -> Geometry:
        g = _furniture()
        py = -3.9 + 1.4 * (t - crossing)  # crosses 2 m ahead of the stopped robot (facing -x)
        if t >= crossing and py <= 3.7:
            g.capsules.append(capsule_row(-1.5, py, 0.0, 1.75, 0.25, "astronaut", 0.8, obj=1))
        return g

    def phase_at(t: float) -> str:
        f = t / duration
        if f < 0.2:
            return "static"
        if f < 0.38:
            return "slow"
        if f < 0.55:
            return "fast"
        return "dynamic" if f < 0.8 else "slow"

    return Scene(
        "stop-and-go",
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        pose_at,
        geometry_at,
        phase_at=phase_at,
        description={
            "camera": "waits, drives, turns in place, stops, drives on (robot height)",
            "objects": "a person crossing while the robot stands",
        },
    )


def scene_blur_turns(frames: int) -> Scene:
    """Bursts of fast turning in place with motion blur, and an auto-exposure change."""
    duration = frames / FPS
    segments = (
        (0.0, 0.0, 0.0),
        (0.15, 0.0, 160.0),
        (0.27, 0.0, 0.0),
        (0.5, 0.0, -150.0),
        (0.64, 0.0, 0.0),
        (0.85, 0.0, 120.0),
    )
    state = _drive(segments, duration, (0.3, -0.8), math.radians(70))
    ramp = (0.7 * duration, 0.8 * duration)

    def pose_at(t: float) -> np.ndarray:
        x, y, yaw = state(t)
        return look_pose((x, y, 1.1), yaw, math.radians(-8))

    def gain_at(t: float) -> float:
        f = min(max((t - ramp[0]) / (ramp[1] - ramp[0]), 0.0), 1.0)
        return 1.0 - 0.3 * f  # the camera's exposure settles darker

    def phase_at(t: float) -> str:
        f = t / duration
        turning = 0.15 <= f < 0.27 or 0.5 <= f < 0.64 or f >= 0.85
        return "fast" if turning else ("lighting" if ramp[0] <= t < ramp[1] else "static")

    return Scene(
        "blur-turns",
        ROOM,
        ROOM_TEXTURES,
        _times(frames),
        pose_at,
        _static_geometry,
        gain_at=gain_at,
        phase_at=phase_at,
        description={
            "camera": "holds, then turns in place at 120-160 deg/s, three times",
            "render": "motion blur",
            "light": "exposure settles 30 % darker",
        },
        motion_blur=True,
    )


SHIPPED_TRAJECTORIES = Path(__file__).resolve().parent / "trajectories"  # CC BY 4.0, see there


def scene_tum_fr1_xyz(frames: int, trajectory_dir: Path | None = None) -> Scene:
    folder = Path(trajectory_dir) if trajectory_dir else SHIPPED_TRAJECTORIES
    gt = folder / "freiburg1_xyz-groundtruth.txt"
    if not gt.exists():
        raise InputError(
            f"tum-fr1-xyz needs {gt}; pass `trajectory_dir` to the folder holding "
            "freiburg1_xyz-groundtruth.txt and freiburg1_xyz-rgbdslam.txt"
        )
    return scene_trajectory(frames, gt, folder / "freiburg1_xyz-rgbdslam.txt", "tum-fr1-xyz")


# name -> (builder, default number of frames)
SCENES: dict[str, tuple[Callable[..., Scene], int]] = {
    "static": (scene_static, 90),
    "slow-pan": (scene_slow_pan, 150),
    "fast-rotation": (scene_fast_rotation, 120),
    "walking": (scene_walking, 180),
    "lights": (scene_lights, 120),
    "elevator": (scene_elevator, 240),
    "corridor": (scene_corridor, 240),
    "tum-fr1-xyz": (scene_tum_fr1_xyz, 300),
    "stop-and-go": (scene_stop_and_go, 150),
    "blur-turns": (scene_blur_turns, 150),
    "trajectory": (scene_trajectory, 300),  # needs trajectory=FILE, optional stamps=FILE
}


SUITE = tuple(name for name in SCENES if name != "trajectory")  # eval --suite synthetic


def build_scene(name: str, frames: int | None = None, **options) -> Scene:
    if name not in SCENES:
        raise ConfigError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    builder, default = SCENES[name]
    frames = default if frames is None else frames
    if frames < 1:
        raise ConfigError(f"`frames` must be >= 1, got {frames}")
    return builder(frames, **options)
