"""``batch``: process many logs, each exactly as ``process`` would, locally or on Ray.

Every log is one task that runs :func:`process_one` (the ``process`` code path). Results are
appended to ``DIR/manifest.jsonl`` as they arrive, one JSON line per log: ``input``, ``output``,
``status`` (ok / failed / skipped), ``frames``, ``keyframes``, ``kfcr``, ``input_bytes``,
``output_bytes``, ``seconds``, ``error``, plus ``input_mtime`` for ``--resume``.

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import json
import logging
import os
import time
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..converters import LOG_SUFFIXES, SourceOptions, is_log_folder
from ..converters.interface.source import not_there
from ..errors import ConfigError, InputError, ProcessingError, described
from ..scratch import pid_alive
from ..selection.registry import StrategySpec
from ..signals import held_signals
from ..sinks.atomic import check_paths, commit, remove_stale, staging_folder
from .specs import BatchOptions, OutputOptions
from .workers import Pool, WorkerLost

# (index of the job, its manifest line or how its worker was lost) as logs finish
Outcomes = Generator[tuple[int, dict | WorkerLost], None, None]


@dataclass(frozen=True)
class Job:
    """One log of a batch: exactly what ``process`` would be given."""

    input: str
    output: OutputOptions
    source: SourceOptions = field(default_factory=SourceOptions)
    strategy: StrategySpec = field(default_factory=StrategySpec)


def find_logs(inputs: Iterable[str]) -> list[Path]:
    """Files, folders (a log folder, or a folder searched for logs) and glob patterns."""
    found: list[Path] = []
    for item in inputs:
        matches = sorted(glob.glob(item, recursive=True)) if glob.has_magic(item) else [item]
        if not matches:
            raise InputError(f"{item}: matches nothing")
        for match in matches:
            path = Path(match)
            if not path.exists():
                raise not_there(path)
            if path.is_file() or is_log_folder(path):
                found.append(path)
                continue
            for root, dirs, files in os.walk(path):
                here = Path(root)
                log_dirs = sorted(d for d in dirs if is_log_folder(here / d))
                found += [here / d for d in log_dirs]
                dirs[:] = sorted(d for d in dirs if d not in log_dirs)
                found += [here / f for f in sorted(files) if f.endswith(LOG_SUFFIXES)]
    # absolute, not resolved: a symlinked log keeps its own name
    unique = list(dict.fromkeys(Path(os.path.abspath(p)) for p in found))
    if not unique:
        raise InputError("no logs found in the inputs (.mcap, .bag, TUM or rosbag2 folders)")
    return unique


def output_paths(logs: list[Path], out_dir: Path) -> list[Path]:
    """Outputs mirror the inputs' names (relative to their common folder) under ``out_dir``."""
    parents = [p.parent for p in logs]
    common = Path(os.path.commonpath([str(p) for p in parents]))
    outs = []
    for log in logs:
        rel = log.relative_to(common)
        out = (
            (out_dir / rel).with_suffix(".mcap")
            if log.is_file()
            else out_dir / (str(rel) + ".mcap")
        )
        if Path(os.path.abspath(out)) in set(logs) or out.resolve() in {p.resolve() for p in logs}:
            raise ConfigError(f"{out} would overwrite an input; choose another `out_dir`")
        outs.append(out)
    by_out: dict[Path, list[Path]] = {}
    for log, out in zip(logs, outs, strict=True):
        by_out.setdefault(out, []).append(log)
    for out, same in by_out.items():
        if len(same) > 1:
            raise ConfigError(
                f"{' and '.join(map(str, same))} would both be written to {out}; give them "
                "distinct names (or process them in separate batches)"
            )
    return outs


def input_signature(path: Path) -> tuple[int, float]:
    """(bytes, newest mtime) of a log file or folder."""
    path = Path(path)
    if path.is_file():
        st = path.stat()
        return st.st_size, st.st_mtime
    files = [p for p in path.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files), max(
        (p.stat().st_mtime for p in files), default=0.0
    )


