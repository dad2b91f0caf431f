"""The interface every converter implements: an iterable of Frames that knows a little more;
and what a ROS-like format module provides (:class:`LogReader`, :class:`TopicInfo`).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import errno
import os
import stat
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC
from pathlib import Path
from typing import IO, Any, TypeVar

from akfs_log.errors import InputError
from akfs_log.frames import CameraModel, Frame

T = TypeVar("T")
_KINDS = {stat.S_IFIFO: "FIFO", stat.S_IFCHR: "character device", stat.S_IFBLK: "block device",
          stat.S_IFSOCK: "socket", stat.S_IFDIR: "folder"}  # fmt: skip


def open_regular(path: Path, where: object = None) -> IO[bytes]:
    """``path`` opened for reading if it is a regular file (after symlinks); a FIFO, device or
    socket is refused without blocking on it (it could wait forever, or never end: /dev/zero).
    ``where`` names the input in the message (default: the path)."""
    head = f"{where}: {path}" if where is not None and str(where) != str(path) else f"{path}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"{head}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{head} is a folder, not a file") from None
    except OSError as exc:
        raise InputError(f"{head}: cannot read it: {exc.strerror}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = _KINDS.get(stat.S_IFMT(mode), "special file")
        raise InputError(f"{head} is a {kind}, not a regular file; refusing to read it")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def not_there(path: Path) -> InputError:
    """Why an input ``path`` that does not exist as a file or folder cannot be read: missing, a
    link to nothing, a loop of links, or a folder on its way that cannot be entered."""
    try:
        os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            return InputError(
                f"{path}: a symbolic link to {os.readlink(path)}, which does not exist"
            )
        return InputError(f"{path}: no such file or folder")
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return InputError(f"{path}: a loop of symbolic links (each points on to the next)")
        return InputError(f"{path}: cannot read it: {exc.strerror}")
    return InputError(f"{path}: no such file or folder")  # (gone while it was looked at)


DECODE_THREADS = 2  # PNG/JPEG decoding and zlib release the GIL: both cores decode


def decoded_in_order(
    jobs: Iterable[Callable[[], T]], threads: int | None = None, ahead: int = 4
) -> Iterator[T]:
    """Runs ``jobs`` (a frame's decoding each) on ``threads`` threads (:data:`DECODE_THREADS`),
    at most ``ahead`` in flight (bounded memory), and yields their results in the order of
    ``jobs``; an error in a job is raised here, in its turn. Closing the iterator early cancels
    what has not started."""
    from concurrent.futures import Future, ThreadPoolExecutor

    threads = threads or DECODE_THREADS

    pending: deque[Future[T]] = deque()
    with ThreadPoolExecutor(threads, thread_name_prefix="akfs-decode") as pool:
        try:
            for job in jobs:
                pending.append(pool.submit(job))
                if len(pending) >= ahead:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for future in pending:
                future.cancel()


class FrameSource:
    """Iterate to get :class:`Frame` s in time order; streaming, memory does not grow with length.

    :meth:`length` is an upper bound of the frames (the paired colour images, before poses are
    checked), for progress bars; ``skipped`` counts frames left out, by reason, and
    ``skipped_frames`` lists those with a colour message; :meth:`describe` is what ``inspect``
    prints.
    """

    format_name = "unknown"
    world_frame = "world"
    # frames at most this wide, if the reader can decode smaller (the offline analysis's scale:
    # a JPEG in the DCT); one that cannot ignores it, and the analysis reduces full frames itself
    reduced_width: int | None = None
    # only the frames with these colour log times are wanted (export: the keyframes); a reader
    # may leave the others out, undecoded (None: every frame)
    wanted_rgb_log_times: frozenset[int] | None = None
    _skipped: Counter[str]  # set by _reset_skips(), which every source's __init__ calls

    def _reset_skips(self) -> None:
        self._skipped: Counter[str] = Counter()
        # (colour topic or file, colour log time, stamp or None, reason)
        self.skipped_frames: list[tuple[str | None, int, int | None, str]] = []

    def _skip(
        self,
        reason: str,
        rgb_topic: str | None = None,
        rgb_log_time: int | None = None,
        stamp_ns: int | None = None,
    ) -> None:
        """Counts a frame that cannot be yielded; one with a colour message is also listed as
        ``(rgb topic, rgb log time, stamp, reason)`` so that writers can still annotate it."""
        self._skipped[reason] += 1
        if rgb_log_time is not None:
            self.skipped_frames.append((rgb_topic, rgb_log_time, stamp_ns, reason))

    def __iter__(self) -> Iterator[Frame]:
        raise NotImplementedError

    def length(self) -> int | None:
        """At most this many frames will be yielded (None: unknown)."""
        return None

    def pose_span(self) -> tuple[int, int] | None:
        """The stamps (ns) the poses cover, where the source can tell (None: it cannot)."""
        return None

    def nothing_usable(self, where: object) -> InputError:
        """The error of a run in which no frame could be used: the reasons, and where images
        had no pose, the image stamps beside the poses' (a clock mismatch shows)."""
        from datetime import datetime

        def iso(ns: int) -> str:
            try:
                return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="seconds")
            except (ValueError, OverflowError, OSError):  # beyond the years a datetime holds
                return f"{ns} ns"

        reasons = ", ".join(f"{r}: {n}" for r, n in self._skipped.most_common()) or "no frames"
        text = f"{where}: no usable frame ({reasons})"
        stamps = [s for _, _, s, r in self.skipped_frames if s is not None and "pose" in r]
        span = self.pose_span()
        if stamps and span is not None:
            text += (
                f"; the colour images are stamped {iso(min(stamps))} to {iso(max(stamps))}, the "
                f"poses cover {iso(span[0])} to {iso(span[1])}: are both on the same clock "
                "(wall time against sim time)?"
            )
        elif "rgb without depth" in self._skipped:
            text += "; check `depth_topic` and `max_time_diff`"
        return InputError(text)

    @property
    def skipped(self) -> Counter[str]:
        return self._skipped

    def describe(self) -> dict[str, Any]:
        return {"format": self.format_name}

    def preview(self) -> tuple[int, Counter[str]]:
        """``(frames that would be yielded, frames that would be skipped by reason)``, decoding
        at most the first frame to check it as ``process`` would (what ``inspect`` reports)."""
        raise NotImplementedError


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema: str  # normalised: sensor_msgs/msg/Image, foxglove.RawImage, ...
    count: int | None
    start_ns: int | None = None
    end_ns: int | None = None
    metadata: tuple[tuple[str, str], ...] = ()

    @property
    def rate(self) -> float | None:
        if self.count and self.count > 1 and self.start_ns is not None and self.end_ns:
            span = (self.end_ns - self.start_ns) / 1e9
            return (self.count - 1) / span if span > 0 else None
        return None


