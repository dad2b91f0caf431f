"""``batch``'s local engine: worker processes that each run one job at a time, handed out and
collected by the driver, and stopped by it at once.

Why not :class:`concurrent.futures.ProcessPoolExecutor`: a Ctrl-C to the terminal's process
group reached its workers while they imported (a traceback each), the pool's own thread raised
``InvalidStateError`` on futures cancelled meanwhile, workers went on to finish (and rename into
place) logs the driver had given up on, and one worker killed by the kernel (out of memory)
broke every other log of the batch. Here each worker is a fresh interpreter in a process group
of its own (a terminal's Ctrl-C, ``timeout``'s or systemd's SIGTERM reach only the driver),
the driver kills the workers when it stops, and a worker that dies fails its own job only.

Imports nothing of akfs_log (the job function is handed in); never click or rich.
"""

from __future__ import annotations

import pickle
import signal
import socket
import subprocess
import sys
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
    process: subprocess.Popen
    conn: Connection
    job: int | None = None  # the index of the job it runs


def serve(fd: int) -> None:
    """A worker's life (``python -c``, see :meth:`Pool._start`): the driver's ``sys.path``,
    then ``(target, init, initargs)``, ``init(*initargs)``, then one job after another until
    the driver sends None or goes away."""
    # Ctrl-C is the driver's to decide (it kills its workers): here, in a group of its own, a
    # SIGINT can only be sent to this process by hand, and ends it as SIGTERM does, quietly
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    conn = Connection(fd)
    try:
        sys.path[:] = conn.recv()  # before anything is unpickled: the driver's modules, found
        target, init, initargs = conn.recv()
    except (EOFError, OSError):  # the driver stopped while it was starting this worker
        return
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


def lost(exitcode: int | None) -> WorkerLost:
    """How a worker ended, in words."""
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name
        why = " (out of memory?)" if exitcode == -signal.SIGKILL else ""
        return WorkerLost(f"its worker process was killed by {name}{why}")
    return WorkerLost(f"its worker process exited with code {exitcode} before it finished")


class Pool:
    """``count`` worker processes running ``target`` on jobs (each must pickle)."""

    def __init__(self, count: int, init: Callable, initargs: tuple = ()) -> None:
        self.count, self.init, self.initargs = count, init, initargs
        self.workers: list[_Worker] = []

    def _start(self, target: Callable) -> _Worker:
        here, there = socket.socketpair()
        code = f"from {__name__} import serve; serve({there.fileno()})"
        process = subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.DEVNULL,
            pass_fds=(there.fileno(),),
            process_group=0,  # its own: a signal to the driver's group does not reach it
        )
        there.close()
        worker = _Worker(process, Connection(here.detach()))
        self.workers.append(worker)  # first: a signal while it is being started, and stop()
        worker.conn.send(list(sys.path))  # still kills it (an orphan said EOFError at exit)
        worker.conn.send((target, self.init, self.initargs))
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
                ready = set(wait([w.conn for w in busy]))  # a result, or the end of a worker
                for worker in busy:
                    if worker.conn not in ready:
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
            ok, value = worker.conn.recv()
            return value if ok else WorkerLost(f"its worker failed: {value}")
        except (EOFError, OSError, pickle.UnpicklingError):  # it ended (half a result at most)
            return lost(worker.process.wait())

    @staticmethod
    def _give(worker: _Worker, jobs: Sequence[Any], todo: deque[int]) -> None:
        worker.job = todo.popleft() if todo else None
        if worker.job is not None:
            worker.conn.send(jobs[worker.job])

    def _drop(self, worker: _Worker) -> None:
        worker.conn.close()
        self.workers.remove(worker)

    def stop(self) -> None:
        """Every worker killed (SIGKILL: in their own process group, no signal of the driver's
        reaches them) and reaped; what one was writing stays in the staging folder, or a
        temporary of a dead process (:func:`~akfs_log.sinks.atomic.remove_stale`)."""
        for worker in self.workers:
            if worker.process.poll() is None:
                worker.process.kill()
        for worker in self.workers:
            worker.process.wait()
            worker.conn.close()
        self.workers.clear()
