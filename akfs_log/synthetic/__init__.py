"""Synthetic RGB-D scenes with ground truth (ray-cast rooms along scripted or real trajectories).

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from .scene import RenderedFrame, Renderer, Scene, kinect_camera, kinect_sigma
from .scenes import SCENES, SUITE, build_scene


def render_frames(
    name: str,
    frames: int | None = None,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    noise: bool = True,
    motion_blur: bool = False,
    **options,
):
    """Iterate the :class:`RenderedFrame` s of a named scene (each carries a ``Frame``)."""
    scene = build_scene(name, frames, **options)
    return Renderer(scene, kinect_camera(*size), seed=seed, noise=noise, motion_blur=motion_blur)


__all__ = [
    "SCENES",
    "SUITE",
    "RenderedFrame",
    "Renderer",
    "Scene",
    "build_scene",
    "kinect_camera",
    "kinect_sigma",
    "render_frames",
]
