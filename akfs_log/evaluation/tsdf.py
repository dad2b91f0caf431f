"""Reconstruction check: TSDF fusion of the kept frames (Open3D's tensor ``VoxelBlockGrid``) and
its surface against a reference (docs/EVALUATION.md).

The paper trains reconstruction networks on the selected frames; a standard fusion stands in for
them here. Open3D is an extra (``pip install 'akfs-log[eval]'``); without it these metrics are
left out with a warning. Open3D 0.20's legacy ``ScalableTSDFVolume`` returned empty volumes with
numpy 2.4 on this project's machine, so only the tensor API is used.

May import synthetic, selection, converters and the frame model; matplotlib and open3d lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .. import optional
from ..frames import Frame

log = logging.getLogger("akfs_log")

VOXEL = 0.02  # m, the TSDF voxel
TRUNCATION = 4.0  # voxels
DEPTH_MAX = 6.0  # m
THRESHOLD = 0.02  # m, the F-score distance (the paper's 2 cm)
WEIGHT = 0.5  # extraction keeps voxels of weight > this: one observation is enough
CAP = 0.1  # m: distances are capped here (5x the threshold; far misses cost the same)
_warned = False


def missing(exc: ImportError) -> str:
    """Why ``import open3d`` failed, and what to do (:func:`akfs_log.optional.missing`)."""
    return optional.missing(exc, "eval")


def open3d() -> Any | None:
    """The ``open3d`` module, or None (warned about once, with what is missing) when it cannot
    be imported."""
    global _warned
    o3d, why = optional.open3d("eval")
    if o3d is None and not _warned:
        log.warning("TSDF metrics left out: %s", why)
        _warned = True
    return o3d


def fuse(frames: Sequence[Frame], voxel: float = VOXEL) -> np.ndarray | None:
    """The surface points of the TSDF fusion of ``frames`` (depth only), or None without Open3D."""
    o3d = open3d()
    if o3d is None:
        return None
    core = o3d.core
    device = core.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(core.float32, core.float32),
        attr_channels=((1), (1)),
        voxel_size=voxel,
        block_resolution=8,
        block_count=20000,
        device=device,
    )
    for frame in frames:
        c = frame.camera
        intrinsic = core.Tensor(c.K, core.float64)
        extrinsic = core.Tensor(np.linalg.inv(frame.pose), core.float64)  # world -> camera
        depth = o3d.t.geometry.Image(core.Tensor(np.nan_to_num(frame.depth).astype(np.float32)))
        blocks = grid.compute_unique_block_coordinates(
            depth, intrinsic, extrinsic, 1.0, DEPTH_MAX, trunc_voxel_multiplier=TRUNCATION
        )
        grid.integrate(
            blocks, depth, intrinsic, extrinsic, 1.0, DEPTH_MAX, trunc_voxel_multiplier=TRUNCATION
        )
    try:  # every voxel observed at least once: the surface the kept frames saw
        cloud = grid.extract_point_cloud(weight_threshold=WEIGHT)
    except RuntimeError:  # Open3D 0.20 raises instead of returning an empty cloud
        return np.zeros((0, 3))
    points: np.ndarray = cloud.point.positions.numpy()
    return points.astype(np.float64)


def downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per ``voxel`` cell (the first)."""
    if not len(points):
        return points
    cells = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]


class Reference:
    """A reference surface (ground truth, or the all-frames fusion) and its k-d tree."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.tree = cKDTree(points)


def surface_metrics(
    points: np.ndarray | None, reference: Reference | None, threshold: float = THRESHOLD
) -> dict[str, float]:
    """Accuracy (mean distance reconstruction -> reference), completeness (reference ->
    reconstruction), Chamfer (their mean), all capped at ``CAP``; precision, recall and F-score
    at ``threshold``."""
    nan = float("nan")
    keys = ("accuracy", "completeness", "chamfer", "precision", "recall", "fscore")
    if points is None or reference is None:
        return dict.fromkeys(keys, nan)
    if not len(points):
        return {"accuracy": nan, "completeness": nan, "chamfer": nan, "precision": 0.0,
                "recall": 0.0, "fscore": 0.0}  # fmt: skip
    d_acc, _ = reference.tree.query(points, distance_upper_bound=CAP, workers=-1)
    d_comp, _ = cKDTree(points).query(reference.points, distance_upper_bound=CAP, workers=-1)
    d_acc = np.minimum(d_acc, CAP)  # the query gives inf beyond its bound
    d_comp = np.minimum(d_comp, CAP)
    precision = float(np.mean(d_acc < threshold))
    recall = float(np.mean(d_comp < threshold))
    total = precision + recall
    return {
        "accuracy": float(d_acc.mean()),
        "completeness": float(d_comp.mean()),
        "chamfer": float((d_acc.mean() + d_comp.mean()) / 2),
        "precision": precision,
        "recall": recall,
        "fscore": 2 * precision * recall / total if total > 0 else 0.0,
    }
