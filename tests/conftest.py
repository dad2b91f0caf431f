import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
sys.path.insert(0, str(TESTS))  # the oracle and helpers live beside the tests

SHARED_DATA = TESTS.parent.parent / "shared" / "data"
REQUIRE_SHARED = "AKFS_REQUIRE_SHARED_DATA"  # .ci/run sets it: there the fixtures must be present


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real third-party files in ../shared/data: tests that need them skip on a clone that
    has none beside it, and fail where REQUIRE_SHARED is set (CI)."""
    if not SHARED_DATA.is_dir():
        message = f"shared data not found at {SHARED_DATA} (real ROS logs and TUM trajectories)"
        if os.environ.get(REQUIRE_SHARED):
            pytest.fail(f"{message}; {REQUIRE_SHARED} is set")
        pytest.skip(message)
    return SHARED_DATA


PRINTING_MARKS = ("bench", "fuzz", "stress")  # the runs that print figures, in one process
_WORKER_TMP = pytest.StashKey[str]()


@pytest.hookimpl(tryfirst=True, optionalhook=True)
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto`` (addopts) is a worker a core for the default run (a third worker on 2 cores:
    259 and 303 s, against 236-285 s for two), but one process (no workers) where the run is
    there to print: ``-m bench``/``fuzz``/``stress`` and ``-s``, whose output xdist's workers
    would swallow."""
    marks = config.option.markexpr or ""
    if config.option.capture == "no" or any(
        mark in marks.replace("not " + mark, "") for mark in PRINTING_MARKS
    ):
        return 0
    return None  # xdist's own count: the cores


def pytest_configure(config: pytest.Config) -> None:
    """Under xdist: pytest-benchmark off, as it turns itself off there anyway (only its warning
    at the end of every run goes: the benchmarks run in one process, ``-m bench``); and a
    worker's own TMPDIR: tests that look for what akfs-log leaves in TMPDIR (inflated copies,
    scratch folders) must not see another worker's run. Short, for Ray's sockets."""
    worker = getattr(config, "workerinput", {}).get("workerid")
    if config.getoption("dist", "no") != "no" or worker is not None:
        config.option.benchmark_disable = True
    if worker is None:
        return
    folder = tempfile.mkdtemp(prefix=f"akfs-t-{worker}-")
    config.stash[_WORKER_TMP] = folder
    os.environ["TMPDIR"] = folder
    tempfile.tempdir = None  # gettempdir() reads TMPDIR again


def pytest_unconfigure(config: pytest.Config) -> None:
    folder = config.stash.get(_WORKER_TMP, None)
    if folder is not None:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compiles numba's kernels into their cache once, before any test, as the first run after an
    install does: otherwise whichever test first runs a kernel in a fresh install (CI's) prints
    "note: compiling kernels" beside the one line it asserts, and which test that is depends on
    the order the tests run in; and each xdist worker compiled them again for itself. (Under
    xdist: once, in the controller, before the workers start.)"""
    if hasattr(session.config, "workerinput") or session.config.option.collectonly:
        return
    from akfs_log.samples import sample_path

    sample = str(sample_path())
    runs = []
    with tempfile.TemporaryDirectory(prefix="akfs-warm-") as folder:
        for n, (tree, start_in) in enumerate(_trees().items()):
            if _kernels_cached(tree):
                continue
            out = Path(folder) / str(n)
            out.mkdir()
            # side by side: 12 s in a fresh clone on 2 cores (17 s one after another)
            for args in (
                ["process", sample, str(out / "a.mcap")],
                ["process", sample, str(out / "b.mcap"), "--strategy", "adaptive"],
                ["synth", str(out / "s"), "--frames", "2", "--size", "32x24"],
            ):
                command = [sys.executable, "-m", "akfs_log", *args, "--quiet"]
                quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
                runs.append(subprocess.Popen(command, cwd=start_in or out, **quiet))
        for run in runs:
            _, said = run.communicate(timeout=600)
            assert run.returncode == 0, said.decode(errors="replace")


def _trees() -> dict[Path, Path | None]:
    """The akfs_log trees the tests run, each with the folder a command is started in to import
    it: the one this process imported (from any folder: None), and the one in the working folder,
    which the tests' own ``python -m akfs_log`` import first (a clone's, beside an installed copy
    of it)."""
    import akfs_log

    trees: dict[Path, Path | None] = {Path(akfs_log.__file__).parent.resolve(): None}
    here = Path.cwd() / "akfs_log"
    if (here / "__init__.py").is_file():
        trees.setdefault(here.resolve(), Path.cwd())
    return trees


def _kernels_cached(root: Path) -> bool:
    """Whether numba's cache holds kernels of every module of the tree ``root`` that has some
    (the test of ``akfs_log.jit.note_first_compile``, which says the note)."""
    modules = [root / "selection" / f"{m}.py" for m in ("fused", "metrics", "warp", "window")]
    modules += [root / "selection" / "offline" / f"{m}.py" for m in ("programme", "table")]
    modules.append(root / "synthetic" / "raycast.py")
    return all(any((m.parent / "__pycache__").glob(f"{m.stem}.*.nbi")) for m in modules)
