"""The paper's selector (Algorithms 1 and 2) behind the :class:`~.base.Selector` interface.

``update(frame) -> Decision`` decides online, one frame at a time; ``run(frames)`` resets and
decides a whole sequence.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..frames import CameraModel, Frame
from .base import DebugImages, Decision, Reason, Selector, SelectorConfig
from .fused import PairKernel
from .metrics import to_gray
from .threshold import MomentumThreshold, ThresholdRule
from .window import frame_blurs


@dataclass(frozen=True, eq=False)
class Prepared:
    index: int
    gray: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    camera: CameraModel


def resized(
    rgb: np.ndarray, depth: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray]:
    """Colour by area averaging, depth by the nearest pixel, to ``camera``'s size."""
    size = (camera.width, camera.height)
    rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return rgb, cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT)


def prepare(frame: Frame, scale: float) -> Prepared:
    """A frame's gray image and depth (float32, contiguous) resized by ``scale`` with its camera."""
    rgb, depth, camera = frame.rgb, frame.depth, frame.camera
    if scale != 1.0:
        camera = camera.scaled(scale)
        rgb, depth = resized(rgb, depth, camera)
    return Prepared(
        frame.index, to_gray(rgb), np.ascontiguousarray(depth, np.float32), frame.pose, camera
    )


Forced = tuple[Reason, str] | None  # a reason to select whatever the error, and its figures


class AdaptiveSelector(Selector):
    """The paper's momentum-aware adaptive keyframe selector.

    ``keep_debug=True`` attaches :class:`DebugImages` to every decision (costs time and memory;
    meant for the Rerun recorder).
    """

    name = "adaptive"
    use_poses = True  # False: compare with the keyframe as it is (plain frame differencing)

    def __init__(self, config: SelectorConfig | None = None, keep_debug: bool = False) -> None:
        self.config = config or SelectorConfig()
        self.keep_debug = keep_debug
        self._kernel = PairKernel(self.config.alpha, self.config.beta)
        self._threshold = self._make_threshold()
        self._keyframe_time = 0
        self.reset()

    def _make_threshold(self) -> ThresholdRule:
        c = self.config
        return MomentumThreshold(c.theta0, c.theta_init, c.window, c.k, c.decay, c.decay_mode)

    def reset(self) -> None:
        self._costs: np.ndarray = np.empty(0, np.float32)
        self._keyframe: Prepared | None = None
        self._first_mask: np.ndarray | None = None
        self._threshold.reset()

    @property
    def mask(self) -> np.ndarray:
        """The valid mask M of the last update (all valid for the first frame); a view that the
        next update overwrites."""
        if self._first_mask is not None:
            return self._first_mask
        return self._kernel.mask

    def update(self, frame: Frame) -> Decision:
        cur = prepare(frame, self.config.scale)
        key = self._keyframe
        self._first_mask = None
        if key is None:
            self._keyframe = cur
            self._keyframe_time = frame.timestamp_ns
            self._first_mask = np.ones(cur.gray.shape, np.bool_)
            debug = None
            if self.keep_debug:
                full = np.ones(cur.gray.shape, np.bool_)
                debug = DebugImages(cur.gray, cur.gray, np.ones_like(cur.gray), full)
            nan = math.nan
            return Decision(
                frame.index,
                frame.timestamp_ns,
                True,
                None,
                0.0,
                0.0,
                0.0,
                nan,
                nan,
                nan,
                nan,
                0.0,
                1.0,
                Reason.FIRST,
                debug=debug,
            )

        view_pose = cur.pose if self.use_poses else key.pose  # no-warp ablation: identity
        mu, sq = frame_blurs(cur.gray)
        if self._costs.shape != cur.gray.shape:
            self._costs = np.empty(cur.gray.shape, np.float32)  # (the kernel's cost map: unused)
        k = self._kernel
        l1, ssim_sum, count = k.score(key.gray, key.depth, key.camera, key.pose, cur.gray, mu, sq,
                                      cur.camera, view_pose, self._costs)  # fmt: skip
        if count:
            photo, ssim = l1 / count, 1.0 - ssim_sum / count
        else:  # an empty mask: the paper's means over the whole image instead (the warp is 0
            # there, and the filled image is the current one: its SSIM with itself is 1)
            photo, ssim = float(np.abs(cur.gray).mean(dtype=np.float64)), 0.0
        ssim_map = k.ssim_map.copy() if self.keep_debug else None
        error = self.config.alpha * photo + self.config.beta * ssim
        mask_ratio = count / cur.gray.size
        forced = (Reason.NO_OVERLAP, "") if count == 0 else self._forced(frame, mask_ratio)
        selected, state = self._threshold.step(error, force=forced is not None)
        reason, detail = forced or ((Reason.ERROR if selected else Reason.BELOW), "")
        debug = self._debug(cur, ssim_map) if ssim_map is not None else None
        if selected:
            self._keyframe = cur
            self._keyframe_time = frame.timestamp_ns
        return Decision(
            frame.index,
            frame.timestamp_ns,
            bool(selected),
            key.index,
            float(error),
            float(photo),
            float(ssim),
            state.threshold,
            state.adaptive_threshold,
            state.window_mean,
            state.window_std,
            state.refractory,
            float(mask_ratio),
            reason,
            detail,
            debug,
        )

    def _forced(self, frame: Frame, mask_ratio: float) -> Forced:
        """A reason to select the frame whatever its error (subclasses add guards)."""
        return None

    def _debug(self, cur: Prepared, ssim_map: np.ndarray) -> DebugImages:
        k = self._kernel
        return DebugImages(cur.gray, k.warped.copy(), ssim_map, k.mask.copy())
