"""Pair scoring: the cost map of explaining one analysis frame from another (the paper's warp,
then ``alpha L1 + beta (1 - SSIM) / 2`` per pixel, :data:`UNSEEN` where the warp does not
reach), pair by pair (:class:`PairScorer`, pass 2) or many pairs split over threads
(:class:`BatchScorer`, pass 1); both call the one kernel of :mod:`..fused`.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ...frames import CameraModel
from ..fused import UNSEEN, PairKernel, Scratch, _score_pairs, split
from ..warp import relative_transforms
from ..window import HALF_TAPS
from .analysis import Small

Array = np.ndarray
_NO_SUMS = np.empty((0, 3))


@dataclass(frozen=True)
class PairResult:
    cost: float  # mean of the cost map
    photo: float  # mean L1 over the mask (NaN if empty)
    ssim: float  # 1 - mean SSIM over the mask (NaN if empty)
    mask_ratio: float


class PairScorer:
    """Cost maps of explaining one analysis frame from another (owns its buffers: ``warped``,
    ``mask`` and ``ssim_map`` are the last pair's images)."""

    def __init__(self, alpha: float, beta: float, uncovered: float) -> None:
        self.alpha, self.beta, self.uncovered = alpha, beta, uncovered
        self._kernel = PairKernel(alpha, beta)

    def _ray_tables(self, c: CameraModel) -> tuple[Array, Array]:
        return self._kernel.rays(c)

    def score(self, key: Small, cur: Small, out: Array) -> PairResult:
        """Writes the cost map of explaining ``cur`` from ``key`` into ``out``."""
        k = self._kernel
        l1, s_sum, n = k.score(key.gray, key.depth, key.camera, key.pose, cur.gray, cur.mu,
                               cur.sq, cur.camera, cur.pose, out)  # fmt: skip
        self.warped, self.mask, self.ssim_map = k.warped, k.mask, k.ssim_map
        nan = math.nan
        covered_cost = float(out.sum(dtype=np.float64)) - UNSEEN * (out.size - n)
        return PairResult(
            (covered_cost + self.uncovered * (out.size - n)) / out.size,
            l1 / n if n else nan,
            1.0 - s_sum / n if n else nan,
            n / cur.gray.size,
        )


class FrameWindow:
    """The last ``size`` analysis frames, stacked: frame ``n`` in slot ``n % size``. A frame's
    batch indexes the slots instead of stacking copies of its ~60 frames every frame."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.frames: list[Small | None] = [None] * size
        self.camera: CameraModel | None = None
        self.mixed = False  # frames of more than one camera model: scored pair by pair

    def put(self, n: int, f: Small) -> int:
        """Keeps ``f`` as frame ``n``; returns its slot."""
        k = n % self.size
        if self.camera is None:
            self.camera = f.camera
            stack = (self.size, *f.gray.shape)
            self.gray, self.depth = np.zeros(stack, np.float32), np.zeros(stack, np.float32)
            self.mu, self.sq = np.zeros(stack, np.float32), np.zeros(stack, np.float32)
            self.pose = np.tile(np.eye(4), (self.size, 1, 1))
        self.mixed = self.mixed or f.camera != self.camera
        self.frames[k] = f
        if not self.mixed:
            self.gray[k], self.depth[k], self.mu[k], self.sq[k] = f.gray, f.depth, f.mu, f.sq
            self.pose[k] = f.pose
        return k


class BatchScorer:
    """The cost maps of many pairs at once: :class:`PairScorer`'s arithmetic, one kernel call
    per thread per step for all of them (at the analysis scale the calls, not the pixels, were
    the cost), the pairs split over the threads numba may use here (:func:`~..fused.split`)."""

    def __init__(self, alpha: float, beta: float, uncovered: float) -> None:
        self.alpha, self.beta, self.uncovered = alpha, beta, uncovered
        self._single = PairScorer(alpha, beta, uncovered)  # for its ray tables
        self._scratch: list[Scratch] = []  # one a thread

    def maps(self, window: FrameWindow, pairs: list[tuple[int, int]]) -> Array | list[Array]:
        """Cost maps (flat, one per pair) of explaining the frame in slot ``j`` of ``window`` from
        the one in slot ``i``, for each ``(i, j)`` in ``pairs``."""
        c = window.camera
        assert c is not None, "an empty window"
        if window.mixed:  # more than one camera model: pair by pair, each the size of its target
            rows = []
            for i, j in pairs:
                key, cur = window.frames[i], window.frames[j]
                assert key is not None and cur is not None
                row = np.empty(cur.gray.shape, np.float32)
                self._single.score(key, cur, row)
                rows.append(row.reshape(-1))
            return rows
        h, w = window.gray.shape[1:]
        n = len(pairs)
        si = np.array([i for i, _ in pairs], np.int64)
        di = np.array([j for _, j in pairs], np.int64)
        Ts = relative_transforms(window.pose[si], window.pose[di])
        g = window.gray
        xr, yr = self._single._ray_tables(c)

        threads = max(1, min(numba.get_num_threads(), n))
        if self._scratch and self._scratch[0].mask.shape != (h, w):
            self._scratch = []
        while len(self._scratch) < threads:
            self._scratch.append(Scratch(h, w))

        out = np.empty((n, h, w), np.float32)
        flat, depth = g.reshape(len(g), -1), window.depth.reshape(len(g), -1)

        def part(k: int, first: int, last: int) -> None:
            _score_pairs(flat, depth, h, w, g, window.mu, window.sq, si, di, Ts, xr, yr, c.fx,
                         c.fy, c.cx, c.cy, HALF_TAPS, self.alpha, self.beta, first, last, out,
                         _NO_SUMS, *self._scratch[k].arrays())  # fmt: skip

        split(n, part, threads)
        return out.reshape(n, h * w)
