"""Selection as the commands run it: the selector a :class:`StrategySpec` asks for (budget
matching included), the Rerun recorder, and ``view``.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from ..converters import SourceOptions, open_source
from ..errors import ProcessingError
from ..frames import Frame
from ..progress import NO_PROGRESS, Progress
from ..selection.base import OfflineSelector, Selector
from ..selection.budget import calibrate, tolerance
from ..selection.registry import StrategySpec, make_selector, strategy
from ..selection.registry import strategy as registered
from ..sinks.atomic import check_paths
from .reread import read_as_processed
from .specs import RecordingOptions
from .summary import estimated_poses

if TYPE_CHECKING:
    from ..sinks.rerun import Recorder

log = logging.getLogger("akfs_log")
T = TypeVar("T")


def prefetch(iterable: Iterable[T], depth: int = 3) -> Iterator[T]:
    """Iterates ``iterable`` in a helper thread, ``depth`` items ahead: reading and decoding the
    next frames (zstd, PNG: they release the GIL) overlaps with selecting the current one.

    Every hand-off has an exit: when the consumer stops (an error, Ctrl-C, the end of a window)
    the helper stops at its next item instead of waiting on a full queue, and an error in the
    helper is raised in the consumer."""
    import queue
    import threading

    items: queue.Queue[tuple[object, BaseException | None]] = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def hand(item: object, exc: BaseException | None = None) -> bool:
        while not stop.is_set():
            try:
                items.put((item, exc), timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in iterable:
                if not hand(item):
                    return
            hand(done)
        except BaseException as exc:  # handed to the consumer, raised there
            hand(done, exc)

    thread = threading.Thread(target=work, name="akfs-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item, exc = items.get()
            if exc is not None:
                raise exc
            if item is done:
                return
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join(timeout=10)  # one item's read at most; a daemon either way


def build_selector(
    spec: StrategySpec,
    open_frames: Callable[[], Iterable[Frame]],
    keep_debug: bool = False,
    progress: Progress = NO_PROGRESS,
) -> tuple[Selector, dict[str, float | int]]:
    """The selector ``spec`` asks for and the parameters it runs with (what outputs record).
    With a budget, the main parameter is matched on ``open_frames()`` (read into memory); an
    offline strategy analyses ``open_frames()`` as a stream first (``progress`` shows it)."""
    params = spec.resolved()
    if strategy(spec.name).offline:
        return _offline(spec, open_frames, keep_debug, params, progress)
    if spec.has_budget:
        frames = list(open_frames())
        target = spec.target(len(frames))
        assert target is not None
        matched = calibrate(spec.name, frames, target, spec.config, params=params)
        if abs(matched.keyframes - target) > tolerance(len(frames)):
            budget = (
                f"`target_kfcr` {spec.target_kfcr:g}"
                if spec.target_kfcr is not None
                else f"`keyframes` {spec.keyframes}"
            )
            log.warning(
                "%s: %s reaches %d keyframes at best, not %d: its main parameter (%s) "
                "cannot get closer on this input",
                budget,
                spec.name,
                matched.keyframes,
                target,
                strategy(spec.name).main,
            )
        del frames
        params = {**params, **matched.params}
    return make_selector(spec.name, spec.config, keep_debug, **params), params


def _offline(
    spec: StrategySpec,
    open_frames: Callable[[], Iterable[Frame]],
    keep_debug: bool,
    params: dict[str, float | int],
    progress: Progress,
) -> tuple[Selector, dict[str, float | int]]:
    """An offline strategy's analysis pass over ``open_frames()`` (streamed: memory does not grow
    with the log) and its plan; the budget's count is met exactly."""
    selector = make_selector(spec.name, spec.config, keep_debug, **params)
    assert isinstance(selector, OfflineSelector)
    stream = open_frames()
    length = getattr(stream, "length", lambda: None)()
    analyse = selector.analyse
    progress.begin(f"analyse ({spec.name})", length)
    # frames are read and decoded ahead while the analysis scores the band (both release the GIL)
    target = spec.target(length) if length else None
    plan = analyse(prefetch(stream), target, length, None, progress.step)
    target = spec.target(plan.frames)
    if target is not None and (len(plan.keyframes) != target or length != plan.frames):
        # the count was not known ahead: plan again, reading again only if the band must widen
        table = selector.table
        again = not selector.serves(table, plan.frames, target)
        if again:
            progress.begin(f"analyse ({spec.name}, wider band)", plan.frames)
        frames = prefetch(open_frames()) if again else ()
        plan = analyse(frames, target, plan.frames, table, progress.step)
    if target is not None and target > plan.frames:
        log.warning(
            "a budget of %d keyframes is more than the log's %d frames: %s keeps all %d",
            target,
            plan.frames,
            spec.name,
            len(plan.keyframes),
        )
    elif target is not None and len(plan.keyframes) != target:
        log.warning(
            "%s keeps %d keyframes at fewest with gaps of at most %d frames, not %d",
            spec.name,
            len(plan.keyframes),
            plan.gap,
            target,
        )
    figures = {"worst_frame_cost": plan.worst, "mean_frame_cost": plan.mean}
    return selector, {**params, "price": plan.price, "max_gap_frames": plan.gap, **figures}