class LogReader:
    """What a format module provides."""

    path: Path
    format_name: str

    def topics(self) -> list[TopicInfo]:
        raise NotImplementedError

    def messages(
        self, topics: list[str], sparse: bool = False
    ) -> Iterator[tuple[str, str, int, object]]:
        """``(topic, schema, log_time_ns, decoded message)`` in log-time order. ``sparse``: the
        topics hold a small part of the log's bytes (poses, calibration), so a reader may fetch
        their messages alone rather than read past the images between them."""
        raise NotImplementedError

    def first(self, topic: str) -> object | None:
        for _, _, _, msg in self.messages([topic], sparse=True):
            return msg
        return None

    def described(self) -> dict:
        """What ``inspect`` says of the file beyond its frame stream (MCAP: ``truncated``)."""
        return {}


def dct_reduction(encoding: str, width: int, wanted: int) -> int:
    """The reduction (1, 2, 4, 8) a JPEG ``width`` pixels wide is decoded at in the DCT so that
    it stays at least ``wanted`` wide; 1 for anything that is not a JPEG (by its ``encoding``:
    a format string or a codec name)."""
    if "jpeg" not in encoding and "jpg" not in encoding:
        return 1
    return next((r for r in (8, 4, 2) if -(-width // r) >= wanted), 1)


def whole_size(
    decoded: tuple[int, ...], reduce: int, camera: CameraModel | None
) -> tuple[int, ...]:
    """The colour image's whole size (rows, columns): as decoded, or for a JPEG decoded at
    1/``reduce`` in the DCT (ceil(size / reduce) a side) the camera's size it came from."""
    if reduce == 1 or camera is None:
        return decoded
    whole = (camera.height, camera.width)
    if decoded == tuple(-(-side // reduce) for side in whole):
        return whole
    return tuple(side * reduce for side in decoded)  # not the camera's: said below


def reduced_frame(index, stamp, color, metres, pose, camera, source, width: int) -> Frame:
    """A frame at most ``width`` wide, reduced as the offline analysis reduces a full frame
    (colour by area averaging, depth by the nearest pixel, ``CameraModel.scaled``), without its
    encoded images (what the analysis keeps of a frame); ``color`` may come decoded smaller."""
    import dataclasses

    import cv2

    scale = min(1.0, width / camera.width)
    small = camera.scaled(scale) if scale != 1.0 else camera
    size = (small.width, small.height)
    if color.shape[:2] != (small.height, small.width):
        color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
    if metres.shape != (small.height, small.width):
        metres = cv2.resize(metres, size, interpolation=cv2.INTER_NEAREST_EXACT)
    source = dataclasses.replace(source, rgb_encoded=None, depth_units=None)
    return Frame(index, stamp, color, metres, pose, small, source)
