"""Property tests of the TUM text parsers: whatever rgb.txt, depth.txt, groundtruth.txt,
associations.txt or camera.json hold, reading the folder yields frames or raises InputError /
ConfigError; never another exception."""

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from akfs_log.cli import main
from akfs_log.converters.containers.tum import TumSource
from akfs_log.converters.containers.tum_lists import parse_stamp
from akfs_log.errors import ConfigError, InputError

NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e999999999", "-0", "1700000000.1", "0x10", "", "."]),
)
WORD = st.one_of(
    NUMBER,
    st.text(min_size=0, max_size=12),
    st.sampled_from(["rgb/x.png", "../rgb.txt", "/etc/passwd", "rgb", "depth/", "a\x00b"]),
)
LINE = st.lists(WORD, max_size=9).map(" ".join)
TEXT = st.one_of(st.text(max_size=200), st.lists(LINE, max_size=8).map("\n".join))


@pytest.fixture(scope="module")
def folder():
    root = Path(tempfile.mkdtemp()) / "seq"
    result = CliRunner().invoke(
        main, ["synth", str(root), "--frames", "6", "--size", "32x24", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    yield root
    shutil.rmtree(root.parent)


def read_all(root: Path) -> None:
    try:
        source = TumSource(root)
        source.preview()
        list(source)
    except (InputError, ConfigError):
        pass


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.sampled_from(["rgb.txt", "depth.txt", "groundtruth.txt", "associations.txt"]),
    header=st.booleans(),
    content=TEXT,
)
def test_any_list_file_gives_frames_or_an_input_error(folder, tmp_path, name, header, content):
    root = tmp_path / "seq"
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(folder, root)
    (root / name).write_text(("# a comment\n" if header else "") + content, errors="surrogatepass")
    read_all(root)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    key=st.sampled_from(["fx", "fy", "cx", "cy", "width", "height", "distortion", "depth_scale"]),
    value=st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**20), 10**20),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=8),
        st.lists(st.one_of(st.floats(), st.text(max_size=3)), max_size=6),
    ),
)
def test_any_camera_json_value_gives_frames_or_an_input_error(folder, tmp_path, key, value):
    root = tmp_path / "seq"
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(folder, root)
    camera = json.loads((root / "camera.json").read_text())
    camera[key] = value
    (root / "camera.json").write_text(json.dumps(camera))
    read_all(root)


@given(text=st.one_of(NUMBER, st.text(max_size=30)))
def test_parse_stamp_returns_int64_nanoseconds_or_raises_value_error(text):
    try:
        ns = parse_stamp(text)
    except ValueError:
        return
    assert isinstance(ns, int) and 0 <= ns < 2**63
