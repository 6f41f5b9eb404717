"""Issue 21: a fuel measure that cannot be gamed, longer windows and the fixed trip set
(real SUMO through libsumo, the quick profile's held-out states)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError, EvalConfig
from replication.pipeline.experiments import evaluation_env_config
from replication.studies.evaluation import (
    Controller,
    evaluate,
    fuel_reduction,
    idle_rate,
    record_controller,
    recording_key,
    recording_path,
    reference_controllers,
    trips_recording_path,
)
from replication.studies.trips import evaluate_trips, load_trips, trip_controllers

STATES = [0, 1]
KRAUSS = Controller("krauss", "krauss", "krauss", stem="krauss")
STAND = Controller("stand_entry", "stand_entry", "policy", stem="stand_entry")


@pytest.fixture(scope="module")
def cfg():
    return evaluation_env_config("quick")


@pytest.fixture(scope="module")
def ev():
    return EvalConfig()


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("trips")


@pytest.fixture(scope="module")
def evaluated(cfg, ev, root):
    """Krauss and the stand-at-the-entry rule on two held-out states: the trip-set rollouts
    (which write the windows too) and the ordinary evaluation of those windows."""
    trips = evaluate_trips(cfg, [KRAUSS, STAND], STATES, ev, root, workers=1)
    windows = fuel_reduction(evaluate(cfg, [KRAUSS, STAND], STATES, ev, root, workers=1))
    return trips, windows


def test_the_idle_rate_is_sumo_s_fuel_of_a_standing_vehicle(cfg, ev, root, evaluated) -> None:
    """The rate measured on a probe equals the platoon's own fuel while it stands still
    (the platoon's vType has the same emission class), step by step."""
    rate = idle_rate(cfg)
    assert 0.1 < rate < 2.0  # ml/s (2.4 l/h for HBEFA4/PC_petrol_Euro-4 in SUMO 1.28)
    df = load_trips(cfg, STAND, 0, ev, root)
    v = df["v_p"].to_numpy()
    still = np.flatnonzero((v[1:] == 0) & (v[:-1] == 0)) + 1  # at rest, no acceleration
    assert len(still) > 100  # it stands for most of its 400 s episode
    assert np.allclose(df["fuel_platoon"].to_numpy()[still], rate * cfg.scenario.dt,
                       rtol=1e-12)


def test_standing_at_the_entry_gains_only_under_the_old_fuel(evaluated) -> None:
    """The loophole of issue 21: standing just past the entry moves vehicles into SUMO's
    insertion backlog, where they burn nothing; the old network fuel falls against Krauss
    on every state, the backlog-corrected one and the trip set's fuel do not."""
    trips, windows = evaluated
    w = windows.set_index(["controller", "episode"])
    t = trips.set_index(["controller", "episode"])
    for i in STATES:
        old_k, old_s = w.loc[("krauss", i), "fuel_all_L"], w.loc[("stand_entry", i), "fuel_all_L"]
        assert old_s < 0.95 * old_k  # a "saving" of more than 5 %
        assert w.loc[("stand_entry", i), "pending_mean"] > w.loc[("krauss", i), "pending_mean"]
        assert (w.loc[("stand_entry", i), "fuel_all_backlog_L"]
                >= w.loc[("krauss", i), "fuel_all_backlog_L"])
        assert t.loc[("stand_entry", i), "trip_fuel_all_L"] >= t.loc[("krauss", i),
                                                                     "trip_fuel_all_L"]
        assert (t.loc[("stand_entry", i), "fuel_all_backlog_L_w600"]
                == pytest.approx(w.loc[("stand_entry", i), "fuel_all_backlog_L"], rel=1e-12))


def test_the_window_is_the_first_steps_of_the_longer_rollout(cfg, ev, root, evaluated,
                                                             tmp_path) -> None:
    """Deterministic SUMO: the window written from the trip-set rollout's first 600 s is the
    same to the byte as a rollout of the window alone; the trip set is every vehicle loaded
    in the window, all followed until they left (before the cap)."""
    trips, _ = evaluated
    for ctrl in (KRAUSS, STAND):
        alone = record_controller(cfg, ctrl, [1], ev, tmp_path)[0]
        assert alone.read_bytes() == recording_path(cfg, ctrl, 1, ev, root).read_bytes()
    steps = round(ev.window / cfg.scenario.dt)
    assert (trips["trip_n"] == steps * cfg.scenario.inflow / 3600.0).all()  # uniform demand
    assert (trips["trip_unfinished"] == 0).all() and (trips["rollout_s"] >= 1200).all()
    # the two kinds of recording have different keys: neither is ever read as the other
    from replication.sim.rollout import recording_ok

    assert not recording_ok(trips_recording_path(cfg, KRAUSS, 0, ev, root),
                            recording_key(cfg, KRAUSS, 0, ev))


def test_time_spent_differs_by_the_time_integral_of_arrivals(cfg, ev, root, evaluated) -> None:
    """With the same vehicles loaded (SUMO loads at a fixed rate whatever the platoon does),
    vehicles present at step k are N(0) + loaded(k) - arrived(k), so over any window
    TTS(A) - TTS(B) = dt * sum_k (arrived_B(k) - arrived_A(k)) (cumulative arrivals)."""
    dt = cfg.scenario.dt
    for i in STATES:
        a, b = (load_trips(cfg, c, i, ev, root) for c in (STAND, KRAUSS))
        for w in (ev.window, *ev.long_windows):
            n = round(w / dt)
            ra, rb = a.iloc[1:n + 1], b.iloc[1:n + 1]
            assert (ra["trip_loaded"].to_numpy() == rb["trip_loaded"].to_numpy()).all()
            tts = [float((r["n_hdv"] + r["n_pending"]).sum()) * dt for r in (ra, rb)]
            arr = [np.cumsum(r["arrived_hdv"].to_numpy()) for r in (ra, rb)]
            assert tts[0] - tts[1] == dt * float((arr[1] - arr[0]).sum())


def test_counts_and_time_spent_match_sumo_s_summary_output(cfg, ev, root, evaluated,
                                                           tmp_path) -> None:
    """SUMO's own --summary-output over one Krauss window: vehicles running (ours plus the
    platoon), waiting to be inserted, loaded and arrived per step, and the total time spent,
    agree with the recorded window."""
    from replication.sim.env import PlatoonEnv
    from replication.sim.sumo_sim import Simulation

    env = PlatoonEnv(cfg)
    state, files = env.warmup_state(0), env.files
    out = tmp_path / "summary.xml"
    sim = Simulation(files, cfg.scenario, extra_args=("--summary-output", str(out)))
    try:
        sim.start(state=state)
        for _ in range(round(ev.window / cfg.scenario.dt)):
            sim.step()
    finally:
        sim.close()
    summary = {round(float(e.get("time"))): {k: float(v) for k, v in e.attrib.items()}
               for e in ET.parse(out).getroot().iter("step")}
    rec = load_trips(cfg, KRAUSS, 0, ev, root).iloc[: round(ev.window / cfg.scenario.dt) + 1]
    times = rec["time"].round().astype(int).to_numpy()
    # SUMO labels a step's line with the time the step began (libsumo's time after it, - dt)
    assert sorted(summary) == list(times[:-1])
    rows = list(range(2, len(rec)))  # from the second step: the first has no line before it
    s = {key: np.array([summary[times[k - 1]][key] for k in rows]) for key in
         ("running", "waiting", "loaded", "arrived")}
    prev = {key: np.array([summary[times[k - 2]][key] for k in rows]) for key in
            ("loaded", "arrived")}
    r = rec.iloc[rows]
    assert (s["waiting"] == r["n_pending"]).all()
    assert (s["loaded"] - prev["loaded"] == r["trip_loaded"]).all()
    platoon = s["running"] - r["n_hdv"].to_numpy()  # SUMO's running counts the platoon
    assert set(np.unique(platoon)) <= {0, 1}
    episode = r["in_episode"].to_numpy() & ~r["terminated"].eq(True).to_numpy()
    assert (platoon[episode] == 1).all()
    platoon_arrivals = s["arrived"] - prev["arrived"] - r["arrived_hdv"].to_numpy()
    assert set(np.unique(platoon_arrivals)) <= {0, 1} and platoon_arrivals.sum() <= 1
    # total time spent by the human-driven vehicles over those steps, ours and SUMO's
    ours = float((r["n_hdv"] + r["n_pending"]).sum()) * cfg.scenario.dt
    theirs = float((s["running"] - platoon + s["waiting"]).sum()) * cfg.scenario.dt
    assert ours == theirs and ours > 0


@pytest.mark.parametrize("override, match", [
    ({"long_windows": (500.0,)}, r"long_windows must be in \[600"),
    ({"long_windows": (1200.0, 900.0)}, r"long_windows must be increasing"),
    ({"trip_cap": 1000.0}, r"trip_cap must be in \[1200"),
    ({"trip_references": ("fast",)}, r"trip_references must be one of"),
])
def test_bad_trip_settings_are_named(override, match) -> None:
    with pytest.raises(ConfigError, match=match):
        EvalConfig(**override)


@pytest.mark.parametrize("override, match", [
    ({"long_windows": (900.5,)}, r"long_windows must be a multiple of dt = 1 s"),
    ({"trip_cap": 5000.0}, r"trip_cap must be in \[1200, 1740\] s"),
])
def test_trip_settings_the_road_cannot_run_fail_before_sumo(cfg, tmp_path, override,
                                                            match) -> None:
    ev = EvalConfig(**override)
    with pytest.raises(ConfigError, match=match):
        evaluate_trips(cfg, reference_controllers(ev), [0, 1], ev, tmp_path)
    assert not any(tmp_path.iterdir())


def test_the_trip_set_adds_the_stand_at_the_entry_rule_once() -> None:
    ev = EvalConfig()
    names = [c.name for c in trip_controllers(reference_controllers(ev), ev)]
    assert names == [*ev.references, "stand_entry"]
    assert "stand_entry" not in ev.references  # not in the sweep nor on the training states


@pytest.mark.slow
def test_the_cells_left_unread_after_the_window_change_no_other_column(cfg, ev) -> None:
    """The trip-set rollout reads the cells only during the window (``observe_until``): every
    network and trip column, every row, is that of the rollout observed throughout, and the
    state columns are the same up to the window and NaN after it."""
    import dataclasses

    from replication.sim.env import PlatoonEnv
    from replication.sim.rollout import state_columns, window_rollout
    from replication.studies.evaluation import _trip_steps, make_policy

    ctrl = next(c for c in reference_controllers(ev) if c.name == "max_accel")
    horizon, cap = _trip_steps(cfg, ev)
    steps = round(ev.window / cfg.scenario.dt)
    env = PlatoonEnv(dataclasses.replace(cfg, platoon_control="agent"))
    try:
        runs = [window_rollout(env, make_policy(ctrl, cfg, ev, 0), horizon, 0, seed=0,
                               trips=(steps, cap), observe_until=until)
                for until in (None, steps)]
    finally:
        env.close()
    full, part = runs
    cells = state_columns(cfg.scenario.n_cells)
    assert len(full) == len(part) > steps + 1
    pd.testing.assert_frame_equal(full.drop(columns=cells), part.drop(columns=cells))
    pd.testing.assert_frame_equal(full[cells].iloc[:steps + 1], part[cells].iloc[:steps + 1])
    assert part[cells].iloc[steps + 1:].isna().all().all()
    assert not full[cells].iloc[steps + 1:].isna().any().any()
