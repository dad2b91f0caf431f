"""The selection pass of ``process``: every frame through the selector, each decision recorded
(:class:`~akfs_log.sinks.annotations.FrameRecord`) with its mask PNG spooled to a file, so that
the copy can write the annotations without holding a frame in memory.

Imports the selection interface, the sinks' record type and frame writer, and the app's
prefetching; it writes no output file itself.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO

import cv2
import numpy as np

from ..converters import FrameSource
from ..errors import ProcessingError
from ..frames import Frame
from ..jit import numba
from ..progress import Progress
from ..selection.base import Decision, OfflineSelector, Selector
from ..sinks.annotations import NO_INDEX, FrameRecord
from ..sinks.mcap_frames import DEPTH_TOPIC, RGB_TOPIC, FrameMcapWriter
from .select import prefetch

_MASK_PNG = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_NONE,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_RLE,
]


def _mask_png(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", mask.view(np.uint8) * 255, _MASK_PNG)
    if not ok:
        raise ProcessingError("mask PNG encoding failed")
    return buf.tobytes()


Observer = Callable[[Frame, Decision, int], None]  # frame, decision, colour log time


def select_frames(
    source: FrameSource,
    frames: Iterable[Frame] | None,
    selector: Selector,
    spool: IO[bytes],
    converted: FrameMcapWriter | None,
    progress: Progress,
    observe: Observer | None = None,
) -> list[FrameRecord]:
    """The selection loop of ``process``: a record of every frame's decision (and of every colour
    message skipped before selection), sorted by colour log time, its mask PNG in ``spool``;
    ``converted`` (a folder's input) gets every frame meanwhile. Frames are read and decoded
    ahead in one helper thread and mask PNGs encoded in another, so that both overlap with the
    selector."""
    records: list[FrameRecord] = []
    # an offline plan's dropped frames whose cost their next keyframe settles
    unsettled: dict[int, FrameRecord] | None = {} if isinstance(selector, OfflineSelector) else None
    pending: deque[tuple[FrameRecord, Future[bytes]]] = deque()  # oldest first

    def spool_done(wait: bool) -> None:
        while pending and (wait or pending[0][1].done()):
            record, future = pending.popleft()
            png = future.result()
            record.mask_at = (spool.tell(), len(png))
            spool.write(png)

    # One core decodes ahead; the selector's parallel loops get the others. On 2 cores a serial
    # selector beside the decode thread is ~5 % faster than both fighting over the two.
    threads = numba.get_num_threads()
    numba.set_num_threads(max(1, threads - 1))  # this thread's setting only
    try:
        with ThreadPoolExecutor(1, thread_name_prefix="akfs-mask") as encoder:
            for frame, decision in selector.decisions(prefetch(frames or source)):
                if converted is not None:
                    converted.write(frame)
                record = _frame_record(frame, decision, converted is not None)
                records.append(record)
                if unsettled is not None:
                    _settle(unsettled, record, decision, spool)
                if observe is not None:
                    observe(frame, decision, record.rgb_log)
                mask = selector.mask
                if mask is not None:  # strategies that do not warp have no mask to annotate
                    pending.append((record, encoder.submit(_mask_png, mask.copy())))
                spool_done(wait=len(pending) > 8)
                progress.step(keyframe=decision.is_keyframe)
            spool_done(wait=True)
    finally:
        numba.set_num_threads(threads)
    for topic, log_time, stamp, reason in source.skipped_frames:
        if converted is not None:
            topic = RGB_TOPIC
        records.append(
            FrameRecord(
                NO_INDEX,
                stamp if stamp is not None else log_time,
                topic,
                log_time,
                None,
                None,
                None,
                f"skipped: {reason}",
            )
        )
    records.sort(key=lambda r: r.rgb_log)
    return records


def _settle(
    unsettled: dict[int, FrameRecord], record: FrameRecord, d: Decision, spool: IO[bytes]
) -> None:
    """The plan costs ``d`` settles go to their frames' records, each changed region's mask PNG
    to ``spool``; ``record`` waits for its own if ``d`` does not settle it."""
    unsettled[d.frame_index] = record
    after = d.frame_index if d.is_keyframe else None
    for item in d.costs:
        settled = unsettled.pop(item.frame_index, None)
        if settled is None:
            continue
        settled.settle(item.cost, after if item.frame_index != d.frame_index else None, item.change)
        if item.region is not None and item.region.any():
            png = _mask_png(item.region)
            settled.change_at = (spool.tell(), len(png))
            spool.write(png)


def _frame_record(frame, decision: Decision, converted: bool) -> FrameRecord:
    src = frame.source
    rgb_log = src.rgb_log_time if src.rgb_log_time is not None else frame.timestamp_ns
    if converted:  # the temporary MCAP's topics (see mcap_frames)
        topics = (RGB_TOPIC, DEPTH_TOPIC)
    else:
        topics = (src.rgb_topic, src.depth_topic)
    return FrameRecord(
        frame.index,
        frame.timestamp_ns,
        topics[0],
        rgb_log,
        topics[1],
        src.depth_log_time,
        decision,
        decision.reason_text,
        frame.pose.copy() if decision.is_keyframe else None,
    )
