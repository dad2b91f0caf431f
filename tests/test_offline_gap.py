"""The default strategy's longest gap in seconds (``max_gap_s``), budget or not: what users who
fuse depth ask of a plan (docs/EVALUATION.md)."""

import math

import numpy as np
import pytest

from akfs_log.errors import ConfigError
from akfs_log.selection.registry import make_selector
from akfs_log.synthetic import render_frames


@pytest.fixture(scope="module")
def parked():
    """stop-and-go at the analysis width: parked for its first fifth, then moving (30 Hz)."""
    return [r.frame for r in render_frames("stop-and-go", frames=90, size=(64, 48), seed=0)]


@pytest.mark.parametrize("seconds", [0.5, 1.0])
def test_no_gap_of_a_budget_s_plan_is_longer_than_max_gap_s(parked, seconds):
    free = make_selector("optimal").analyse(parked, 8, len(parked))
    capped = make_selector("optimal", max_gap_s=seconds).analyse(parked, 8, len(parked))
    stamps = np.array([f.timestamp_ns for f in parked]) / 1e9
    longest = lambda keys: max(np.diff([*stamps[list(keys)], stamps[-1]]))  # noqa: E731
    assert longest(free.keyframes) > 1.0  # without it, the parked start stands on one frame
    assert len(capped.keyframes) == 8  # the budget is still met exactly
    assert longest(capped.keyframes) <= seconds + 1e-6
    assert capped.cost >= free.cost - 1e-12  # a bound the free plan breaks costs the views


def test_the_cap_in_frames_is_the_frames_of_the_mean_interval_that_fit(parked):
    selector = make_selector("optimal", max_gap_s=0.5)
    selector.analyse(parked, 8, len(parked))
    table = selector.table
    assert table.frames_within(0.5) == 15  # 30 Hz
    assert table.frames_within(0.01) == 1
    assert table.frames_within(math.inf) == len(parked)


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_a_max_gap_s_that_is_not_a_positive_number_is_refused_by_name(value):
    with pytest.raises(ConfigError, match="`max_gap_s` must be a number > 0"):
        make_selector("optimal", max_gap_s=value)
