"""One decode for an offline strategy: its analysis pass (pass 1) keeps every frame at the
analysis scale in a temporary file, and the selection that is written out (pass 2) reads them
back instead of decoding the log a second time.

A 640x480 frame is ~1 MB decoded and ~21 KB at the default 64-px analysis width; pass 2 gets
``analysis_frame(frame)``, on which the offline selector computes exactly what it computes on
the full frame (``akfs_log.selection.offline.analysis.analysis_frame``). The file is on disk, not in
memory: memory stays flat however long the log is. Pass 1 gets the reduced frames too (they are
made in the reading thread, once), unless the analysis needs full frames (``full``: the
sharpness of ``blur``).

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import io
import pickle
import tempfile
from collections.abc import Iterator
from typing import IO

from ..converters import FrameSource
from ..frames import Frame
from ..selection.offline.analysis import analysis_frame


class AnalysisSpool:
    """``capture(source)`` for pass 1 (once), ``replay()`` for pass 2; a context manager (the
    temporary file goes at its end)."""

    def __init__(self, width: int, full: bool = False) -> None:
        self.width = width
        self.full = full  # pass 1 gets the full frames
        self.captured = 0  # frames in the file, once a capture has run to its end
        self._file: IO[bytes] = io.BytesIO()  # replaced by the temporary file on entry
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> AnalysisSpool:
        self._file = self._stack.enter_context(tempfile.TemporaryFile(prefix="akfs-analysis-"))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def capture(self, source: FrameSource) -> _Capture:
        return _Capture(self, source)

    def replay(self) -> Iterator[Frame]:
        """The captured frames, reduced, in order (our own file: pickle is safe here)."""
        self._file.seek(0)
        for _ in range(self.captured):
            yield pickle.load(self._file)


class _Capture:
    """The source's frames, each written reduced to the spool and given reduced (or as they are,
    with ``full``); it has the source's ``length()`` so that the analysis can size its band
    before it starts."""

    def __init__(self, spool: AnalysisSpool, source: FrameSource) -> None:
        self._spool, self._source = spool, source

    def length(self) -> int | None:
        return self._source.length()

    def __iter__(self) -> Iterator[Frame]:
        spool = self._spool
        spool._file.seek(0)
        spool._file.truncate()
        n = 0
        if not spool.full:
            # a log's frames come reduced (a JPEG decoded at 1/2, 1/4 or 1/8 in the DCT):
            # analysis_frame leaves them as they are
            self._source.reduced_width = spool.width
        for frame in self._source:
            reduced = analysis_frame(frame, spool.width)
            pickle.dump(reduced, spool._file, pickle.HIGHEST_PROTOCOL)
            n += 1
            yield frame if spool.full else reduced
        spool.captured = n
