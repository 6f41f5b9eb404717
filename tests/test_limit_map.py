"""The map of the limit over demand and roads (replication.pipeline.limit_map): the demand
peak in real SUMO, the points' environments, bad settings, one point measured end to end,
and the committed map (its manifest, the bound on every point, its agreement with the
committed limit where the two measure the same states)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError, config_hash, scenario_variant, to_dict
from replication.io import repo_root
from replication.pipeline.limit_map import MapConfig, MapPoint, point_env, run_map, write_map
from replication.sim.scenario import demand_periods

COMMITTED = repo_root() / "data" / "results" / "limit-map"


def test_demand_periods_split_at_the_peak():
    sc = scenario_variant("calibrated", inflow=2400.0, peak_inflow=3600.0, peak_begin=100.0,
                          peak_end=700.0)
    assert demand_periods(sc, 2000.0) == [(0.0, 100.0, 2400.0), (100.0, 700.0, 3600.0),
                                          (700.0, 2000.0, 2400.0)]
    assert demand_periods(scenario_variant("calibrated"), 50.0) == [(0.0, 50.0, 3600.0)]
    flat = scenario_variant("calibrated", inflow=2400.0, peak_inflow=3600.0, peak_end=700.0)
    assert demand_periods(flat, 600.0) == [(0.0, 600.0, 3600.0)]  # the peak outlasts it


def test_a_peak_changes_no_road_without_one():
    plain = scenario_variant("calibrated")
    assert "peak_inflow" not in to_dict(plain)  # the committed roads keep their hashes
    assert config_hash(dataclasses.replace(plain, peak_inflow=0.0)) == config_hash(plain)


@pytest.mark.parametrize("kwargs, field", [
    ({"peak_inflow": 3600.0, "peak_begin": 700.0, "peak_end": 700.0}, "peak_end"),
    ({"peak_inflow": -1.0}, "peak_inflow"),
    ({"peak_end": 700.0}, "peak_inflow"),
])
def test_bad_peaks_are_named(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        scenario_variant("calibrated", **kwargs)


@pytest.mark.parametrize("kwargs, field", [
    ({"states": 0}, "states"),
    ({"demands": (("motorway", (3000.0,)),)}, "road"),
    ({"peaks": (("calibrated", 3000.0, 3600.0),)}, "after the peak"),
    ({"searched": ("calibrated-9999",)}, "searched"),
    ({"search_trials": 2}, "search_trials"),
])
def test_bad_map_settings_are_named(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        MapConfig(**kwargs)


def test_the_paper_demand_point_is_the_evaluations_environment():
    from replication.pipeline.experiments import evaluation_env_config

    assert config_hash(point_env(MapPoint("calibrated", 3600.0))) == \
        config_hash(evaluation_env_config("paper"))
    peak = point_env(MapPoint("capacity_drop", 2400.0, 3600.0))
    assert peak.scenario.hdv_accel == 1.0
    assert peak.scenario.peak_end == peak.scenario.control_start_time + MapConfig().peak_hold
    assert len(MapConfig().points()) == 21


def test_a_map_point_is_a_profile_with_overrides():
    """Training where the room is (issue 35 item 4, docs/assumptions.md A-35-L) is the paper
    profile under ``--set``: its held-out states are the map point's, to the hash."""
    from replication.pipeline.experiments import evaluation_env_config
    from replication.profiles import get_profile

    point = MapPoint("capacity_drop", 2400.0, 3600.0)
    env = point_env(point)
    sets = {"variant": "capacity_drop", "inflow": 2400.0, "peak_inflow": 3600.0,
            "peak_begin": 0.0, "peak_end": env.scenario.peak_end}
    assert env.scenario.peak_end == 700.0  # A-35-L's command
    assert config_hash(evaluation_env_config(get_profile("paper", sets))) == config_hash(env)


def test_the_peak_runs_in_sumo(tmp_path, monkeypatch):
    """The peak's demand is inserted at its rate, and the lower one after it (SUMO's own
    insertion counts over 5-minute halves of a 600 s run)."""
    from replication.studies.calibration import run_uncontrolled

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    sc = scenario_variant("calibrated", inflow=1200.0, peak_inflow=2400.0, peak_end=300.0,
                          warmup=0.0)
    df = run_uncontrolled(sc, seed=0, duration=600.0)
    entered = df["entered"].to_numpy()
    first, second = entered[299], entered[-1] - entered[299]
    assert 180 <= first <= 205 and 90 <= second <= 105, (first, second)


