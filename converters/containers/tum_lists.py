"""The text files of a TUM RGB-D folder: stamps (:func:`parse_stamp`), the lists ``rgb.txt``,
``depth.txt``, ``groundtruth.txt`` and ``associations.txt`` (:func:`read_list`), the association
of colour and depth by nearest stamp (:func:`associate`), the ground truth's interpolation
(:class:`PoseInterpolator`) and Bonn RGB-D Dynamic's ground truth turned into camera poses
(:func:`bonn_camera_pose`). :mod:`.tum` reads the folder with them.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from akfs_log.errors import InputError
from akfs_log.frames import unit_quaternions

from ..interface.source import open_regular

MAX_GAP = 0.1  # s: a longer hole in the ground truth is not interpolated across
MAX_STAMP_S = 2**63 // 10**9 - 1  # what int64 nanoseconds hold (year 2262)


def parse_stamp(text: str) -> int:
    """A decimal seconds stamp as integer nanoseconds, without float rounding; a ValueError for
    anything else (``nan``, ``inf``, ``1e999999999``, negative or beyond int64 nanoseconds)."""
    try:
        value = Decimal(text)
        if not value.is_finite() or not 0 <= value <= MAX_STAMP_S:
            raise ValueError(f"not a timestamp in 0..{MAX_STAMP_S} s: {text!r}")
        return int((value * 1_000_000_000).to_integral_value())
    except (InvalidOperation, ArithmeticError):
        raise ValueError(f"not a timestamp: {text!r}") from None


def iter_rows(path: Path, columns: int) -> list[tuple[int, list[str]]]:
    """``(line number, fields)`` of the data lines of a TUM text file (``#`` comments, blank
    lines, extra spaces, commas and CRLF tolerated); each row has at least ``columns`` fields."""
    try:
        with open_regular(Path(path), path) as f:
            text = f.read().decode("utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) < columns:
            raise InputError(f"{path}:{number}: expected {columns} fields, got {len(fields)}")
        rows.append((number, fields))
    return rows


def read_list(path: Path, columns: int) -> list[tuple[int, int, list[str]]]:
    """Rows ``(line number, stamp ns, fields after the stamp)`` of a TUM text file."""
    rows = []
    for number, fields in iter_rows(path, columns):
        try:
            stamp = parse_stamp(fields[0])
        except ValueError as exc:
            raise InputError(f"{path}:{number}: {exc}") from None
        rows.append((number, stamp, fields[1:]))
    return rows


def associate(a: list[int], b: list[int], max_diff_ns: int) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)`` matching stamps of ``a`` and ``b`` within ``max_diff_ns``: the
    closest pairs first, each stamp used at most once (as TUM's associate.py); sorted by ``i``."""
    b_arr = np.asarray(b, dtype=np.int64)
    order = np.argsort(b_arr, kind="stable")
    sorted_b = b_arr[order]
    candidates = []
    for i, t in enumerate(a):
        lo = np.searchsorted(sorted_b, t - max_diff_ns, side="left")
        hi = np.searchsorted(sorted_b, t + max_diff_ns, side="right")
        for k in range(lo, hi):
            candidates.append((abs(int(sorted_b[k]) - t), i, int(order[k])))
    candidates.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


class PoseInterpolator:
    """Camera-to-world pose at any stamp from TUM ground-truth rows (ns stamps)."""

    def __init__(
        self,
        stamps_ns: np.ndarray,
        poses7: np.ndarray,
        max_gap: float = MAX_GAP,
        name: str = "groundtruth.txt",
    ) -> None:
        if len(stamps_ns) < 2:
            raise InputError(f"{name}: needs at least two poses to interpolate")
        if np.any(np.diff(stamps_ns) <= 0):
            bad = int(np.argmax(np.diff(stamps_ns) <= 0)) + 1
            raise InputError(f"{name}: timestamps are not strictly increasing at pose {bad + 1}")
        if not np.all(np.isfinite(poses7)):
            raise InputError(
                f"{name}: pose {int(np.argmax(~np.isfinite(poses7).all(1))) + 1} "
                "has NaN or infinite values"
            )
        try:
            quats = unit_quaternions(poses7[:, 3:7])
        except ValueError as exc:
            raise InputError(f"{name}: {exc}") from None
        self._ns = np.asarray(stamps_ns, dtype=np.int64)
        self.t = (stamps_ns - stamps_ns[0]).astype(np.float64) / 1e9
        self.t0 = int(stamps_ns[0])
        self.xyz = poses7[:, :3]
        if np.any(np.diff(self.t) <= 0):  # distinct stamps, one time in float64 seconds
            bad = int(np.argmax(np.diff(self.t) <= 0)) + 1
            raise InputError(
                f"{name}: poses {bad} and {bad + 1} are too close in time to tell apart "
                f"({int(stamps_ns[bad] - stamps_ns[bad - 1])} ns)"
            )
        self.slerp = Slerp(self.t, Rotation.from_quat(quats))
        self.max_gap = max_gap

    def __call__(self, stamp_ns: int) -> tuple[np.ndarray | None, str | None]:
        """``(pose, None)`` or ``(None, reason)`` when the stamp cannot be interpolated."""
        t = (stamp_ns - self.t0) / 1e9
        if t < self.t[0] or t > self.t[-1]:
            return None, "outside ground truth"
        k = int(np.searchsorted(self.t, t, side="right"))
        if k > 0 and self._ns[k - 1] == stamp_ns:  # a sample at this very stamp: no gap rule
            pose = np.eye(4)
            pose[:3, :3] = self.slerp([self.t[k - 1]]).as_matrix()[0]
            pose[:3, 3] = self.xyz[k - 1]
            return pose, None
        k = min(max(k, 1), len(self.t) - 1)
        if self.t[k] - self.t[k - 1] > self.max_gap:
            return None, "ground-truth gap"
        a = (t - self.t[k - 1]) / (self.t[k] - self.t[k - 1])
        pose = np.eye(4)
        pose[:3, :3] = self.slerp([t]).as_matrix()[0]
        pose[:3, 3] = (1 - a) * self.xyz[k - 1] + a * self.xyz[k]
        return pose, None


# Bonn RGB-D Dynamic: the ground truth is the pose of the mocap marker body; the camera pose is
# T_ros^-1 @ T_gt @ T_ros @ T_m (from the dataset's documentation)
BONN_T_ROS = np.array([[-1.0, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
BONN_T_M_PUBLISHED = np.array(
    [
        [1.0157, 0.1828, -0.2389, 0.0113],
        [0.0009, -0.8431, -0.6413, -0.0098],
        [-0.3009, 0.6147, -0.8085, 0.0111],
        [0, 0, 0, 1],
    ]
)


def bonn_marker_to_sensor() -> np.ndarray:
    """The published marker-to-sensor calibration with its 3x3 block projected onto SO(3) (SVD):
    as published it is not exactly orthonormal (its rows have norms 1.06, 1.06, 1.06)."""
    u, _, vt = np.linalg.svd(BONN_T_M_PUBLISHED[:3, :3])
    rot = u @ vt
    if np.linalg.det(rot) < 0:
        u[:, -1] *= -1
        rot = u @ vt
    out = BONN_T_M_PUBLISHED.copy()
    out[:3, :3] = rot
    return out


def bonn_camera_pose(marker_pose: np.ndarray, t_m: np.ndarray | None = None) -> np.ndarray:
    t_m = bonn_marker_to_sensor() if t_m is None else t_m
    return np.linalg.inv(BONN_T_ROS) @ marker_pose @ BONN_T_ROS @ t_m
