"""The capacity drop (replication.studies.capacity): the measures on made-up minute series,
the settings' validation, and real SUMO runs of the calibrated and the capacity-drop roads."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError, DropConfig, scenario_variant
from replication.studies import capacity


def test_onset_needs_consecutive_queued_minutes():
    q = np.array([0, 1, 1, 0, 1, 1, 1, 1], dtype=bool)
    assert capacity.onset(q, 3) == 4
    assert capacity.onset(q, 2) == 1
    assert capacity.onset(q, 5) is None


def test_run_measures_splits_before_and_after_the_onset():
    dc = DropConfig(pre_minutes=2, breakdown_minutes=2, settle_minutes=1, queue_density=8.0)
    q = np.array([3000, 3100, 3050, 2800, 2700, 2650, 2750], dtype=float)
    r = np.array([4, 5, 5, 9, 12, 15, 14], dtype=float)
    m = capacity.run_measures(q, r, np.full(7, 10.0), dc)
    assert m["broke_down"] and m["onset_min"] == 3
    assert m["pre_flow"] == pytest.approx((3100 + 3050) / 2)
    assert m["discharge"] == pytest.approx((2700 + 2650 + 2750) / 3)
    assert m["queued_minutes"] == 3
    free = capacity.run_measures(q, np.full(7, 4.0), np.full(7, 12.0), dc)
    assert not free["broke_down"] and free["pre_flow"] == pytest.approx(q.mean())
    assert np.isnan(free["discharge"])


def test_summary_of_made_up_runs():
    rows = []
    for seed in range(4):
        rows.append({"variant": "x", "demand": 3000.0, "seed": seed, "broke_down": False,
                     "pre_flow": 3000.0 + seed, "discharge": np.nan, "flow": 3000.0})
        rows.append({"variant": "x", "demand": 3300.0, "seed": seed, "broke_down": True,
                     "pre_flow": 3100.0, "discharge": 2700.0 + seed, "flow": 2800.0})
    s = capacity.drop_summary(pd.DataFrame(rows), n_boot=200).iloc[0]
    assert s["capacity"] == pytest.approx(3001.5) and s["capacity_demand"] == 3000.0
    assert s["discharge"] == pytest.approx(2701.5)
    assert s["drop_pct"] == pytest.approx(100 * (3001.5 - 2701.5) / 3001.5)
    assert s["drop_ci_low"] <= s["drop_pct"] <= s["drop_ci_high"]
    assert s["breakdown_demand"] == 3300.0 and s["first_certain"] == 3300.0
    assert "drop of 10.0 %" in capacity.describe(pd.DataFrame([s]))


@pytest.mark.parametrize("kwargs, match", [
    ({"variants": ("nowhere",)}, r"variants must be one of"),
    ({"demands": ()}, r"demands must be a non-empty tuple"),
    ({"demands": (-5.0,)}, r"demands must be in \(0, 20000\] veh/h"),
    ({"start": 1500.0}, r"start must be in \[0, 1200\] s"),
    ({"queue_density": 0.0}, r"queue_density must be in \(0, 100\] veh/cell"),
    ({"breakdown_minutes": 0}, r"breakdown_minutes must be in \[1, 30\]"),
])
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        DropConfig(**kwargs)


@pytest.mark.slow
def test_the_capacity_drop_road_drops_and_the_calibrated_road_does_not():
    """Real SUMO, two demands (below and above the breakdown) and two seeds per road: the
    capacity-drop road discharges at least 5 % less once it queues, the calibrated road
    less than 2 % (docs/calibration.md, "The capacity drop")."""
    dc = DropConfig(demands=(3000.0, 3400.0), seeds=(0, 1))
    drops = {}
    for road in ("capacity_drop", "calibrated"):
        runs = capacity.drop_runs(scenario_variant(road), dc)
        assert not runs[runs["demand"] == 3000.0]["broke_down"].any()
        assert runs[runs["demand"] == 3400.0]["broke_down"].all()
        drops[road] = capacity.drop_summary(runs, n_boot=500).iloc[0]["drop_pct"]
    assert drops["capacity_drop"] > 5.0, drops
    assert abs(drops["calibrated"]) < 2.0, drops