def test_one_point_end_to_end(tmp_path):
    """One state of one point: the references, the fixed rules, the bound (no measured plan
    below it) and a map table of that point."""
    cfg = MapConfig(demands=(("capacity_drop", (3300.0,)),), peaks=(), states=1)
    done = run_map(cfg, tmp_path)
    assert done[0]["point"] == "capacity_drop-3300" and done[0]["searched"] == 1
    b = pd.read_csv(tmp_path / "capacity_drop-3300" / "bound.csv")
    assert (b["below_bound"] == 0).all() and (b["bound_pct"] >= b["found_pct"] - 1e-9).all()
    again = run_map(cfg, tmp_path)
    assert again[0]["searched"] == 0 and again[0]["reused"] == 1  # resumed, nothing redone
    table = write_map(cfg, tmp_path, capacities={"capacity_drop": 3000.0})
    tts = table[table["measure"] == "tts_vehh"].set_index("controller")
    assert tts.loc["bound", "gain_pct"] >= tts.loc["limit", "gain_pct"]
    assert np.isclose(tts.loc["limit", "d_over_c"], 1.1)


needs_map = pytest.mark.skipif(not (COMMITTED / "manifest.json").is_file(),
                               reason="the map is not committed")


@needs_map
def test_committed_map_is_verified_and_bounded():
    from replication.pipeline.limit_map import read_map

    table = read_map(COMMITTED)
    conf = json.loads((COMMITTED / "config.json").read_text())
    names = {p.name for p in MapConfig(**{k: v for k, v in conf.items()}).points()}
    assert set(table["point"]) == names
    bounds = table[table["controller"] == "bound"]
    assert (bounds["below_bound"] == 0).all()
    assert (bounds["n"] >= 16).all()
    for point, g in table[table["measure"] == "tts_vehh"].groupby("point"):
        g = g.set_index("controller")
        assert g.loc["bound", "gain_pct"] >= g.loc["limit", "gain_pct"] - 1e-9, point


@needs_map
def test_committed_map_recomputes(tmp_path):
    """``map.csv`` is what the points' verified folders give."""
    from replication.pipeline.limit_map import read_map

    out = tmp_path / "map"
    shutil.copytree(COMMITTED, out)
    conf = json.loads((COMMITTED / "config.json").read_text())
    committed = read_map(COMMITTED)
    caps = dict(zip(committed["road"], committed["capacity"], strict=False))  # notebook 01's C
    table = write_map(MapConfig(**conf), out, capacities=caps)
    pd.testing.assert_frame_equal(table, committed, check_dtype=False)


@needs_map
def test_the_paper_point_replays_the_committed_limit():
    """The calibrated road at 3600 veh/h is the paper profile's held-out evaluation: its
    Krauss and no-platoon windows are the committed limit's, state by state."""
    lim = repo_root() / "data" / "results" / "limit"
    for state in range(16):
        a = json.loads((COMMITTED / "calibrated-3600" / f"state-{state:03d}.json").read_text())
        b = json.loads((lim / f"state-{state:03d}.json").read_text())
        for ref in ("krauss", "no_platoon"):
            assert a["references"][ref]["1200"]["tts_vehh"] == \
                b["references"][ref]["1200"]["tts_vehh"]


def _made_up_map() -> pd.DataFrame:
    rows = []
    for road, gains in (("calibrated", (0.1, 1.5)), ("capacity_drop", (0.2, 6.0))):
        for k, (demand, gain) in enumerate(zip((2400.0, 3300.0), gains, strict=True)):
            point = f"{road}-{demand:g}"
            for ctrl, g in (("limit", gain), ("bound", gain + 3.0), ("no_platoon", gain / 2),
                            ("rule_stand_entry", gain), ("rule_full_speed", 0.0)):
                rows.append({"point": point, "road": road, "inflow": demand,
                             "peak_inflow": 0.0, "demand": demand, "d_over_c": 0.8 + 0.3 * k,
                             "measure": "tts_vehh", "controller": ctrl, "n": 16,
                             "gain_pct": g, "ci_low": g - 0.5, "ci_high": g + 0.5})
    return pd.DataFrame(rows)


def test_a_road_has_room_only_above_the_threshold():
    from replication.pipeline.report.where import ROOM_PCT, road_verdicts

    v = road_verdicts(_made_up_map()).set_index("road")
    assert not v.loc["calibrated", "room"]  # 1.5 % [1.0, 2.0]: not above 2 %
    assert v.loc["capacity_drop", "room"] and v.loc["capacity_drop", "found_low"] > ROOM_PCT
    assert v.loc["capacity_drop", "point"] == "capacity_drop-3300"
    assert v.loc["capacity_drop", "best_rule"] == "stand_entry"
    assert v.loc["capacity_drop", "bound"] == pytest.approx(9.0)
