"""What the user-facing docs say holds: no project-internal issue numbers, the README's first
command does what its comment says, its library example runs, its pictures exist."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from helpers import run

ROOT = Path(__file__).resolve().parents[1]
USER_DOCS = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", USER_DOCS, ids=lambda p: p.name)
def test_user_docs_say_what_a_thing_does_not_which_issue_added_it(doc):
    text = doc.read_text()
    found = re.findall(r"\bissues?\s+#?\d+|\bissue's\b|#\d+\b(?![0-9a-f])", text, re.I)
    assert not found, found


def _readme() -> str:
    return (ROOT / "README.md").read_text()


def test_the_readme_s_first_command_keeps_what_it_says(tmp_path, monkeypatch):
    command = re.search(
        r"```bash\n(akfs-log process [^\n#]+?)\s+# (\d+) frames -> (\d+)", _readme()
    )
    assert command, "the first screen's command"
    args, frames, keyframes = command[1].split()[1:], int(command[2]), int(command[3])
    monkeypatch.chdir(ROOT)  # (it names the sample in the clone: samples/...)
    out = tmp_path / "out.mcap"
    args = [str(out) if a == "out.mcap" else a for a in args]
    done = run(*args, "--quiet", "--summary", tmp_path / "s.json")
    assert done.exit_code == 0, done.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert (summary["frames"], summary["keyframes"]) == (frames, keyframes)


def test_the_readme_s_library_example_runs_on_the_sample():
    example = re.search(r"```python\n(import akfs_log\n.*?)```", _readme(), re.S)
    assert example and len(example[1].strip().splitlines()) <= 5
    from akfs_log.samples import sample_path

    code = example[1].replace('"in.mcap"', repr(str(sample_path())))
    printed: list[tuple] = []
    # the example's own print, not builtins.print: numba, imported first here in a worker that
    # ran nothing else, registers the builtins it finds and refused a lambda in print's place
    exec(compile(code, "README.md", "exec"), {"print": lambda *a, **k: printed.append(a)})
    assert len(printed[0][0]) == 12 and printed[1][0]["kfcr"] == 90.0  # 120 frames, KFCR 90


def test_the_readme_s_pictures_exist():
    pictures = re.findall(r"!\[[^]]*\]\(([^)]+)\)", _readme())
    assert len(pictures) >= 2 and all((ROOT / p).is_file() for p in pictures), pictures
