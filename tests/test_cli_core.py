"""The CLI surface of the core and the installed package's layout."""

import subprocess
import sys

from click.testing import CliRunner

from akfs_log.cli import main


def test_help_lists_the_commands():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    assert "demo" in result.output


def test_demo_prints_a_selection_summary():
    result = CliRunner().invoke(main, ["demo", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "keyframes" in result.output and "KFCR" in result.output
    assert "walking_160x120" in result.output  # the shipped sample


def test_bad_option_value_exits_2_without_traceback(tmp_path):
    # outside the source tree, so `-m akfs_log` runs the installed package
    result = subprocess.run([sys.executable, "-m", "akfs_log", "demo", "--theta0", "-1"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 2
    assert "theta0" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_converters_is_a_subpackage_and_no_top_level_module_is_installed(tmp_path):
    # run outside the source tree, so only what is installed can be found
    code = ("import importlib.util, akfs_log.converters as c; "
            "print(importlib.util.find_spec('converters') is None, c.__name__)")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, check=True)
    assert result.stdout.split() == ["True", "akfs_log.converters"]
