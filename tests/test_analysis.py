"""Analytic checks of the learning-curve analysis (replication.studies.analysis)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from replication.studies.analysis import (
    TIMEOUT_LINE,
    curves_over_seeds,
    learning_curve,
    line_marks_timeouts,
    marked_timeout_free_step,
    timeout_free_step,
)


def _metrics(rewards: list[float], lengths: int = 100, timed_out: list[bool] | None = None
             ) -> pd.DataFrame:
    steps = np.cumsum(np.full(len(rewards), lengths))
    if timed_out is None:
        timed_out = [r <= TIMEOUT_LINE for r in rewards]
    return pd.DataFrame({"step": steps, "reward": rewards, "timed_out": timed_out})


def test_learning_curve_is_the_rolling_mean_at_the_last_finished_episode() -> None:
    m = _metrics([-10.0, -20.0, -30.0, -40.0])  # episodes end at steps 100, 200, 300, 400
    out = learning_curve(m, np.array([50.0, 100.0, 250.0, 400.0, 1000.0]), window=2)
    assert math.isnan(out[0])  # before the first episode ends
    np.testing.assert_allclose(out[1:], [-10.0, -15.0, -35.0, -35.0])


def test_curves_over_seeds_mean_and_spread() -> None:
    a, b = _metrics([-10.0, -10.0]), _metrics([-30.0, -30.0])
    c = curves_over_seeds([a, b], total_steps=200, points=2, window=1)
    np.testing.assert_allclose(c["step"], [100.0, 200.0])
    np.testing.assert_allclose(c["mean"], [-20.0, -20.0])
    np.testing.assert_allclose(c["min"], [-30.0, -30.0])
    np.testing.assert_allclose(c["max"], [-10.0, -10.0])
    assert c["n"].tolist() == [2, 2]


@pytest.mark.parametrize("rewards, expected", [
    ([-500.0] * 5, 100.0),  # never below the line: from the first episode end
    # rolling means -4000, -4000, -4000, -3125, -2600, ...: above the line from episode 5
    ([-4000.0] * 3 + [-500.0] * 20, 500.0),
    ([-500.0] * 5 + [-40000.0], math.nan),  # the last episode drags the mean down
])
def test_timeout_free_step(rewards: list[float], expected: float) -> None:
    got = timeout_free_step(_metrics(rewards), window=10)
    assert (math.isnan(got) and math.isnan(expected)) or got == expected


def test_line_marks_timeouts_only_when_it_splits_them_from_arrivals() -> None:
    assert line_marks_timeouts(_metrics([-4000.0, -500.0, -300.0]))
    # a smaller timeout penalty: a timed-out episode above the line
    assert not line_marks_timeouts(_metrics([-700.0, -300.0], timed_out=[True, False]))
    # fuel of every vehicle (fuel_mode="vehicles"): arrivals below the line
    assert not line_marks_timeouts(_metrics([-25000.0, -16000.0], timed_out=[True, False]))
    assert line_marks_timeouts(_metrics([-500.0, -300.0]))  # no timeouts at all


def test_marked_timeout_free_step_is_nan_where_the_line_does_not_mark() -> None:
    marked = _metrics([-4000.0] * 3 + [-500.0] * 20)
    assert marked_timeout_free_step(marked) == (500.0, True)
    step, marks = marked_timeout_free_step(_metrics([-700.0, -300.0], timed_out=[True, False]))
    assert math.isnan(step) and not marks  # timeout_free_step alone would say 100
