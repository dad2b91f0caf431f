"""Colour and depth images paired by header stamp, as a ROS-like log's frames are made: the
nearest depth within ``max_time_diff`` of each colour image, each message used once, in bounded
memory (a pending message is decided as soon as no later message can match it better).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from akfs_log.errors import InputError

from ..images.encoded import ImageMsg

Pair = tuple[tuple[int, ImageMsg], tuple[int, ImageMsg]]  # (log time, image): colour, depth
Skip = Callable[..., None]  # (reason, rgb topic, rgb log time, stamp): a frame not yielded


def pair_images(
    images: Iterable[tuple[str, int, ImageMsg]],
    rgb_topic: str,
    max_diff: int,
    skip: Skip,
    where: Path,
    stamps: dict[str, list[int]],
) -> Iterator[Pair]:
    """The pairs of ``images`` (``(topic, log time, image)`` of the colour topic ``rgb_topic``
    and one depth topic, in log order); ``stamps[topic]`` counts each topic's first and last
    stamp and its images. A stamp that repeats or goes back is an InputError."""
    rgb_pending: deque = deque()
    depth_pending: deque = deque()
    last_depth: int | None = None
    last_rgb: int | None = None
    for topic, log_time, img in images:
        seen = stamps[topic]
        seen[0], seen[1], seen[2] = (
            seen[0] if seen[2] else img.stamp_ns,
            img.stamp_ns,
            seen[2] + 1,
        )
        previous = last_rgb if topic == rgb_topic else last_depth
        if previous is not None and img.stamp_ns <= previous:
            kind = "duplicate" if img.stamp_ns == previous else "earlier"
            raise InputError(
                f"{where} {topic} at log time {log_time}: header stamp "
                f"{img.stamp_ns} is {kind} than the previous image's ({previous})"
            )
        if topic == rgb_topic:
            last_rgb = img.stamp_ns
            rgb_pending.append((log_time, img))
        else:
            last_depth = img.stamp_ns
            depth_pending.append((log_time, img))
        yield from _match(rgb_pending, depth_pending, max_diff, last_depth, False, skip, rgb_topic)
    yield from _match(rgb_pending, depth_pending, max_diff, last_depth, True, skip, rgb_topic)


def _match(rgb_pending, depth_pending, max_diff, last_depth, final, skip, rgb_topic):
    while rgb_pending:
        _, rgb = rgb_pending[0]
        if not final and (last_depth is None or last_depth <= rgb.stamp_ns + max_diff):
            return  # a better depth may still come
        while depth_pending and depth_pending[0][1].stamp_ns < rgb.stamp_ns - max_diff:
            depth_pending.popleft()
            skip("depth without rgb")
        best = None
        for k, (_, d) in enumerate(depth_pending):
            diff = abs(d.stamp_ns - rgb.stamp_ns)
            if diff <= max_diff and (best is None or diff < best[0]):
                best = (diff, k)
            if d.stamp_ns > rgb.stamp_ns + max_diff:
                break
        rgb_item = rgb_pending.popleft()
        if best is None:
            skip("rgb without depth", rgb_topic, rgb_item[0], rgb.stamp_ns)
            continue
        depth_item = depth_pending[best[1]]
        del depth_pending[best[1]]
        yield rgb_item, depth_item


def rates(stamps: dict[str, list[int]]) -> dict[str, float]:
    """Each topic's rate (Hz) by the stamps :func:`pair_images` counted."""
    return {
        topic: (count - 1) * 1e9 / (last - first)
        for topic, (first, last, count) in stamps.items()
        if count > 1 and last > first
    }
