"""The layering the tree promises: a cheap command line, and inspect without the kernels."""

import subprocess
import sys

from click.testing import CliRunner

from akfs_log.cli import main
from akfs_log.samples import sample_path

HEAVY = ("numba", "cv2", "rerun", "matplotlib")


def imported(code: str) -> set[str]:
    """Top-level names of every module that ``code`` imports (python -X importtime)."""
    result = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True, check=True
    )
    names = set()
    for line in result.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def test_importing_the_cli_loads_no_kernels_opencv_rerun_or_matplotlib():
    names = imported("import akfs_log.cli")
    assert "akfs_log" in names and "click" in names  # the parse is real
    assert not names & set(HEAVY), names & set(HEAVY)


def test_help_and_inspect_load_none_of_them_either(tmp_path):
    mcap = tmp_path / "sample.mcap"
    converted = CliRunner().invoke(main, ["convert", str(sample_path()), str(mcap), "--quiet"])
    assert converted.exit_code == 0, converted.output
    code = (
        "import sys\nfrom akfs_log.cli import main\n"
        "for args in (['--help'], ['inspect', sys.argv[1]], ['inspect', sys.argv[2]]):\n"
        "    try:\n        main(args)\n    except SystemExit as e:\n"
        "        assert e.code == 0, (args, e.code)\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(sample_path()), str(mcap)],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
    )
    assert "frames" in result.stdout  # inspect printed its table
    loaded = {name.split(".")[0] for name in eval(result.stdout.strip().splitlines()[-1])}
    # inspect decodes a log's first frame, as process checks it (OpenCV: its images' codec);
    # nothing else heavy
    assert loaded <= {"cv2"}, loaded


def test_every_package_of_the_tree_is_installed():
    """pyproject lists the packages by name: a new one left out is missing from the wheel
    (only an editable install would still find it)."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(
        tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(root).parts)
        for p in (root / "akfs_log").rglob("__init__.py")
        if "converters" not in p.parts and "samples" not in p.parts
    }
    found |= {"akfs_log.samples"} | {  # (converters/ is installed as akfs_log.converters)
        ".".join(("akfs_log", *p.parent.relative_to(root).parts))
        for p in (root / "converters").rglob("__init__.py")
    }
    assert found <= listed, sorted(found - listed)


def test_a_kernel_s_first_dispatch_does_not_import_scipy_linalg_and_blas_still_works():
    """numba imports ``scipy.linalg`` at its first dispatch only to learn whether
    ``np.correlate`` may call BLAS (0.15-0.2 s of each run's start-up); ``akfs_log.jit`` spares
    that import. A process of akfs-log's kernels on a sample then has no ``scipy.linalg``, and a
    kernel that needs BLAS (``np.dot``) still compiles and is right: numba imports it then."""
    code = (
        "import sys, numpy as np\n"
        "from akfs_log.jit import njit\n"
        "from akfs_log.selection.metrics import to_gray\n"
        "to_gray(np.zeros((8, 8, 3), np.uint8))\n"
        "before = 'scipy.linalg' in sys.modules\n"
        "dot = njit()(lambda a, b: np.dot(a, b))\n"
        "a = np.arange(12.0).reshape(3, 4)\n"
        "assert np.array_equal(dot(a, a.T), a @ a.T)\n"
        "print(before, 'scipy.linalg' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "True"]