@contextmanager
def recorder_for(
    recording: RecordingOptions | None, name: str, force: bool = False, plan: bool = False
) -> Iterator[Recorder | None]:
    """The Rerun recorder ``recording`` asks for (None: no recording, Rerun not imported),
    closed at the end. ``rrd`` is written atomically: under a temporary name, renamed into place
    once the recording is complete (an error or a signal leaves no partial .rrd, and an earlier
    one as it was); an existing one is replaced only with ``force``."""
    if recording is None or not recording.enabled:
        yield None
        return
    from ..sinks.atomic import atomic_file
    from ..sinks.rerun import Recorder

    r = recording
    with atomic_file(r.rrd, force) if r.rrd else nullcontext() as tmp:
        recorder = Recorder(
            str(tmp) if tmp else None,
            r.spawn,
            r.connect,
            r.rrd_scale,
            r.rrd_points,
            name=name,
            serve_web=r.serve_web,
            plan=plan,
        )
        try:
            try:
                yield recorder
            finally:
                recorder.close()  # the file's last bytes: a full disk may show only here
        except ProcessingError as exc:  # the recorder's: "cannot write the recording: ..."
            said = str(exc).replace("the recording", f"the recording {r.rrd}", 1)
            raise ProcessingError(said) from None
        except RuntimeError as exc:  # Rerun's file writer, on a full disk or a lost folder
            if "writ" not in str(exc).lower():  # "File-writer ...", "Failed to write: ..."
                raise
            raise ProcessingError(f"cannot write the recording {r.rrd}: {exc}") from None


@dataclass(frozen=True)
class ViewSummary:
    frames: int
    keyframes: int
    where: str


def view(
    input_path: Path,
    recording: RecordingOptions,
    source: SourceOptions | None = None,
    strategy: StrategySpec | None = None,
    progress: Progress = NO_PROGRESS,
    serving: Callable[[str], None] | None = None,
    force: bool = False,
) -> ViewSummary:
    """``akfs-log view``: the selection on ``input_path`` (the range ``source`` gives, if any),
    recorded to Rerun without writing an MCAP. With ``serve_web``, ``serving(url)`` is called
    once everything is recorded, while the web viewer still serves it (it may block)."""
    # an output of process: read as process read its input
    source = read_as_processed(Path(input_path), source or SourceOptions(), "view")
    spec = strategy or StrategySpec()
    if not recording.enabled:  # a viewer is what view is for
        recording = dataclasses.replace(recording, spawn=True)
    check_paths({"`rrd`": recording.rrd}, [input_path], force)
    frames = keyframes = 0
    where = ""
    name = f"akfs-log view {Path(input_path).name}"
    with recorder_for(recording, name, force, registered(spec.name).offline) as recorder:
        assert recorder is not None, "view needs a recording"
        selector, _ = build_selector(spec, lambda: open_source(input_path, source), True, progress)
        stream = open_source(input_path, source)
        if poses := estimated_poses(stream):
            recorder.note("poses", f"poses {poses}")
        progress.begin(f"view: {Path(input_path).name}", stream.length())
        for frame, decision in selector.decisions(stream):
            recorder.log(frame, decision, frame.source.rgb_log_time if frame.source else None)
            frames += 1
            keyframes += decision.is_keyframe
            progress.step(keyframe=decision.is_keyframe)
        recorder.finish()
        if recorder.serve_rrd is not None and serving is not None:
            from ..sinks.rerun_web import web_viewer

            with web_viewer(recorder.serve_rrd, recording.host) as url:
                serving(url)
            where = url
    return ViewSummary(frames, keyframes, where if recording.serve_web else recording.where)
