"""What an MCAP's summary tells without reading a chunk: each channel's first and last log time
from the message indexes. The MCAP reader uses it for topic rates, and so does rosbag2's reader
for its MCAP storage files.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.summary import Summary

from .mcap_records import message_index_at

Spans = dict[int, tuple[int, int]]  # channel id: (first, last) log time


def channel_spans(f: IO[bytes], summary: Summary) -> Spans | None:
    """Each channel's first and last log time, from the message indexes (no chunk is read);
    None where they cannot tell (a chunk without them, or a damaged one): each topic's rate
    is then over the whole log's span."""
    spans: Spans = {}
    try:
        for chunk in summary.chunk_indexes:
            if not chunk.message_index_offsets:
                return None
            for channel, offset in chunk.message_index_offsets.items():
                index = message_index_at(f, offset, chunk.message_index_length)
                if not index.records:
                    continue
                times = [t for t, _ in index.records]
                lo, hi = min(times), max(times)
                first, last = spans.get(channel, (lo, hi))
                spans[channel] = (min(first, lo), max(last, hi))
    except (EOFError, ValueError, struct.error, McapError):  # a damaged index tells nothing
        return None
    return spans


def topic_spans(path: Path) -> dict[str, tuple[int, int]] | None:
    """Each topic's first and last log time in the MCAP at ``path`` (a rosbag2 folder's storage
    file), a topic its message indexes miss over the whole file's span; None where the file
    has no summary to tell (its rosbag2 reader takes the whole bag's span then)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                return None
            spans = channel_spans(f, summary) or {}
    except Exception:  # (damage of any kind: rosbags says what it is when it reads the file)
        return None
    stats = summary.statistics
    whole = (stats.message_start_time, stats.message_end_time)
    found = {ch.topic: spans.get(cid, whole) for cid, ch in summary.channels.items()}
    return {topic: span for topic, span in found.items() if span[1]}
