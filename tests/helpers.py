"""Small builders shared by the tests."""

from __future__ import annotations

import numpy as np

from akfs_log import CameraModel, Frame


def pose_from(rotvec=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = translation
    return pose


def textured_rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    return np.kron(base, np.ones((4, 4, 1), np.uint8))[:h, :w].copy()


def make_frame(index, rgb, depth, pose, camera=None, timestamp_ns=None) -> Frame:
    h, w = depth.shape
    camera = camera or CameraModel(w, h, 0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2)
    ts = index * 33_333_333 if timestamp_ns is None else timestamp_ns
    return Frame(index, ts, rgb, depth.astype(np.float32), pose, camera)
