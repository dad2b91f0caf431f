"""The shipped Foxglove layout (docs/foxglove/akfs-log.json) names topics and fields that a
processed TUM input really has."""

import json
from pathlib import Path

from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from akfs_log.cli import main
from akfs_log.samples import sample_path

LAYOUT = Path(__file__).parents[1] / "docs" / "foxglove" / "akfs-log.json"


def strings(node):
    if isinstance(node, dict):
        for key, value in node.items():
            yield key
            yield from strings(value)
    elif isinstance(node, list):
        for value in node:
            yield from strings(value)
    elif isinstance(node, str):
        yield node


def test_the_layout_names_only_topics_and_fields_of_an_annotated_output(tmp_path):
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(main, ["process", str(sample_path()), str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    decoded = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = {c.topic for c in reader.get_summary().channels.values()}
        for _, channel, _, msg in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, msg)
    named = {s for s in strings(json.loads(LAYOUT.read_text())) if s.startswith("/")}
    assert {"/camera/rgb", "/akfs/mask", "/akfs/error.error", "/akfs/threshold.threshold"} <= named
    for name in named:
        topic, _, field = name.partition(".")
        assert topic in topics, name
        if field:
            assert hasattr(decoded[topic], field), name
