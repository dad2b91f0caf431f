"""Forward warping of a keyframe into the current view (the paper's Algorithm 1, ``WarpFrame``).

Every keyframe pixel with valid depth (``MIN_DEPTH < z < MAX_DEPTH``) is back-projected with the
keyframe's intrinsics, moved by ``inv(pose_t) @ pose_k``, kept when in front of the camera
(``z' > MIN_DEPTH``), projected with the current intrinsics and rounded to the nearest pixel
(round half to even, as ``numpy.round``). A z-buffer resolves collisions: each target pixel takes
the source with the smallest transformed depth; exact ties go to the earliest source pixel in
row-major order.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

from ..frames import CameraModel
from ..jit import njit, prange

MIN_DEPTH = 1e-3
MAX_DEPTH = 1e4
Array = np.ndarray


def relative_transforms(poses_key: np.ndarray, poses_cur: np.ndarray) -> np.ndarray:
    """``inv(pose_cur) @ pose_key`` for stacked ``(n, 4, 4)`` poses: keyframe camera coordinates
    -> current camera coordinates. The inverse of a rigid pose is its transposed rotation and
    rotated, negated translation (no general matrix inverse)."""
    rot_t = poses_cur[:, :3, :3].transpose(0, 2, 1)
    inv = np.zeros_like(poses_cur, dtype=np.float64)
    inv[:, :3, :3] = rot_t
    inv[:, :3, 3] = (-rot_t @ poses_cur[:, :3, 3:4])[..., 0]
    inv[:, 3, 3] = 1.0
    out: np.ndarray = inv @ poses_key
    return out


def relative_transform(pose_key: np.ndarray, pose_cur: np.ndarray) -> np.ndarray:
    """:func:`relative_transforms` of one pair of 4x4 poses."""
    out: np.ndarray = relative_transforms(pose_key[None], pose_cur[None])[0]
    return out


@njit(cache=True, nogil=True, parallel=True)
def _project(
    depth: Array,
    xr: Array,
    yr: Array,
    T: Array,
    fx_t: float,
    fy_t: float,
    cx_t: float,
    cy_t: float,
    h_out: int,
    w_out: int,
    target: Array,
    ztarget: Array,
) -> None:
    """Pass 1 (parallel over rows): the target pixel (linear index, -1 = none) and transformed
    depth of every source pixel."""
    h, w = depth.shape
    t00, t01, t02, t03 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    t10, t11, t12, t13 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    t20, t21, t22, t23 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    wf = np.float64(w_out)
    hf = np.float64(h_out)
    for v in prange(h):
        yv = yr[v]
        for u in range(w):
            i = v * w + u
            target[i] = -1
            z = np.float64(depth[v, u])
            if not (z > MIN_DEPTH and z < MAX_DEPTH):  # also rejects NaN
                continue
            x = xr[u] * z
            y = yv * z
            zt = t20 * x + t21 * y + t22 * z + t23
            if not zt > MIN_DEPTH:
                continue
            inv_z = 1.0 / zt
            uf = np.rint(fx_t * (t00 * x + t01 * y + t02 * z + t03) * inv_z + cx_t)
            vf = np.rint(fy_t * (t10 * x + t11 * y + t12 * z + t13) * inv_z + cy_t)
            if uf >= 0.0 and uf < wf and vf >= 0.0 and vf < hf:
                target[i] = np.int64(vf) * w_out + np.int64(uf)
                ztarget[i] = zt


@njit(cache=True, nogil=True)
def _scatter(src: Array, target: Array, ztarget: Array, out: Array, zbuf: Array) -> None:
    """Pass 2 (serial, source order): z-buffered scatter of the flat ``src`` into the flat
    ``out`` and ``zbuf``; strict ``<`` keeps the earliest source among exact ties. (Flat arrays
    and plain loops: ``ravel`` or a slice assignment here cost a fresh install seconds of
    compiling.)"""
    for i in range(out.size):
        out[i] = 0.0
        zbuf[i] = np.inf
    for i in range(target.size):
        j = target[i]
        if j >= 0:
            z = ztarget[i]
            if z < zbuf[j]:
                zbuf[j] = z
                out[j] = src[i]


@njit(cache=True, nogil=True, parallel=True)
def _mask_from_zbuf(zbuf: Array, mask: Array) -> int:
    zb = zbuf.ravel()
    m = mask.ravel()
    count = 0
    for i in prange(zb.size):
        valid = zb[i] < np.inf
        m[i] = valid
        count += valid
    return count


class Warper:
    """Reusable forward warper; owns its output buffers so the hot loop allocates nothing."""

    def __init__(self) -> None:
        self._shape: tuple[int, int] | None = None
        self._src_size = -1
        self._rays: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}

    def _buffers(self, shape: tuple[int, int], src_size: int) -> None:
        if self._shape != shape:
            self.warped = np.zeros(shape, np.float32)
            self.zbuf = np.empty(shape, np.float64)
            self.mask = np.zeros(shape, np.bool_)
            self._shape = shape
        if self._src_size != src_size:
            self._target = np.empty(src_size, np.int64)
            self._ztarget = np.empty(src_size, np.float64)
            self._src_size = src_size

    def _ray_tables(self, cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
        """Per-column ``(u - cx) / fx`` and per-row ``(v - cy) / fy`` of a camera (cached)."""
        key = (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        rays = self._rays.get(key)
        if rays is None:
            rays = (
                (np.arange(cam.width) - cam.cx) / cam.fx,
                (np.arange(cam.height) - cam.cy) / cam.fy,
            )
            self._rays = {key: rays}
        return rays

    def warp(
        self,
        src: np.ndarray,
        depth: np.ndarray,
        cam_key: CameraModel,
        pose_key: np.ndarray,
        cam_cur: CameraModel,
        pose_cur: np.ndarray,
    ) -> int:
        """Warp ``src`` (keyframe image) into the current view; returns ``|M|``.

        The results are in ``self.warped`` (0 where invalid), ``self.mask`` and ``self.zbuf``;
        they are overwritten by the next call.
        """
        if src.shape != depth.shape:  # the kernels index one by the other, unchecked
            raise ValueError(f"image {src.shape} and depth {depth.shape} differ in shape")
        self._buffers((cam_cur.height, cam_cur.width), depth.size)
        xr, yr = self._ray_tables(cam_key)
        T = relative_transform(pose_key, pose_cur)
        _project(
            depth,
            xr,
            yr,
            T,
            cam_cur.fx,
            cam_cur.fy,
            cam_cur.cx,
            cam_cur.cy,
            cam_cur.height,
            cam_cur.width,
            self._target,
            self._ztarget,
        )
        _scatter(src.reshape(-1), self._target, self._ztarget, self.warped.reshape(-1),
                 self.zbuf.reshape(-1))  # fmt: skip
        return _mask_from_zbuf(self.zbuf, self.mask)
