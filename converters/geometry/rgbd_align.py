"""One RGB-D alignment that repeats itself exactly: Open3D's multi-scale hybrid odometry (the
photometric and depth terms of ``o3d.t.pipelines.odometry``), with its image pyramid built here.

Why not ``rgbd_odometry_multi_scale`` itself: it builds the intensity pyramid with
``Image.PyrDown``, whose Gaussian blur is Intel IPP's, and IPP's result depends on where
``malloc`` put the image (measured with Open3D 0.20 on an AMD EPYC: two results, by the output
address mod 32, one float32 ulp apart in about 1 % of the pixels). The tracker amplifies those
ulps: two runs of the same log ended centimetres apart. Here the blur is OpenCV's (the same
5x5 kernel of sigma 1, replicated border), the depth pyramid is Open3D's ``PyrDownDepth`` in
NumPy (Open3D does not bind it), and the levels are iterated as Open3D's
``RGBDOdometryMultiScaleHybrid`` does, each iteration Open3D's own
``compute_odometry_result_hybrid``. Everything else it does is Open3D's and addresses nothing.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

# PyrDownDepth's 5-tap Gaussian, by distance from the centre (Open3D's ImageImpl.h)
_DEPTH_TAPS = np.array([0.375, 0.25, 0.0625], np.float32)


@dataclass
class Level:
    """One pyramid level of one frame, as Open3D tensors: what the hybrid odometry reads of a
    source (depth, intensity, vertex map) and of a target (depth, intensity, gradients)."""

    depth: Any
    intensity: Any
    intensity_dx: Any
    intensity_dy: Any
    depth_dx: Any
    depth_dy: Any
    vertex: Any
    intrinsics: Any


def pyrdown_depth(depth: np.ndarray, diff: float) -> np.ndarray:
    """Open3D's ``Image::PyrDownDepth(diff, NaN)`` of an HxW float32 depth (NaN invalid): each
    pixel (y, x) of the half-size result is the Gaussian-weighted mean of the 5x5 window around
    (2y, 2x), over the neighbours within ``diff`` of that centre, summed in float32 in the same
    order as Open3D's kernel; NaN where the centre is. The window is cut at the borders."""
    rows, cols = depth.shape[0] // 2, depth.shape[1] // 2
    padded = np.pad(depth.astype(np.float32), 2, constant_values=np.nan)
    centre = depth[0 : 2 * rows : 2, 0 : 2 * cols : 2]
    v_sum = np.zeros((rows, cols), np.float32)
    w_sum = np.zeros((rows, cols), np.float32)
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            v = padded[2 + dy : 2 + dy + 2 * rows : 2, 2 + dx : 2 + dx + 2 * cols : 2]
            with np.errstate(invalid="ignore"):
                near = np.abs(v - centre) < np.float32(diff)  # NaN on either side: False
            w = _DEPTH_TAPS[abs(dx)] * _DEPTH_TAPS[abs(dy)]
            v_sum += np.where(near, w * v, np.float32(0))
            w_sum += np.where(near, w, np.float32(0))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(w_sum == 0, np.float32(np.nan), v_sum / w_sum)
    return np.ascontiguousarray(out, np.float32)


def pyrdown_intensity(o3d: Any, intensity: np.ndarray) -> Any:
    """Open3D's ``Image::PyrDown`` of an HxW float32 image (a 5x5 Gaussian of sigma 1 with the
    border replicated, then every other pixel by Open3D's nearest-neighbour resize), the blur by
    OpenCV: the same values to within an ulp, the same ones every time."""
    blurred = cv2.GaussianBlur(intensity, (5, 5), 1.0, borderType=cv2.BORDER_REPLICATE)
    image = o3d.t.geometry.Image(np.ascontiguousarray(blurred[..., None]))
    return image.resize(0.5, o3d.t.geometry.InterpType.Nearest)


def pyramid(
    o3d: Any,
    color: np.ndarray,
    metres: np.ndarray,
    K: np.ndarray,
    levels: int,
    depth_max: float,
    params: Any,
) -> list[Level]:
    """The ``levels`` pyramid levels of one frame (HxWx3 float32 colour in [0, 1], HxW float32
    depth in metres, 0 invalid), coarsest first, as ``rgbd_odometry_multi_scale`` builds them
    with a depth scale of 1: depth at or beyond ``depth_max``, or at 0, is invalid (NaN)."""
    image = o3d.t.geometry.Image
    nan = float("nan")
    depth = image(np.ascontiguousarray(metres[..., None])).clip_transform(1.0, 0.0, depth_max, nan)
    intensity = image(np.ascontiguousarray(color)).rgb_to_gray()
    intrinsics = np.array(K, np.float64)
    out = []
    for number in range(levels):
        k = o3d.core.Tensor(intrinsics, o3d.core.float64)
        dx, dy = intensity.filter_sobel()
        depth_dx, depth_dy = depth.filter_sobel()
        vertex = depth.create_vertex_map(k, nan)
        out.append(
            Level(
                depth.as_tensor(),
                intensity.as_tensor(),
                dx.as_tensor(),
                dy.as_tensor(),
                depth_dx.as_tensor(),
                depth_dy.as_tensor(),
                vertex.as_tensor(),
                k,
            )
        )
        if number != levels - 1:
            half = pyrdown_depth(depth.as_tensor().numpy()[..., 0], 2 * params.depth_outlier_trunc)
            depth = image(half[..., None])
            intensity = pyrdown_intensity(o3d, intensity.as_tensor().numpy()[..., 0])
            intrinsics = intrinsics / 2
            intrinsics[2, 2] = 1.0
    return out[::-1]


def _changed(before: float, after: float) -> float:
    """|before - after| / before, as Open3D's C++ computes it (inf or NaN when before is 0)."""
    if before == 0:
        return math.inf if after != before else math.nan
    return abs(before - after) / before


def align(
    o3d: Any,
    source: Sequence[Level],
    target: Sequence[Level],
    guess: np.ndarray,
    criteria: Sequence[Any],
    params: Any,
) -> tuple[np.ndarray, float]:
    """``(T_target_source, fitness)`` from ``guess``: the iterations of Open3D's
    ``RGBDOdometryMultiScaleHybrid`` over the levels (coarsest first), each level until
    ``criteria``'s iterations run out or neither fitness nor inlier RMSE changes by more than its
    relative tolerance. Raises RuntimeError where Open3D does (nothing to align on)."""
    solve = o3d.t.pipelines.odometry.compute_odometry_result_hybrid
    trans = np.array(guess, np.float64)
    rmse, fitness = 0.0, 1.0
    for src, tgt, stop in zip(source, target, criteria, strict=True):
        for _ in range(stop.max_iteration):
            step = solve(
                src.depth,
                tgt.depth,
                src.intensity,
                tgt.intensity,
                tgt.depth_dx,
                tgt.depth_dy,
                tgt.intensity_dx,
                tgt.intensity_dy,
                src.vertex,
                src.intrinsics,
                o3d.core.Tensor(trans, o3d.core.float64),
                params.depth_outlier_trunc,
                params.depth_huber_delta,
                params.intensity_huber_delta,
            )
            trans = step.transformation.numpy() @ trans
            if (
                _changed(fitness, step.fitness) < stop.relative_fitness
                and _changed(rmse, step.inlier_rmse) < stop.relative_rmse
            ):
                break
            rmse, fitness = step.inlier_rmse, step.fitness
    return trans, fitness
