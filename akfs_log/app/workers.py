"""``batch``'s local engine: worker processes that each run one job at a time, handed out and
collected by the driver, and stopped by it at once.

Why not :class:`concurrent.futures.ProcessPoolExecutor`: a Ctrl-C to the terminal's process
group reached its workers while they imported (a traceback each), the pool's own thread raised
``InvalidStateError`` on futures cancelled meanwhile, workers went on to finish (and rename into
place) logs the driver had given up on, and one worker killed by the kernel (out of memory)
broke every other log of the batch. Here the workers are born ignoring SIGINT and SIGTERM (the
driver decides: it kills them), and a worker that dies is its job's failure, not the pool's.

Imports nothing of akfs_log (the job function is handed in); never click or rich.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any


@dataclass(frozen=True)
class WorkerLost:
    """A job's outcome when its worker ended (killed, crashed, exited) before the result came:
    why, in words."""

    reason: str

    def __str__(self) -> str:
        return self.reason


@dataclass
class _Worker:
    process: Any  # multiprocessing's SpawnProcess
    conn: Connection
    job: int | None = None  # the index of the job it runs


def _serve(conn: Connection, target: Callable, init: Callable, initargs: tuple) -> None:
    """A worker's life: ``init(*initargs)``, then one job after another until the driver sends
    None or goes away."""
    init(*initargs)
    while True:
        try:
            job = conn.recv()
        except EOFError:  # the driver is gone
            return
        if job is None:
            return
        try:
            conn.send((True, target(job)))
        except Exception as exc:  # the target's own bug: the job fails, the worker goes on
            conn.send((False, f"{type(exc).__name__}: {exc}"))


@contextlib.contextmanager
def _born_ignoring_signals() -> Iterator[None]:
    """A child started in this block ignores SIGINT and SIGTERM from its first instruction (an
    ignored signal stays ignored across exec, and Python then installs no handler of its own);
    a signal that arrives for the driver meanwhile waits (blocked) and is delivered after."""
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # its launch unblocks SIGINT and SIGTERM: before, not in
    both = {signal.SIGINT, signal.SIGTERM}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, both)
    handlers = {sig: signal.signal(sig, signal.SIG_IGN) for sig in both}
    try:
        yield
    finally:
        for sig, handler in handlers.items():  # a blocked signal is not discarded by SIG_IGN
            signal.signal(sig, handler)  # on Linux: it is pending, for the handler restored here
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def lost(exitcode: int | None) -> WorkerLost:
    """How a worker ended, in words."""
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name
        why = " (out of memory?)" if exitcode == -signal.SIGKILL else ""
        return WorkerLost(f"its worker process was killed by {name}{why}")
    return WorkerLost(f"its worker process exited with code {exitcode} before it finished")


class Pool:
    """``count`` spawned worker processes running ``target`` on jobs (each must pickle)."""

    def __init__(self, count: int, init: Callable, initargs: tuple = ()) -> None:
        self.count, self.init, self.initargs = count, init, initargs
        self.context = multiprocessing.get_context("spawn")  # no forked numba/OpenMP state
        self.workers: list[_Worker] = []

    def _start(self, target: Callable) -> _Worker:
        here, there = self.context.Pipe()
        args = (there, target, self.init, self.initargs)
        process = self.context.Process(target=_serve, args=args, name="akfs-batch-worker")
        with _born_ignoring_signals():
            process.start()
        there.close()
        worker = _Worker(process, here)
        self.workers.append(worker)
        return worker

    def run(self, target: Callable, jobs: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yields ``(index, result)`` as jobs finish; the result is a :class:`WorkerLost` when
        the job's worker ended first, and the job's worker is replaced. The workers are killed
        when this generator ends, however it ends (closed, interrupted)."""
        todo = deque(range(len(jobs)))
        try:
            for _ in range(min(self.count, len(jobs))):
                self._give(self._start(target), jobs, todo)
            while any(w.job is not None for w in self.workers):
                busy = [w for w in self.workers if w.job is not None]
                ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
                for worker in busy:
                    if worker.conn not in ready and worker.process.sentinel not in ready:
                        continue
                    index, outcome = worker.job, self._outcome(worker)
                    assert index is not None
                    if isinstance(outcome, WorkerLost):
                        self._drop(worker)
                        worker = self._start(target)
                    self._give(worker, jobs, todo)
                    yield index, outcome
        finally:
            self.stop()

    @staticmethod
    def _outcome(worker: _Worker) -> Any:
        try:
            if worker.conn.poll():
                ok, value = worker.conn.recv()
                return value if ok else WorkerLost(f"its worker failed: {value}")
        except (EOFError, OSError):
            pass
        worker.process.join()
        return lost(worker.process.exitcode)

    @staticmethod
    def _give(worker: _Worker, jobs: Sequence[Any], todo: deque[int]) -> None:
        worker.job = todo.popleft() if todo else None
        if worker.job is not None:
            worker.conn.send(jobs[worker.job])

    def _drop(self, worker: _Worker) -> None:
        worker.conn.close()
        self.workers.remove(worker)

    def stop(self) -> None:
        """Every worker killed (they ignore SIGINT and SIGTERM) and reaped; what one was writing
        stays a temporary of a dead process (:func:`~akfs_log.sinks.atomic.remove_stale`)."""
        for worker in self.workers:
            if worker.process.is_alive():
                worker.process.kill()
        for worker in self.workers:
            worker.process.join()
            worker.conn.close()
        self.workers.clear()
