"""Textures for the synthetic scenes: real photographs bundled in the scikit-image wheel.

Only images that ship inside the wheel are used (no downloads). Each becomes a 128x128 RGB tile,
lightly low-passed so that a tile seen from ~1 m is not aliased.

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from skimage import data

TEXTURE_SIZE = 128

# name -> (loader, RGB tint for grayscale photographs)
_SOURCES = {
    "brick": (data.brick, (1.0, 0.62, 0.48)),
    "grass": (data.grass, (0.55, 0.85, 0.45)),
    "gravel": (data.gravel, (0.85, 0.82, 0.78)),
    "astronaut": (data.astronaut, None),
    "coffee": (data.coffee, None),
    "chelsea": (data.chelsea, None),
    "rocket": (data.rocket, None),
    "camera": (data.camera, (0.8, 0.85, 1.0)),
}
TEXTURE_NAMES = tuple(_SOURCES)


def _tile(name: str) -> np.ndarray:
    loader, tint = _SOURCES[name]
    img = np.asarray(loader())
    if img.ndim == 2:
        assert tint is not None, f"gray texture {name} needs a tint"
        img = np.stack([img * t for t in tint], axis=-1)
    img = img[..., :3].astype(np.float32)
    side = min(img.shape[:2])
    img = img[:side, :side]
    img = cv2.resize(img, (TEXTURE_SIZE, TEXTURE_SIZE), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (3, 3), 0.6)
    return np.clip(img, 0, 255)


@lru_cache(maxsize=1)
def texture_atlas() -> np.ndarray:
    """All textures as one ``(n, 256, 256, 3)`` float32 array, in :data:`TEXTURE_NAMES` order."""
    atlas = np.stack([_tile(name) for name in TEXTURE_NAMES])
    atlas.setflags(write=False)
    return atlas


def texture_id(name: str) -> int:
    return TEXTURE_NAMES.index(name)
