"""``akfs_log.select``: the default's keyframes of a log in one call, the same as ``process``
decides them."""

from __future__ import annotations

import json

import pytest
from helpers import run

import akfs_log
from akfs_log.converters import open_source
from akfs_log.samples import sample_path


def processed(tmp_path, *flags: str) -> dict:
    summary = tmp_path / "summary.json"
    done = run("process", sample_path(), tmp_path / "out.mcap", "--quiet", "--summary", summary,
               *flags)  # fmt: skip
    assert done.exit_code == 0, done.output
    return json.loads(summary.read_text())


@pytest.mark.parametrize(
    ("budget", "flags"),
    [({}, ()), ({"keyframes": 12}, ("--keyframes", "12")),
     ({"target_kfcr": 95.0}, ("--target-kfcr", "95"))],
)  # fmt: skip
def test_select_keeps_the_keyframes_process_keeps_on_the_sample(tmp_path, budget, flags):
    chosen = akfs_log.select(sample_path(), **budget)
    summary = processed(tmp_path, *flags)
    assert chosen.keyframe_indices == summary["keyframe_indices"]
    assert chosen.keyframe_timestamps_ns == summary["keyframe_timestamps_ns"]
    assert chosen.frames == summary["frames"] == len(chosen.frame_costs)
    assert chosen.summary["kfcr"] == pytest.approx(summary["kfcr"])
    cost = summary["frame_cost"]  # what process reports of the plan's dropped frames
    assert chosen.summary["worst_frame_cost"] == pytest.approx(cost["worst"], rel=1e-9)
    assert chosen.summary["mean_frame_cost"] == pytest.approx(cost["mean"], rel=1e-9)
    kept = set(chosen.keyframe_indices)
    for index, cost in zip(chosen.frame_indices, chosen.frame_costs, strict=True):
        assert (cost == 0) if index in kept else (cost > 0), (index, cost)


def test_frames_in_memory_select_as_their_log_does():
    frames = list(open_source(sample_path()))
    assert (
        akfs_log.select(frames, keyframes=10).keyframe_indices
        == akfs_log.select(sample_path(), keyframes=10).keyframe_indices
    )


def test_a_bound_on_each_frame_s_cost_keeps_every_dropped_frame_under_it():
    loose = akfs_log.select(sample_path(), keyframes=8)
    bound = loose.summary["worst_frame_cost"] * 0.8
    tight = akfs_log.select(sample_path(), max_frame_error=bound)
    assert max(tight.frame_costs) <= bound
    assert len(tight.keyframe_indices) > 8  # the bound costs keyframes the budget did not keep


def test_an_online_strategy_s_costs_are_its_errors_against_the_keyframe():
    chosen = akfs_log.select(sample_path(), strategy="uniform", keyframes=12)
    assert chosen.keyframe_indices == list(range(0, 120, 10))
    assert chosen.strategy == "uniform" and len(chosen.frame_costs) == 120


@pytest.mark.parametrize(
    ("kwargs", "said"),
    [
        ({"keyframes": 5, "target_kfcr": 90}, "alternatives"),
        ({"keyframes": 5, "max_frame_error": 0.1}, "alternatives"),
        ({"max_frame_error": 0.1, "strategy": "uniform"}, "max_frame_error"),
        ({"rgb_tpoic": "/x"}, "unknown source option 'rgb_tpoic'"),
        ({"strategy": "nope"}, "nope"),
    ],
)
def test_bad_options_are_a_config_error_that_names_them(kwargs, said):
    with pytest.raises(akfs_log.ConfigError, match=said):
        akfs_log.select(sample_path(), **kwargs)


def test_a_missing_log_is_an_input_error(tmp_path):
    with pytest.raises(akfs_log.InputError, match=r"does not exist|not found|no such"):
        akfs_log.select(tmp_path / "nothing.mcap")
