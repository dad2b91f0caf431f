"""The readers as families (docs/ARCHITECTURE.md, "The readers"): every module in one, the
import chains short, the family contracts enforced by import-linter, and the docs naming only
modules that exist."""

from __future__ import annotations

import functools
import re
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

from akfs_log.converters import FORMATS

ROOT = Path(__file__).resolve().parents[2]
CONVERTERS = ROOT / "converters"
PACKAGE = "akfs_log.converters"
FAMILIES = ("interface", "images", "geometry", "roslike", "containers")


def tracked(folder: Path) -> list[Path]:
    """The entries of ``folder`` that are source (no caches)."""
    return sorted(p for p in folder.iterdir() if p.name != "__pycache__")


def test_every_module_is_in_a_family_and_the_top_level_has_six_entries_at_most():
    top = tracked(CONVERTERS)
    assert [p.name for p in top if p.is_file()] == ["__init__.py"]  # the registry
    assert sorted(p.name for p in top if p.is_dir()) == sorted(FAMILIES)
    assert len(top) <= 6
    for family in FAMILIES:
        members = tracked(CONVERTERS / family)
        assert (CONVERTERS / family / "__init__.py") in members
        assert all(p.suffix == ".py" for p in members), members  # no deeper nesting
        doc = (CONVERTERS / family / "__init__.py").read_text()
        assert "May import" in doc, family  # what it may import, said where it is


def test_the_deepest_import_chain_inside_converters_is_five_modules():
    """Counted over every import (grimp: those inside functions too) and over the registry's
    by-name imports of each format's module (``FORMATS``: its reader and device layouts)."""
    graph = grimp.build_graph("akfs_log", include_external_packages=False)
    modules = {m for m in graph.modules if m == PACKAGE or m.startswith(PACKAGE + ".")}
    edges = {
        m: {d for d in graph.find_modules_directly_imported_by(m) if d in modules and d != m}
        for m in modules
    }
    named = {name for f in FORMATS.values() for name in (f.reader, *f.layouts)}
    assert named and all(f"{PACKAGE}.containers.{n}" in modules for n in named)
    edges[PACKAGE] |= {f"{PACKAGE}.containers.{n}" for n in named}

    @functools.cache
    def longest(module: str) -> tuple[str, ...]:
        chains = [(module, *longest(d)) for d in sorted(edges[module])]
        return max(chains, key=len, default=(module,))

    deepest = max((longest(m) for m in sorted(modules)), key=len)
    assert len(deepest) <= 5, " -> ".join(deepest)
    assert len(longest(PACKAGE)) >= 4  # (the measure sees the registry's imports)


def _lint(tree: Path) -> subprocess.CompletedProcess:
    """import-linter (the one beside this interpreter) on the package copied into ``tree``."""
    command = Path(sys.executable).with_name("lint-imports")
    return subprocess.run(
        [str(command), str(tree / "pyproject.toml"), "--no-cache"],
        cwd=tree,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(tree), "PATH": str(Path(sys.executable).parent)},
        timeout=300,
    )


@pytest.mark.parametrize(
    ("module", "added", "contract"),
    [
        ("images/sizes.py", "from ..roslike import messages", "The reader families"),
        ("roslike/cameras.py", "from ..containers import realsense", "The reader families"),
        ("containers/rosbag.py", "from . import mcap", "A container never reads through another"),
    ],
)
def test_a_forbidden_import_fails_the_family_contracts(tmp_path, module, added, contract):
    """A copy of the package with one import the families forbid: import-linter fails, naming the
    contract (the same copy without it passes: the check, not the copy, is what fails)."""
    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "akfs_log", tree / "akfs_log", symlinks=False,
                    ignore=shutil.ignore_patterns("__pycache__", "samples"))  # fmt: skip
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    clean = _lint(tree)
    assert clean.returncode == 0, clean.stdout[-2000:]
    target = tree / "akfs_log" / "converters" / module
    text = target.read_text()
    anchor = "\nfrom __future__ import annotations\n"
    target.write_text(text.replace(anchor, f"{anchor}\n{added}  # noqa\n", 1))
    broken = _lint(tree)
    assert broken.returncode != 0, broken.stdout[-2000:]
    assert f"{contract}" in broken.stdout and "BROKEN" in broken.stdout, broken.stdout[-2000:]


def _named_modules(text: str) -> set[str]:
    """Paths under converters/ that ``text`` names: written out (``roslike/cameras.py``,
    ``converters/images/decode.py``), or listed under a family in the picture's code block."""
    names = set()
    written = rf"(?<!tests/converters/)\b({'|'.join(FAMILIES)})/([a-z_0-9]+)\.py\b"
    for family, name in re.findall(written, text):
        names.add(f"{family}/{name}.py")
    for block in re.findall(r"```\n(.*?)```", text, flags=re.S):
        family = None
        for line in block.splitlines():
            head = re.match(rf"^({'|'.join(FAMILIES)})/", line)
            if head:
                family = head.group(1)
            elif line and not line.startswith(" "):
                family = None
            if family is not None:
                body = line.split("/", 1)[1] if head else line
                names |= {f"{family}/{n}" for n in re.findall(r"\b([a-z_0-9]+\.py)\b", body)}
    return names


@pytest.mark.parametrize("doc", ["docs/ARCHITECTURE.md", "CONTRIBUTING.md"])
def test_every_module_the_docs_name_exists(doc):
    text = (ROOT / doc).read_text()
    named = _named_modules(text)
    assert len(named) >= 8, named  # (the measure reads the text)
    missing = sorted(n for n in named if not (CONVERTERS / n).is_file())
    if doc == "CONTRIBUTING.md":  # its worked examples add these
        missing = [n for n in missing if n != "containers/foo.py"]
    assert not missing, missing
    paths = set(re.findall(r"`((?:tests|docs|converters)/[\w/]+\.(?:py|md))`", text))
    new = {"tests/converters/containers/test_foo.py", "converters/containers/foo.py"}  # (written
    # by the worked example)
    assert not sorted(p for p in paths - new if not (ROOT / p).exists())


def test_the_architecture_picture_lists_every_module_of_every_family():
    named = _named_modules((ROOT / "docs" / "ARCHITECTURE.md").read_text())
    present = {
        f"{family}/{p.name}"
        for family in FAMILIES
        for p in tracked(CONVERTERS / family)
        if p.name != "__init__.py"
    }
    assert sorted(present - named) == []