def is_complete_mcap(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return summary is not None and summary.statistics is not None
    except Exception:  # any damage means: not complete
        return False


# a failed log's manifest fields (beside its error)
FAILED = {"status": "failed", "frames": 0, "keyframes": 0, "kfcr": None, "output_bytes": 0}


def _first_fields(job: Job) -> dict:
    """The fields a log's manifest line starts with: its input (size and mtime, for
    ``--resume``) and its output."""
    size, mtime = input_signature(Path(job.input))
    return {"input": job.input, "output": str(job.output.path), "input_bytes": size,
            "input_mtime": mtime}  # fmt: skip


def process_one(job: Job) -> dict:
    """One log through the ``process`` code path; never raises for a bad log (it is reported)."""
    from .process import process

    start = time.perf_counter()
    out = Path(job.output.path)
    line = _first_fields(job)
    warned = _Warnings()
    logging.getLogger("akfs_log").addHandler(warned)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        summary = process(Path(job.input), job.output, job.source, job.strategy)
        line.update(
            status="ok",
            frames=summary.frames,
            keyframes=summary.keyframes,
            kfcr=round(summary.kfcr, 4),
            output_bytes=summary.output_bytes,
            error=None,
        )
    except Exception as exc:
        line.update(FAILED, error=_said(exc, job.input))
    finally:
        logging.getLogger("akfs_log").removeHandler(warned)
    line["warnings"] = warned.lines
    line["seconds"] = round(time.perf_counter() - start, 3)
    return line


class _Warnings(logging.Handler):
    """The warnings of one log, each once, for its manifest line (a worker prints nothing)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if text not in self.lines:
            self.lines.append(text)


def _said(exc: Exception, log: str) -> str:
    """What failed, as ``process`` would say it (:func:`.errors.described`), without the log's
    path in front: the manifest line names it."""
    text, _ = described(exc)
    return text[len(log) + 2 :] if text.startswith(f"{log}: ") else text


def read_manifest(path: Path) -> dict[str, dict]:
    """The last line per input of a manifest (later lines win)."""
    lines: dict[str, dict] = {}
    if path.is_file():
        for raw in path.read_text().splitlines():
            try:
                item = json.loads(raw)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption
            lines[item.get("input")] = item
    return lines


def resumable(job: Job, previous: dict | None) -> bool:
    if not previous or previous.get("status") not in ("ok", "skipped"):
        return False
    size, mtime = input_signature(Path(job.input))
    return (
        previous.get("input_bytes") == size
        and previous.get("input_mtime") == mtime
        and is_complete_mcap(Path(job.output.path))
    )


def _worker_init(threads: int, driver: int) -> None:
    """Each local worker gets its share of the cores for numba's parallel loops, and exits as
    soon as the driver is gone (kill -9 of the driver used to leave workers running)."""
    import threading

    from ..jit import numba

    numba.set_num_threads(max(1, threads))
    threading.Thread(target=_exit_with, args=(driver,), name="akfs-watch", daemon=True).start()


def _exit_with(driver: int, every_s: float = 0.5, parent: bool = True) -> None:
    """Ends this process (its temporaries are left for the next run to remove) once ``driver``
    is no longer its parent (``parent=False``: no longer alive at all)."""
    while os.getppid() == driver if parent else pid_alive(driver):
        time.sleep(every_s)
    os._exit(1)


def _ray_task(job: Job, driver: int | None) -> dict:
    """A Ray worker's log; on a local Ray it ends with the driver (raylet's workers are not the
    driver's children, so they watch its pid)."""
    if driver is not None:
        import threading

        watch = threading.Thread(target=_exit_with, args=(driver, 0.5, False), daemon=True)
        watch.start()
    import ray

    return process_one(job) | {"node": ray.get_runtime_context().get_node_id()}


def run_local(jobs: list[Job], workers: int) -> Outcomes:
    """``(index, manifest line)`` as logs finish on a pool of ``workers`` processes, killed when
    the generator ends however it ends."""
    threads = max(1, (os.cpu_count() or 1) // max(workers, 1))
    yield from Pool(workers, _worker_init, (threads, os.getpid())).run(process_one, jobs)


def run_ray(jobs: list[Job], workers: int | None, address: str | None) -> Outcomes:
    """As :func:`run_local`, one Ray task a log; unfinished tasks are cancelled (their workers
    killed) when the generator ends."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise ConfigError("`engine` ray needs the ray extra: pip install 'akfs-log[ray]'") from None
    started = False
    if not ray.is_initialized():
        # no "Started a local Ray instance" line beside the command's own
        quiet: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": logging.WARNING,
        }
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(num_cpus=workers or os.cpu_count(), **quiet)
        started = True
    remote = ray.remote(num_cpus=1)(_ray_task)
    driver = os.getpid() if started and not address else None  # a Ray of our own, here
    refs = [remote.remote(job, driver) for job in jobs]
    index = {ref: i for i, ref in enumerate(refs)}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                outcome: dict | WorkerLost = ray.get(done[0])
            except Exception as exc:  # the task's worker died (Ray says how)
                outcome = WorkerLost(f"its Ray task failed: {' '.join(str(exc).split())}")
            yield index[done[0]], outcome
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if pending:  # cancelled tasks end before the staging folder goes (bounded wait)
            ray.wait(pending, num_returns=len(pending), timeout=5)
        if started:
            ray.shutdown()


def plan(
    inputs: Iterable[str],
    out_dir: Path,
    source: SourceOptions,
    strategy: StrategySpec,
    **output: Any,
) -> list[Job]:
    """One job per log found in ``inputs``, its output under ``out_dir`` (``output``: the other
    OutputOptions fields; existing outputs are replaced). A strategy or an output option that
    cannot work fails here, not in every worker."""
    strategy.build()
    logs = find_logs(inputs)
    check_paths({"`out_dir`": out_dir}, logs, replaceable={"`out_dir`"})
    outs = output_paths(logs, out_dir)
    return [
        Job(str(log), OutputOptions(out, force=True, **output), source, strategy)
        for log, out in zip(logs, outs, strict=True)
    ]


def run_batch(jobs: list[Job], options: BatchOptions, report: Callable[[dict], None]) -> None:
    """Runs ``jobs``, calling ``report`` with each log's manifest line once it is appended
    (``resume``: logs done before come back as ``skipped``).

    Workers write into a private staging folder inside ``out_dir``; the driver moves an output
    to its place and appends its line with SIGINT and SIGTERM held, so that every output in
    place has its line. However the run ends (Ctrl-C, SIGTERM, an error), the workers are
    killed first, then the staging folder goes: nothing unfinished or unannounced remains, and
    folders this run made that stayed empty go too."""
    out_dir = Path(options.out_dir or ".")
    made = [p for p in (out_dir, *out_dir.parents) if not p.exists()]
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = out_dir / "manifest.jsonl"
    previous = read_manifest(manifest) if options.resume else {}
    # what a killed earlier run left of the logs' outputs (its own, provably), skipped ones too
    remove_stale(*(Path(p) for j in jobs for p in (j.output.path, j.output.summary) if p))
    try:
        with staging_folder(out_dir, "batch") as staging:
            _run(jobs, options, report, manifest, previous, staging, out_dir)
    finally:
        for folder in made:  # deepest first; one that holds anything stays
            with contextlib.suppress(OSError):
                folder.rmdir()


def _run(
    jobs: list[Job],
    options: BatchOptions,
    report: Callable[[dict], None],
    manifest: Path,
    previous: dict[str, dict],
    staging: Path,
    out_dir: Path,
) -> None:
    todo: list[Job] = []
    for job in jobs:
        if options.resume and resumable(job, previous.get(job.input)):
            line = dict(previous[job.input], status="skipped")
            _append(manifest, line)
            report(line)
        else:
            todo.append(job)
    if not todo:
        return
    staged = [
        dataclasses.replace(
            job,
            output=dataclasses.replace(
                job.output, path=staging / job.output.path.relative_to(out_dir)
            ),
        )
        for job in todo
    ]
    workers = options.workers or os.cpu_count() or 1
    if options.engine == "ray":
        stream = run_ray(staged, workers, options.ray_address)
    else:
        stream = run_local(staged, workers)
    with contextlib.closing(stream):
        for index, outcome in stream:
            job = todo[index]
            line = outcome if isinstance(outcome, dict) else _lost_line(job, outcome)
            line["output"] = str(job.output.path)
            with held_signals():  # an output in place and its line: both or neither
                if line["status"] == "ok":
                    try:
                        commit(staged[index].output.path, job.output.path)
                    except ProcessingError as exc:  # a full disk, a file where its folder
                        line.update(FAILED, error=str(exc))  # should be: this log fails
                _append(manifest, line)
            report(line)


def _lost_line(job: Job, lost: WorkerLost) -> dict:
    """The manifest line of a log whose worker ended before it did."""
    return {**_first_fields(job), **FAILED, "error": str(lost), "warnings": [], "seconds": None}


class Tally:
    """What a batch has done so far, in words (the CLI prints it)."""

    def __init__(self, manifest: Path) -> None:
        self.manifest, self.start = manifest, time.perf_counter()
        self.lines: list[dict] = []

    def add(self, line: dict) -> str:
        """Counts a manifest line; returns it as ``input: what happened``."""
        self.lines.append(line)
        if line.get("error"):
            return f"{line['input']}: {line['error']}"
        done = f"{line['frames']} frames, {line['keyframes']} keyframes, {line['seconds']:.1f} s"
        return f"{line['input']}: {done}"

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.lines if r["status"] == "failed"]

    def summary(self) -> str:
        """Logs done, and the rate over the logs processed now (a resumed log took no time)."""
        s = max(time.perf_counter() - self.start, 1e-9)
        processed = [r for r in self.lines if r["status"] == "ok"]
        skipped = sum(r["status"] == "skipped" for r in self.lines)
        n, ok = len(self.lines), len(self.lines) - len(self.failed)
        rate = f"{len(processed) / s:.2f} logs/s, {sum(r['frames'] for r in processed) / s:.1f} "
        rate = rate + "frames/s" if processed else "nothing to process"
        kept = f", {skipped} up to date" if skipped else ""
        return f"{ok} of {n} logs done in {s:.1f} s ({rate}{kept}); manifest: {self.manifest}"


def _append(manifest: Path, line: dict) -> None:
    """Appends one line; a line an interruption cut short is closed first, so it stays alone."""
    with open(manifest, "a+b") as f:
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps(line) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())
