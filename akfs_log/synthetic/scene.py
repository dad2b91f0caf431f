"""Scene descriptions and the renderer that turns them into RGB-D frames with ground truth.

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from ..frames import CameraModel, Frame
from . import raycast
from .textures import texture_atlas, texture_id

FPS = 30.0
DEPTH_MIN = 0.4  # metres; nearer or farther measurements are invalid, as on a Kinect
DEPTH_MAX = 7.0
DEPTH_FACTOR = 5000.0  # TUM: depth PNG value / 5000 = metres
DISCONTINUITY = 0.03  # relative depth jump to a 4-neighbour that invalidates a pixel
IMAGE_NOISE = 2.0  # std of additive image noise, in 8-bit grey levels
NOISE_BANK = 1 << 22  # standard normals drawn once per renderer


def kinect_sigma(z: np.ndarray | float) -> np.ndarray | float:
    """Axial depth noise std of a Kinect-like sensor (metres): 0.0012 + 0.0019 (z - 0.4)^2."""
    return 0.0012 + 0.0019 * (np.asarray(z) - 0.4) ** 2


def kinect_camera(width: int = 640, height: int = 480) -> CameraModel:
    """Kinect-like intrinsics (TUM's "ROS default" set), scaled to the image size."""
    sx, sy = width / 640.0, height / 480.0
    return CameraModel(width, height, 525.0 * sx, 525.0 * sy, (width - 1) / 2.0, (height - 1) / 2.0)


def look_pose(position, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world pose (optical frame) at ``position`` looking along ``yaw``/``pitch``
    (radians; yaw 0 looks along world +x, world z is up)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    forward = np.array([cy * cp, sy * cp, sp])
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    if roll:
        cr, sr = math.cos(roll), math.sin(roll)
        right, down = cr * right + sr * down, -sr * right + cr * down
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
    return pose


def rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_row(
    center,
    half,
    texture: str,
    tex_size: float = 1.0,
    obj: int = 0,
    rotation: np.ndarray | None = None,
) -> np.ndarray:
    rot = np.eye(3) if rotation is None else rotation
    return np.concatenate([center, rot.ravel(), half, [texture_id(texture), tex_size, obj]])


def sphere_row(center, radius: float, texture: str, tex_size: float = 1.0, obj: int = 0):
    return np.array([*center, radius, texture_id(texture), tex_size, obj], dtype=np.float64)


def capsule_row(
    x: float,
    y: float,
    z_bottom: float,
    z_top: float,
    radius: float,
    texture: str,
    tex_size: float = 1.0,
    obj: int = 0,
):
    return np.array(
        [x, y, z_bottom, z_top, radius, texture_id(texture), tex_size, obj], dtype=np.float64
    )


@dataclass
class Geometry:
    """Everything visible at one instant (static and dynamic primitives together)."""

    boxes: list[np.ndarray] = field(default_factory=list)
    spheres: list[np.ndarray] = field(default_factory=list)
    capsules: list[np.ndarray] = field(default_factory=list)

    def objects(self) -> dict[int, list[tuple[float, ...]]]:
        """Each dynamic object's primitives (``obj`` > 0, the last column of every table), as
        rows: what :meth:`Scene.moving_objects` compares over time."""
        out: dict[int, list[tuple[float, ...]]] = {}
        for rows in (self.boxes, self.spheres, self.capsules):
            for row in rows:
                obj = int(row[-1])
                if obj > 0:
                    out.setdefault(obj, []).append(tuple(float(x) for x in row))
        return out

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        def table(rows, cols):
            return np.array(rows, dtype=np.float64).reshape(len(rows), cols)

        return (
            table(self.boxes, raycast.BOX_COLS),
            table(self.spheres, raycast.SPHERE_COLS),
            table(self.capsules, raycast.CAPSULE_COLS),
        )


@dataclass
class Scene:
    """A scripted scene: a room, geometry over time, light over time and a camera path.

    ``times`` are the frame times (seconds from the start); ``poses[i]`` the camera-to-world pose
    at ``times[i]``; ``pose_at(t)`` evaluates the camera path at any time (for the 100 Hz ground
    truth); ``geometry_at(t)`` gives the primitives at time t; ``gain_at(t)`` the exposure gain;
    ``phase_at(t)`` the label of the moment (static / slow / fast / dynamic / lighting).
    """

    name: str
    room: tuple[float, float, float, float, float, float]
    room_textures: tuple[tuple[str, float], ...]  # six faces: -x, +x, -y, +y, -z, +z
    times: np.ndarray
    pose_at: Callable[[float], np.ndarray]
    geometry_at: Callable[[float], Geometry]
    gain_at: Callable[[float], float] = lambda t: 1.0
    phase_at: Callable[[float], str] = lambda t: "static"
    light: tuple[float, float, float] = (0.35, -0.45, 0.82)
    ambient: float = 0.55
    start_time: float = 1_700_000_000.0  # absolute time of frame 0 (Unix seconds)
    description: dict = field(default_factory=dict)
    ground_truth: np.ndarray | None = None  # optional real samples [t, 4x4 pose] to publish
    world_from_room: np.ndarray = field(default_factory=lambda: np.eye(4))
    motion_blur: bool = False  # the scene is rendered with motion blur whatever the renderer says

    def moving_objects(self, t: float) -> frozenset[int]:
        """The dynamic objects that move at ``t``: whose primitives differ half a frame before
        or after (a door standing closed, or open, is not moving; one that appears is)."""
        half = 0.5 / FPS
        now = self.geometry_at(t).objects()
        before, after = self.geometry_at(t - half).objects(), self.geometry_at(t + half).objects()
        return frozenset(
            k for k, rows in now.items() if before.get(k) != rows or after.get(k) != rows
        )

    def room_table(self) -> tuple[np.ndarray, np.ndarray]:
        tex = np.array([[texture_id(n), s] for n, s in self.room_textures], dtype=np.float64)
        return np.array(self.room, dtype=np.float64), tex


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One rendered frame and its truth."""

    frame: Frame
    depth_png: np.ndarray  # uint16 depth image (value / 5000 = metres, 0 = invalid)
    dynamic_mask: np.ndarray  # bool, pixels of dynamic objects (ones that move at some time)
    phase: str
    clean_depth: np.ndarray  # float32 true depth before noise and invalidation (inf = no hit)
    depth_time: float  # seconds, the depth image's own stamp
    moving_mask: np.ndarray  # bool, pixels of the dynamic objects that move at this instant


class Renderer:
    """Renders a :class:`Scene` frame by frame (deterministic for a given seed)."""

    def __init__(
        self,
        scene: Scene,
        camera: CameraModel,
        seed: int = 0,
        noise: bool = True,
        motion_blur: bool = False,
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.noise = noise
        self.motion_blur = motion_blur or scene.motion_blur
        self.rng = np.random.default_rng(seed)
        # Gaussian noise is drawn once into a bank and read at a random offset per image: drawing
        # 1.2 M normals per 640x480 frame would cost more than rendering it.
        self._noise_bank = self.rng.standard_normal(NOISE_BANK, dtype=np.float32) if noise else None
        self._textures = texture_atlas()
        self._room, self._room_tex = scene.room_table()
        self._light = np.array(scene.light, dtype=np.float64)
        self._light /= np.linalg.norm(self._light)
        shape = (camera.height, camera.width)
        self._rgb = np.empty((*shape, 3), np.float32)
        self._depth = np.empty(shape, np.float32)
        self._obj = np.empty(shape, np.int32)

    def render_view(
        self, pose_world: np.ndarray, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free float RGB (0..255), camera depth and object ids of one view at time t."""
        pose = np.linalg.inv(self.scene.world_from_room) @ pose_world
        boxes, spheres, capsules = self.scene.geometry_at(t).tables()
        cam = self.camera
        boxes = boxes[self._in_view(pose, boxes[:, :3], np.linalg.norm(boxes[:, 12:15], axis=1))]
        spheres = spheres[self._in_view(pose, spheres[:, :3], spheres[:, 3])]
        raycast.render(
            np.ascontiguousarray(pose[:3, :3]),
            np.ascontiguousarray(pose[:3, 3]),
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            cam.width,
            cam.height,
            self._room,
            self._room_tex,
            boxes,
            spheres,
            capsules,
            self._textures,
            self._light,
            self.scene.ambient,
            self.scene.gain_at(t),
            self._rgb,
            self._depth,
            self._obj,
        )
        return self._rgb.copy(), self._depth.copy(), self._obj.copy()

    def _in_view(self, pose: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Which bounding spheres touch the view frustum (culling is exact: a culled primitive
        cannot cover any pixel)."""
        cam = self.camera
        local = (centers - pose[:3, 3]) @ pose[:3, :3]  # camera coordinates
        x, y, z = local[:, 0], local[:, 1], local[:, 2]
        keep = z > -radii
        # side planes through the optical centre, with outward unit normals
        for a, b, sign in (
            ((cam.width - 0.5 - cam.cx) / cam.fx, 0, 1),
            ((-0.5 - cam.cx) / cam.fx, 0, -1),
            ((cam.height - 0.5 - cam.cy) / cam.fy, 1, 1),
            ((-0.5 - cam.cy) / cam.fy, 1, -1),
        ):
            coord = x if b == 0 else y
            # plane: coord = a * z; outside when sign * (coord - a z) / sqrt(1 + a^2) > r
            keep &= sign * (coord - a * z) / np.sqrt(1 + a * a) <= radii
        return keep

    def __iter__(self) -> Iterator[RenderedFrame]:
        scene = self.scene
        for index, t in enumerate(scene.times):
            pose = scene.pose_at(float(t))
            rgb, depth, obj = self.render_view(pose, float(t))
            if self.motion_blur and index > 0:
                rgb = self._blurred(rgb, scene.times[index - 1], t)
            yield self.finish(index, float(t), pose, rgb, depth, obj)

    def _blurred(self, rgb: np.ndarray, t_prev: float, t: float) -> np.ndarray:
        """Average of sub-frame renders over the second half of the frame interval (shutter)."""
        acc = rgb.astype(np.float64)
        steps = 4
        for i in range(1, steps):
            ts = t - 0.5 * (t - t_prev) * i / steps
            acc += self.render_view(self.scene.pose_at(ts), ts)[0]
        return (acc / steps).astype(np.float32)

    def _normals(self, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normals of ``shape`` read from the bank at a random offset (wrapping)."""
        n = int(np.prod(shape))
        bank = self._noise_bank
        assert bank is not None, "noise was not asked for"
        start = int(self.rng.integers(bank.size))
        if start + n <= bank.size:
            return bank[start : start + n].reshape(shape)
        return np.concatenate([bank[start:], bank[: n - (bank.size - start)]]).reshape(shape)

    def finish(
        self,
        index: int,
        t: float,
        pose: np.ndarray,
        rgb: np.ndarray,
        depth: np.ndarray,
        obj: np.ndarray,
    ) -> RenderedFrame:
        """The frame as the sensor delivers it: image and depth noise, invalid depth (out of
        range, discontinuities), stamps; ``rgb, depth, obj`` from :meth:`render_view`."""
        rng = self.rng
        clean = depth
        if self.noise:
            rgb = rgb + self._normals(rgb.shape) * np.float32(IMAGE_NOISE)
            sigma = np.asarray(kinect_sigma(clean), np.float32)
            noisy = clean + sigma * self._normals(clean.shape)
        else:
            noisy = clean.copy()
        rgb8 = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        in_range = (
            (clean > DEPTH_MIN) & (clean < DEPTH_MAX) & (noisy > DEPTH_MIN) & (noisy < DEPTH_MAX)
        )
        invalid = ~in_range | _discontinuities(clean)
        depth16 = np.clip(np.rint(noisy * DEPTH_FACTOR), 0, 65535).astype(np.uint16)
        depth16[invalid] = 0
        depth_m = depth16.astype(np.float32) / np.float32(DEPTH_FACTOR)
        stamp = self.scene.start_time + t
        depth_time = round((stamp + float(rng.uniform(-0.008, 0.008))) * 1e6) / 1e6
        # stamps are whole microseconds, as the TUM text files write them
        frame = Frame(index, round(stamp * 1e6) * 1000, rgb8, depth_m, pose, self.camera)
        moving = np.isin(obj, np.array(sorted(self.scene.moving_objects(t)), np.int32))
        phase = self.scene.phase_at(t)
        return RenderedFrame(frame, depth16, obj > 0, phase, clean, depth_time, moving)


def _discontinuities(depth: np.ndarray) -> np.ndarray:
    """Pixels whose depth jumps by more than DISCONTINUITY (relative) to a 4-neighbour."""
    jump = np.zeros(depth.shape, bool)
    with np.errstate(invalid="ignore"):
        dv = np.abs(np.diff(depth, axis=0)) > DISCONTINUITY * np.minimum(depth[1:], depth[:-1])
        du = np.abs(np.diff(depth, axis=1)) > DISCONTINUITY * np.minimum(
            depth[:, 1:], depth[:, :-1]
        )
    jump[1:] |= dv
    jump[:-1] |= dv
    jump[:, 1:] |= du
    jump[:, :-1] |= du
    return jump
