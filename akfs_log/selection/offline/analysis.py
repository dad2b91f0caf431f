"""Frames at the analysis scale (64 px wide by default): what the offline strategy scores, in
pass 1 and pass 2 alike, and what pass 1 keeps of a frame for pass 2 (:func:`analysis_frame`).

May import the frame model, the online selector's frame preparation and the pair kernel's
frame blurs; no kernels here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from ...frames import CameraModel, Frame
from ..selector import prepare, resized
from ..window import frame_blurs

Array = np.ndarray


@dataclass(frozen=True, eq=False)
class Small:
    """A frame at the analysis scale, with the blurs of its own SSIM statistics."""

    gray: Array
    depth: Array
    pose: Array
    camera: CameraModel
    mu: Array  # blurred (gray - 0.5)
    sq: Array  # blurred (gray - 0.5)^2


def laplacian_variance(frame: Frame, width: int = 320) -> float:
    """Sharpness: the variance of the Laplacian of the gray image at most ``width`` wide (motion
    blur lowers it)."""
    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    if gray.shape[1] > width:
        size = (width, round(gray.shape[0] * width / gray.shape[1]))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


def analysis_scale(camera: CameraModel, width: int) -> float:
    return min(1.0, width / camera.width)


def analysis_frame(frame: Frame, width: int) -> Frame:
    """``frame`` reduced to the analysis scale as :func:`small` reduces it (same resizes), without
    the source's encoded images: what pass 2 needs of it, a few KB instead of a few MB.
    ``small(analysis_frame(f, w), w)`` equals ``small(f, w)``: the reduced camera is ``w`` wide,
    so the analysis scale of the reduced frame is 1 and nothing is resized twice."""
    scale = analysis_scale(frame.camera, width)
    rgb, depth, camera = frame.rgb, frame.depth, frame.camera
    if scale != 1.0:
        camera = camera.scaled(scale)
        rgb, depth = resized(rgb, depth, camera)
    source = frame.source
    if source is not None:
        source = dataclasses.replace(source, rgb_encoded=None, depth_units=None)
    return dataclasses.replace(frame, rgb=rgb, depth=depth, camera=camera, source=source)


def small(frame: Frame, width: int) -> Small:
    p = prepare(frame, analysis_scale(frame.camera, width))
    mu, sq = frame_blurs(p.gray)
    return Small(p.gray, p.depth, p.pose, p.camera, mu, sq)
