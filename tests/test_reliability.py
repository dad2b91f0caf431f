"""Never destroy an input: every output path is checked against the inputs and the other
outputs before anything is written (docs/OUTPUT.md, "Path safety")."""

import hashlib
import os
import shutil

import pytest
from click.testing import CliRunner

from akfs_log.cli import main
from akfs_log.samples import sample_path


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def digest(path):
    if path.is_dir():
        return {p.relative_to(path): digest(p) for p in sorted(path.rglob("*")) if p.is_file()}
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A small MCAP (the shipped sample, converted)."""
    path = tmp_path_factory.mktemp("log") / "in.mcap"
    assert run("convert", sample_path(), path, "--quiet").exit_code == 0
    return path


@pytest.fixture
def work(tmp_path, log):
    """A private copy of the log, so a test that destroyed it could not hide it."""
    copy = tmp_path / "in.mcap"
    shutil.copy(log, copy)
    return copy


def refused(result, *pieces):
    text = result.output.strip()
    assert result.exit_code == 2, text
    assert len(text.splitlines()) == 1 and text.startswith("error: "), text
    for piece in pieces:
        assert piece in text, text


@pytest.mark.parametrize("command", ["process", "view"])
def test_a_recording_never_lands_on_the_input(tmp_path, work, command):
    before = digest(work)
    args = [work, tmp_path / "out.mcap"] if command == "process" else [work]
    refused(run(command, *args, "--rrd", work, "--quiet"), "--rrd", "is the input")
    assert digest(work) == before
    assert not (tmp_path / "out.mcap").exists()


def test_the_summary_never_lands_on_the_input_or_the_output_and_its_folder_must_exist(
    tmp_path, work
):
    before, out = digest(work), tmp_path / "out.mcap"
    refused(run("process", work, out, "--summary", work, "--quiet"), "--summary", "is the input")
    refused(run("process", work, out, "--summary", out, "--quiet"), "--summary", "same path")
    missing = tmp_path / "missing-dir" / "s.json"
    refused(run("process", work, out, "--summary", missing, "--quiet"), "--summary", "missing-dir")
    assert digest(work) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]  # no output, no temp


def test_links_to_the_input_are_the_input(tmp_path, work):
    before = digest(work)
    (tmp_path / "sym.mcap").symlink_to(work)
    refused(run("process", work, tmp_path / "sym.mcap", "--force", "--quiet"), "is the input")
    os.link(work, tmp_path / "hard.mcap")
    refused(run("process", work, tmp_path / "hard.mcap", "--force", "--quiet"), "is the input")
    assert digest(work) == before


def test_export_never_replaces_the_folder_that_holds_its_input(tmp_path, work):
    annotated = tmp_path / "ann.mcap"
    assert run("process", work, annotated, "--quiet").exit_code == 0
    (tmp_path / "notes.txt").write_text("mine")
    before = digest(tmp_path)
    refused(run("export", annotated, tmp_path, "--force", "--quiet"), "contains the input")
    assert digest(tmp_path) == before


def test_force_replaces_only_akfs_logs_own_folders(tmp_path, work):
    annotated = tmp_path / "ann.mcap"
    assert run("process", work, annotated, "--quiet").exit_code == 0
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    refused(run("export", annotated, foreign, "--force", "--quiet"), "did not write", "--force")
    assert (foreign / "thesis.tex").read_text() == "years of work"
    ours = tmp_path / "keyframes"
    assert run("export", annotated, ours, "--quiet").exit_code == 0
    assert (ours / ".akfs-log").is_file()
    refused(run("export", annotated, ours, "--quiet"), "already exists", "--force")
    result = run("export", annotated, ours, "--force", "--quiet")
    assert result.exit_code == 0, result.output


def test_an_output_inside_an_input_folder_is_refused(tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(sample_path(), seq)
    before = digest(seq)
    refused(run("process", seq, seq / "out.mcap", "--quiet"), "inside the input")
    refused(run("convert", seq, seq / "rgb" / "x.mcap", "--quiet"), "inside the input")
    assert digest(seq) == before
