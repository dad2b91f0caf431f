"""Camera poses for a log that holds none (a RealSense SDK recording, a handheld capture): RGB-D
odometry with Open3D's multi-scale tensor odometry (``o3d.t.pipelines.odometry``, driven level by
level by :mod:`.rgbd_align` so that it repeats itself exactly), an extra
(``pip install 'akfs-log[odometry]'``).

Each frame is tracked against the last *reference* frame (frame to keyframe: drift grows with
the references, not with the frames), from an initial guess that continues the last motion; a
frame the reference no longer explains (too little overlap, or the solver fails) is tracked
against the previous frame instead, and becomes the reference. The images are tracked at a
width of at most :data:`WIDTH` pixels. The first frame is the origin: poses are camera to
world, ``world`` being the first camera's optical frame.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from akfs_log import optional
from akfs_log.errors import ConfigError
from akfs_log.frames import CameraModel, Frame, rotation_angle

from . import rgbd_align

log = logging.getLogger(__name__)
PLACEHOLDER = np.eye(4)  # a frame's pose until the odometry sets it

WIDTH = 320  # px the frames are tracked at (at most)
BRIGHTNESS = 110.0  # the mean 8-bit value each image is scaled to before it is tracked
DEPTH_MAX = 6.0  # m: farther depth is not used
NEW_REFERENCE_M = 0.10  # a new reference once the camera moved this far from it ...
NEW_REFERENCE_DEG = 5.0  # ... or turned this much, or it is this many frames old:
NEW_REFERENCE_FRAMES = 10  # (what moves in the scene moves on from an old reference)
# Open3D's fitness: the share of the image's pixels with a correspondence (about half of them
# where two frames are the same, at 88 % valid depth): an alignment below MIN_FITNESS failed,
# one below REFERENCE_FITNESS makes the frame the next reference
MIN_FITNESS = 0.15
REFERENCE_FITNESS = 0.35
ITERATIONS = (20, 10, 5)  # per pyramid level, coarse to fine
COARSEST = 64  # px: the narrowest pyramid level
# a pixel agrees with a motion when it lands within the depth noise of a structured-light or
# stereo camera (AGREE_M + AGREE_M_PER_M2 z^2: 1.5 cm at 1 m, 9 cm at 4 m) of the reference's
# surface and within AGREE_SHADE of its colour (mean of R, G, B in [0, 1]); it moved when it
# lands beyond MOVED_NOISE times that noise or beyond MOVED_SHADE of the colour
AGREE_M, AGREE_M_PER_M2, AGREE_SHADE = 0.01, 0.005, 0.06
MOVED_NOISE, MOVED_SHADE = 4.0, 0.15
# the features' alignment replaces the one from the last motion only when it explains this
# much more of the frame (the agreement is noisy; the last motion is usually right)
SWITCH_MARGIN = 1.05
LOST_SHARE = 0.5  # ... and is tried only where the first explains less than this of the frame


@dataclass
class Tracked:
    """What the odometry kept of one frame: its image pyramid and its pose."""

    levels: list[rgbd_align.Level]  # coarsest first
    pose: np.ndarray
    number: int  # the frame's place in the stream
    color: np.ndarray  # HxWx3 float32 in [0, 1], at the tracking scale
    metres: np.ndarray  # HxW float32, 0 where invalid


class Odometry:
    """Frame-to-reference RGB-D odometry (see the module docstring); :meth:`add` gives each
    frame's pose in turn. ``failures`` counts frames no alignment explained (their pose continues
    the last motion)."""

    def __init__(self, camera: CameraModel, width: int = WIDTH) -> None:
        o3d, why = optional.open3d("odometry")
        if o3d is None:
            raise ConfigError(f"estimating poses needs Open3D's RGB-D odometry: {why}")
        self.o3d = o3d
        self.scale = min(1.0, width / camera.width)
        self.size = (
            max(1, round(camera.width * self.scale)),
            max(1, round(camera.height * self.scale)),
        )
        s = self.scale
        K = np.array(
            [
                [camera.fx * s, 0, (camera.cx + 0.5) * s - 0.5],
                [0, camera.fy * s, (camera.cy + 0.5) * s - 0.5],
                [0, 0, 1],
            ]
        )
        self.K = K  # at the tracking scale
        odometry = o3d.t.pipelines.odometry
        # as many pyramid levels as keep the coarsest at least COARSEST px wide (a 160 px image
        # tracks on two: on three its coarsest, 40 px, misleads the finer ones)
        levels = max(1, min(len(ITERATIONS), int(math.log2(self.size[0] / COARSEST)) + 1))
        self.criteria = [odometry.OdometryConvergenceCriteria(n) for n in ITERATIONS[-levels:]]
        self.params = odometry.OdometryLossParams()
        self.reference: Tracked | None = None
        self.previous: Tracked | None = None
        self.velocity = np.eye(4)  # the last frame-to-frame motion, T_previous_current
        self.failures = 0

    def _scaled(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        color = (
            rgb if self.scale == 1.0 else cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        )
        metres = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
        if self.scale != 1.0:
            metres = cv2.resize(metres, self.size, interpolation=cv2.INTER_NEAREST)
        metres[(metres < 0) | (metres > DEPTH_MAX)] = 0
        # each image at the same mean brightness: a light that changes (or auto exposure) is
        # no motion to the photometric term
        color = color.astype(np.float32)
        color *= np.float32(BRIGHTNESS / max(float(color.mean()), 1.0))
        return np.ascontiguousarray(np.clip(color, 0, 255) / np.float32(255.0)), metres

    def _pyramid(self, color: np.ndarray, metres: np.ndarray) -> list[rgbd_align.Level]:
        return rgbd_align.pyramid(
            self.o3d, color, metres, self.K, len(self.criteria), DEPTH_MAX, self.params
        )

    def _agreement(
        self, color: np.ndarray, metres: np.ndarray, target: Tracked, T: np.ndarray
    ) -> tuple[np.ndarray, int]:
        """Under ``T`` (T_target_current): the pixels of the current frame that land far from the
        target's surface or on another colour (what moved between the two, as a person walking,
        or what ``T`` gets wrong), and how many land on the target's surface and colour."""
        h, w = metres.shape
        K = self.K
        v, u = np.mgrid[0:h, 0:w]
        z = metres
        x = (u - K[0, 2]) / K[0, 0] * z
        y = (v - K[1, 2]) / K[1, 1] * z
        R, t = T[:3, :3], T[:3, 3]
        X = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
        Y = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
        Z = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            ut = np.rint(K[0, 0] * X / Z + K[0, 2])
            vt = np.rint(K[1, 1] * Y / Z + K[1, 2])
        inside = (z > 0) & (Z > 0) & (ut >= 0) & (ut < w) & (vt >= 0) & (vt < h)
        rows, cols = vt[inside].astype(int), ut[inside].astype(int)
        seen = np.zeros_like(z)
        seen[inside] = target.metres[rows, cols]
        shade = np.ones_like(z)
        shade[inside] = np.abs(color[inside] - target.color[rows, cols]).mean(axis=1)
        gap = np.abs(seen - Z) / (AGREE_M + AGREE_M_PER_M2 * np.square(Z))  # in depth noise
        both = inside & (seen > 0)
        moved = both & ((gap > MOVED_NOISE) | (shade > MOVED_SHADE))
        agree = both & (gap < 1) & (shade < AGREE_SHADE)
        return moved, int(np.count_nonzero(agree))

    def _align(
        self, color: np.ndarray, metres: np.ndarray, target: Tracked, guess: np.ndarray
    ) -> tuple[np.ndarray, float] | None:
        """``(T_target_current, fitness)``: points of the current frame into the target's, or
        None when the alignment failed."""
        moved, agree = self._agreement(color, metres, target, guess)
        best: tuple[np.ndarray, float, int] = (guess, 0.0, agree)
        fitness, solved = 0.0, False
        starts = [(guess, moved)]
        for number, (start, moved) in enumerate(starts):
            margin = 1.0 if number == 0 else SWITCH_MARGIN
            for _ in range(2):  # align without what moved under the start; then under the result
                kept = metres.copy()
                if moved.mean() < 0.8:  # (more: the start is off, not the scene moving)
                    kept[moved] = 0
                found = self._solve(color, kept, target, start)
                if found is None:
                    break
                solved, fitness = True, max(fitness, found[1])
                moved, agree_found = self._agreement(color, metres, target, found[0])
                if agree_found > best[2] * margin:
                    best = (found[0], found[1], agree_found)
                start = found[0]
            if number == 0 and best[2] < LOST_SHARE * np.count_nonzero(metres):
                # the last motion continued explains little of the frame (a sudden turn):
                # features matched with RANSAC give another start, blind to what moves
                matched = self._matched(color, metres, target)
                if matched is not None:
                    starts.append((matched, self._agreement(color, metres, target, matched)[0]))
        if not solved:
            return None
        # a still camera before a crossing person: the start (the last motion continued) may
        # explain more of the frame than any alignment, which followed the person
        return best[0], fitness

    def _matched(self, color: np.ndarray, metres: np.ndarray, target: Tracked) -> np.ndarray | None:
        """T_target_current from ORB features of the two frames, the target's back-projected
        with its depth, by PnP with RANSAC (OpenCV); None with too few inliers."""
        orb = cv2.ORB.create(800)
        gray = [
            cv2.cvtColor((c * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
            for c in (target.color, color)
        ]
        (kt, dt), (kc, dc) = (orb.detectAndCompute(g, None) for g in gray)
        if dt is None or dc is None or len(kt) < 8 or len(kc) < 8:
            return None
        matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dt, dc)
        K = self.K
        objects, images = [], []
        for m in matches:
            u, v = kt[m.queryIdx].pt
            row, col = round(v), round(u)
            inside = 0 <= row < target.metres.shape[0] and 0 <= col < target.metres.shape[1]
            z = float(target.metres[row, col]) if inside else 0.0
            if z > 0:
                objects.append(((u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z))
                images.append(kc[m.trainIdx].pt)
        if len(objects) < 12:
            return None
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            np.array(objects, np.float64),
            np.array(images, np.float64),
            K,
            None,
            iterationsCount=200,
            reprojectionError=2.0,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        if not ok or inliers is None or len(inliers) < 12:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()  # p_current = T p_target
        return np.linalg.inv(T)

    def _solve(
        self, color: np.ndarray, metres: np.ndarray, target: Tracked, guess: np.ndarray
    ) -> tuple[np.ndarray, float] | None:
        """Open3D's multi-scale odometry of one frame against ``target`` from ``guess``."""
        o3d = self.o3d
        # one thread: Open3D's parallel sums differ from run to run in their last bits, which
        # a tracker amplifies (0.17 m apart on the sample after 120 frames); alone it repeats
        # itself exactly, so that export, view and a second process see the poses process did
        threads = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        try:
            T, fitness = rgbd_align.align(
                o3d, self._pyramid(color, metres), target.levels, guess, self.criteria, self.params
            )
        except RuntimeError:  # "Singular 6x6 linear system": nothing to align on
            return None
        finally:
            o3d.utility.set_max_threads(threads)
        if not (np.isfinite(T).all() and fitness >= MIN_FITNESS):
            return None
        return T, fitness

    def add(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """The pose (camera to world) of the next frame."""
        color, metres = self._scaled(rgb, depth)
        levels = self._pyramid(color, metres)
        if self.previous is None or self.reference is None:
            self.reference = self.previous = Tracked(levels, np.eye(4), 0, color, metres)
            return np.eye(4)
        ref, prev = self.reference, self.previous
        predicted = prev.pose @ self.velocity
        found = self._align(color, metres, ref, np.linalg.inv(ref.pose) @ predicted)
        pose = None if found is None else ref.pose @ found[0]
        new_reference = found is None or found[1] < REFERENCE_FITNESS
        if pose is None and ref is not prev:  # the reference no longer explains it
            found = self._align(color, metres, prev, self.velocity)
            pose = None if found is None else prev.pose @ found[0]
        if pose is None:
            self.failures += 1
            pose = predicted
            new_reference = True
        self.velocity = np.linalg.inv(prev.pose) @ pose
        moved = np.linalg.inv(ref.pose) @ pose
        current = Tracked(levels, pose, prev.number + 1, color, metres)
        if (
            new_reference
            or current.number - ref.number >= NEW_REFERENCE_FRAMES
            or np.linalg.norm(moved[:3, 3]) > NEW_REFERENCE_M
            or math.degrees(rotation_angle(moved[:3, :3])) > NEW_REFERENCE_DEG
        ):
            self.reference = current
        self.previous = current
        return pose


# the poses of each stream estimated to its end in this process, by what identifies the stream
# (path, size, modification time, topics, range ...): a second pass, or a second opening, reads
# them instead of tracking again
_DONE: dict[tuple, dict[int, np.ndarray]] = {}


def with_estimated_poses(frames: Iterable[Frame], key: tuple) -> Iterator[Frame]:
    """``frames`` (their poses placeholders) with their poses estimated, frame by frame as they
    come (one decode; the odometry is causal). A stream tracked to its end before under ``key``
    gets the same poses again."""
    known = _DONE.get(key)
    if known is not None:
        for frame in frames:
            pose = known.get(frame.timestamp_ns)
            if pose is None:  # not the stream it was: track again
                break
            yield dataclasses.replace(frame, pose=pose)
        else:
            return
    odometry: Odometry | None = None
    poses: dict[int, np.ndarray] = {}
    for frame in frames:
        odometry = odometry or Odometry(frame.camera)
        pose = odometry.add(frame.rgb, frame.depth)
        poses[frame.timestamp_ns] = pose
        yield dataclasses.replace(frame, pose=pose)
    if odometry is not None and odometry.failures:
        log.warning(
            "RGB-D odometry lost track on %d of %d frames (too little texture or overlap): "
            "their poses continue the last motion",
            odometry.failures,
            len(poses),
        )
    _DONE.clear()  # (one stream's poses at a time: memory stays that of one log)
    _DONE[key] = poses


def stream_key(path: Path, *more: object) -> tuple:
    """What identifies a stream whose poses are estimated: the input file (or folder) as it is
    now, and what selects and decodes its frames."""
    path = Path(path).resolve()
    stat = path.stat()
    return (str(path), stat.st_size, stat.st_mtime_ns, *more)
