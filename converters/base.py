"""The interface every converter implements: an iterable of Frames that knows a little more."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

from akfs_log.frames import CameraModel, Frame


class FrameSource:
    """Iterate to get :class:`Frame` s in time order; streaming, memory does not grow with length.

    ``len()`` is the number of frames that will be yielded when the format tells it up front
    (``None`` from :meth:`length` otherwise); ``cameras`` the camera model(s); ``skipped`` counts
    frames left out, by reason; :meth:`describe` what ``inspect`` prints.
    """

    format_name = "unknown"
    world_frame = "world"

    def _reset_skips(self) -> None:
        self._skipped = Counter()
        self.skipped_frames: list[tuple[str | None, int, int, str]] = []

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
        return None

    def __len__(self) -> int:
        n = self.length()
        if n is None:
            raise TypeError(f"{self.format_name} source does not know its length up front")
        return n

    @property
    def cameras(self) -> list[CameraModel]:
        raise NotImplementedError

    @property
    def skipped(self) -> Counter:
        return getattr(self, "_skipped", Counter())

    def describe(self) -> dict:
        return {"format": self.format_name}

    def preview(self) -> tuple[int, Counter]:
        """``(frames that would be yielded, frames that would be skipped by reason)`` without
        decoding images (what ``inspect`` reports)."""
        raise NotImplementedError
