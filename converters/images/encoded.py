"""An image as a log carries it, before decoding: what every reader gives the decoders (the
ROS-like readers map each schema's message to it, :mod:`akfs_log.converters.roslike.messages`).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ImageMsg:
    stamp_ns: int
    frame_id: str
    encoding: str  # raw: ROS encoding; compressed: the format string (both lower case)
    compressed: bool
    width: int
    height: int
    step: int
    big_endian: bool
    data: bytes
    video: bool = False  # one access unit of a video stream (``encoding``: its format)
    # a video frame's decoded HxWx3 RGB, once :func:`.video.decoded_stream` has decoded it
    pixels: np.ndarray | None = field(default=None, compare=False, repr=False)
