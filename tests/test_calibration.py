"""Calibration: the statistics (fast) and the breakdown of the lane drop in SUMO (slow).

The slow thresholds come from ``scripts/calibrate.py`` (docs/calibration.md), seeds 0-4:
calibrated discharge 2946-3018 veh/h, share of the traverse above 10 veh/cell 0.40-0.54
(seed 0: 0.48), peak 16 veh/cell, two-lane peak 5, traverse 141-271 s; the literal variant
serves its whole 3600 veh/h demand (discharge 3600 veh/h over 300-900 s, seeds 0-2) and never
exceeds 7 veh/cell.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from replication.config import scenario_variant
from replication.studies.calibration import (
    _crossings,
    acceptance,
    congestion_stats,
    density_matrix,
    episode_summary,
    inflow_sweep,
    run_uncontrolled,
)

# -- fast ------------------------------------------------------------------------------


def test_congestion_stats_synthetic() -> None:
    rho = np.full((10, 4), 3.0)
    rho[:6, 1] = 12.0  # cell 2 congested for 60 % of the steps
    rho[8, 3] = 17.0  # cell 4 spikes once
    s = congestion_stats(rho, threshold=10.0, min_share=0.4)
    np.testing.assert_allclose(s["share_above"], [0.0, 0.6, 0.0, 0.1])
    assert s["peak"] == 17.0
    assert s["peak_cell"] == 4
    assert s["congested_cells"] == [2]
    assert s["max_share"] == pytest.approx(0.6)
    assert s["any_share"] == pytest.approx(0.7)
    np.testing.assert_allclose(s["mean"], [3.0, 8.4, 3.0, 4.4])
    # the threshold is strict: exactly 10 is not congested
    assert congestion_stats(np.full((3, 2), 10.0))["max_share"] == 0.0


def test_congestion_stats_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        congestion_stats(np.zeros(5))
    with pytest.raises(ValueError, match="shape"):
        congestion_stats(np.zeros((0, 3)))


def test_crossings_use_the_euler_update() -> None:
    # x(t+1) = x(t) + v(t+1) dt: a vehicle at 706 m with 2 m/s was at 704 m
    pos = np.array([706.0, 710.0, 704.0, 705.0])
    speed = np.array([2.0, 3.0, 1.0, 0.0])
    assert _crossings(pos, speed, 1.0, 705.0) == 1  # only the first; the last sits on it
    assert _crossings(pos, speed + 10.0, 1.0, 705.0) == 3


def test_acceptance_flags() -> None:
    good = {"up_max_share": 0.5, "peak": 16.0, "down_peak": 5.0, "down_mean_speed": 12.0,
            "jam_at_entry": 14.0, "traverse_s": 200.0, "depart_delay_s": 3.0}
    assert acceptance(good)["all"]
    bad = {**good, "traverse_s": float("nan"), "down_peak": 12.0}
    flags = acceptance(bad)
    assert not flags["all"] and not flags["traverse"] and not flags["downstream"]
    assert flags["up_share"] and flags["peak"]


# -- slow: real SUMO ---------------------------------------------------------------------


@pytest.mark.slow
def test_calibrated_variant_congests_upstream_and_flows_downstream() -> None:
    cfg = scenario_variant("calibrated")
    df = run_uncontrolled(cfg, seed=0, duration=cfg.control_start_time + 600.0)
    n_main = round(cfg.main_length / cfg.dx)
    assert density_matrix(df).shape == (len(df), cfg.n_cells)
    s = episode_summary(df, cfg)
    assert s["arrived"]
    assert 100.0 <= s["traverse_s"] <= 400.0
    # a three-lane cell above 10 veh/cell for a sizeable share of the traverse
    assert s["up_max_share"] >= 0.3
    assert 14.0 <= s["peak"] <= 20.0 and s["peak_cell"] <= n_main
    assert s["jam_at_entry"] >= 10.0  # the jam is there when the platoon arrives
    # the two-lane cells downstream flow
    assert s["down_peak"] < 10.0
    assert s["down_mean_speed"] > 8.0
    assert s["depart_delay_s"] <= 30.0  # insertion is not stalled


@pytest.mark.slow
def test_literal_lane_drop_serves_demand_and_calibrated_breaks_down() -> None:
    paper = inflow_sweep(scenario_variant("paper"), [3600.0], [0], 900.0, (300.0, 900.0))
    cal = inflow_sweep(scenario_variant("calibrated"), [3600.0], [0], 900.0, (300.0, 900.0))
    p, c = paper.iloc[0], cal.iloc[0]
    # literal: the whole demand passes the drop (measured 3600 veh/h), no queue
    assert p["discharge_rate"] > 3400.0
    assert p["max_density_upstream"] < 10.0
    # calibrated: the drop discharges ~2950-3020 veh/h with a queue upstream
    assert 2600.0 < c["discharge_rate"] < 3300.0
    assert c["max_density_upstream"] >= 14.0
    assert p["discharge_rate"] - c["discharge_rate"] > 300.0


@pytest.mark.slow
def test_the_sweep_over_fresh_processes_has_the_rows_of_one_process() -> None:
    """Each demand in its own fresh process (``workers``) gives the rows of the sweep run in
    this process, value for value and in order: a run depends on its demand and seed only
    (the second demand's seed-0 run comes after another simulation in this process)."""
    cfg = scenario_variant("calibrated")
    args = ([3000.0, 4200.0], [0, 1], 240.0, (60.0, 240.0))
    one = inflow_sweep(cfg, *args)
    over = inflow_sweep(cfg, *args, workers=2)
    assert len(one) == 4 and list(one["inflow"]) == [3000.0, 3000.0, 4200.0, 4200.0]
    pd.testing.assert_frame_equal(one, over, check_exact=True)
