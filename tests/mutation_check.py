"""Check mutants against chosen tests, many in one process: the hand runs of docs/TESTING.md.

    python tests/mutation_check.py --tests tests/test_offline.py -k plan \\
        "akfs_log.selection.offline.programme.x_plan__mutmut_*"

Run from the repository after ``bash tests/mutation.sh`` has made ``mutants/``, or give
``--generate`` to make it with mutmut's own generation steps and none of its test runs
(seconds, not the minutes of its stats pass); the tests are copied into it first. Each mutant
the globs name is activated with mutmut's own switch (its trampolines read it on every call)
and the tests run in-process with ``-x``: a killed mutant costs well under a second instead of
a new interpreter and numba's start. A mutant that crashes the process (numba kernels do not
check bounds: a table grown too little is written past its end) counts as killed, and the rest
go on in a new process; so does one that runs past ``TIMEOUT_FACTOR`` times the tests' own time.
Every process first runs the tests with no mutant active, which must pass. Prints one line a
mutant (``killed``/``survived``/``crashed``, its name, seconds); exits 1 if any survived.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTANTS = ROOT / "mutants"
_DEF = re.compile(r"^\s*def (x[_ǁ]\w*?__mutmut_\d+)\(", re.M)  # x_f__mutmut_3, xǁCǁm__mutmut_3
# a mutant that loops is stopped after this many times the tests' own time with no mutant (at
# least MIN_TIMEOUT_S): killed, as mutmut counts a timeout
TIMEOUT_FACTOR = 5
MIN_TIMEOUT_S = 20


class _Expired(BaseException):
    """A mutant ran past its time (not an OSError, as TimeoutError is: code under test
    that catches OSError must not swallow it)."""


def mutant_names() -> list[str]:
    """Every mutant in ``mutants/``, named as mutmut names it (module.function__mutmut_N)."""
    names = []
    for path in sorted((MUTANTS / "akfs_log").rglob("*.py")):
        module = ".".join(path.relative_to(MUTANTS).with_suffix("").parts)
        names += [f"{module}.{m}" for m in _DEF.findall(path.read_text(encoding="utf-8"))]
    return names


def generate() -> None:
    """``mutants/`` afresh from the code as it is, as ``mutmut run`` makes it before it tests
    (mutmut 3's own steps; ``tests/mutation.sh``'s samples link first)."""
    from mutmut.__main__ import create_mutants, store_lines_covered_by_tests
    from mutmut.configuration import config
    from mutmut.mutation.trampoline import set_mutant_under_test
    from mutmut.utils.file_utils import copy_also_copy_files, copy_src_dir, setup_source_paths

    shutil.rmtree(MUTANTS, ignore_errors=True)
    (MUTANTS / "akfs_log").mkdir(parents=True)
    (MUTANTS / "akfs_log" / "samples").symlink_to("../samples")
    set_mutant_under_test("mutant_generation")
    config()
    copy_src_dir()
    copy_also_copy_files()
    setup_source_paths()
    store_lines_covered_by_tests()
    create_mutants(2)
    set_mutant_under_test("")


def child(tests: list[str], expr: str, names: list[str]) -> None:
    """Runs in ``mutants/``: the control, then each mutant; one line each on stdout."""
    sys.path.insert(0, str(MUTANTS))
    sys.path.insert(0, str(MUTANTS / "tests"))
    import pytest
    from mutmut.mutation.trampoline import set_mutant_under_test

    def expired(*_):
        raise _Expired

    signal.signal(signal.SIGALRM, expired)
    args = ["-q", "-x", "-n", "0", "-p", "no:cacheprovider", "--no-header", *tests, "-k", expr]
    limit = 3600  # the control's own: its imports and numba's cache load included
    for name in ["", *names]:
        set_mutant_under_test(name)
        start = time.monotonic()
        signal.alarm(limit)
        try:
            code = int(pytest.main(args))
        except _Expired:
            code = 1
        signal.alarm(0)
        if not name:
            if code != 0:
                sys.exit(f"the tests fail with no mutant active (pytest exit {code})")
            limit = max(MIN_TIMEOUT_S, round(TIMEOUT_FACTOR * (time.monotonic() - start)))
            continue
        print(f"{'survived' if code == 0 else 'killed'} {name} {time.monotonic() - start:.1f}s",
              file=sys.__stdout__, flush=True)  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("globs", nargs="+", help="mutant names or globs")
    parser.add_argument("--tests", required=True, help="test files, comma separated")
    parser.add_argument("-k", default="not bench", help="pytest's -k expression")
    parser.add_argument("--generate", action="store_true", help="make mutants/ afresh first")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = parser.parse_args()
    tests = a.tests.split(",")
    if a.child:
        child(tests, a.k, a.globs)
        return 0
    if a.generate:
        os.chdir(ROOT)
        generate()
    if not MUTANTS.is_dir():
        sys.exit("no mutants/ here: give --generate, or run `bash tests/mutation.sh` first")
    known = mutant_names()
    todo = [n for n in known if any(fnmatch.fnmatchcase(n, g) for g in a.globs)]
    if not todo:
        sys.exit(f"no mutant matches {' '.join(a.globs)}")
    for test in ROOT.glob("tests/*.py"):
        shutil.copy(test, MUTANTS / "tests" / test.name)
    survived = 0
    while todo:
        command = [sys.executable, __file__, "--child", "--tests", a.tests, "-k", a.k, *todo]
        with subprocess.Popen(
            command, cwd=MUTANTS, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
        ) as run:
            assert run.stdout is not None
            for line in run.stdout:
                if line.split(" ", 2)[1:2] == [todo[0]]:
                    print(line, end="", flush=True)
                    survived += line.startswith("survived")
                    todo.pop(0)
        if todo:  # the child stopped before the end: a crash (a signal), or its control failed
            if run.returncode >= 0:
                sys.exit(f"the tests fail with no mutant active (exit {run.returncode})")
            print(f"crashed {todo.pop(0)} (signal {-run.returncode}: killed)", flush=True)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
