"""The frame model's rotations (quaternion <-> matrix, SLERP, angle) against scipy's Rotation,
which the run no longer imports (its import was a quarter of process's start-up)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from akfs_log.frames import matrix_quaternion, quaternion_matrix, rotation_angle, slerp


def _quaternions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # the hard cases: identity, half turns about each axis and about a diagonal, tiny angles
    special = [
        [0, 0, 0, 1],
        [1, 0, 0, 0],
        [0, 1, 0, 0],
        [0, 0, 1, 0],
        [0.5**0.5, 0.5**0.5, 0, 0],
        [1e-9, 0, 0, 1],
        [0, 0, np.sin(1e-7), np.cos(1e-7)],
        [0.6, 0, 0, -0.8],  # w < 0: the same rotation as its negation
    ]
    special = np.array(special, dtype=np.float64)
    special /= np.linalg.norm(special, axis=1, keepdims=True)
    return np.concatenate([special, q])


def _same_rotation(p: np.ndarray, q: np.ndarray) -> float:
    """The distance between two quaternions as rotations (q and -q are one rotation)."""
    return float(min(np.abs(p - q).max(), np.abs(p + q).max()))


def test_quaternion_matrix_is_scipys():
    for q in _quaternions(500):
        expected = Rotation.from_quat(q).as_matrix()
        assert np.abs(quaternion_matrix(q) - expected).max() < 1e-14


def test_matrix_quaternion_is_scipys_and_inverts_quaternion_matrix():
    for q in _quaternions(500, seed=1):
        r = Rotation.from_quat(q).as_matrix()
        got = matrix_quaternion(r)
        assert abs(np.linalg.norm(got) - 1) < 1e-14
        assert _same_rotation(got, Rotation.from_matrix(r).as_quat()) < 1e-12
        assert _same_rotation(got, q) < 1e-12
        assert np.abs(quaternion_matrix(got) - r).max() < 1e-13


def test_rotation_angle_is_scipys_magnitude():
    for q in _quaternions(500, seed=2):
        r = Rotation.from_quat(q)
        assert rotation_angle(r.as_matrix()) == pytest.approx(r.magnitude(), abs=1e-12)
    assert rotation_angle(np.eye(3)) == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_slerp_is_scipys(seed):
    qs = _quaternions(100, seed=seed)
    rng = np.random.default_rng(100 + seed)
    pairs = [(qs[i], qs[i + 1]) for i in range(len(qs) - 1)]
    pairs += [(q, -q) for q in qs[:5]]  # the same rotation: no motion at all
    pairs += [(q, q + 1e-10 * rng.normal(size=4)) for q in qs[:5]]  # almost the same
    for p, q in pairs:
        q = q / np.linalg.norm(q)
        if abs(p @ q) < 1e-6:  # a relative half turn: both ways round are shortest, either is right
            continue
        a = float(rng.uniform())
        expected = Slerp([0.0, 1.0], Rotation.from_quat([p, q]))(a).as_matrix()
        assert np.abs(quaternion_matrix(slerp(p, q, a)) - expected).max() < 1e-9
        assert _same_rotation(slerp(p, q, 0.0), p) < 1e-12
        assert _same_rotation(slerp(p, q, 1.0), q) < 1e-9
