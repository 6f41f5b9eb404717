"""The limit's upper bound (replication.studies.bound): the min-plus closure on made-up
curves, every feasible departure curve below it, and on one committed state in real SUMO: the
derivation reproduces and no searched plan beats it."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from replication.studies import bound


def test_headway_envelope_is_sumos_capacity_formula():
    # tau 1.5 s, 5 m + 2.5 m at 15 m/s: 2.0 s per vehicle and lane, one at the line already
    E = bound.headway_envelope(10, lanes=2, tau=1.5, length=5.0, min_gap=2.5, v_max=15.0,
                               dt=1.0)
    assert E[0] == 0 and list(E[1:6]) == [2, 4, 4, 6, 6]


def test_envelope_is_the_most_seen_in_each_lag():
    D1 = np.array([0, 1, 1, 3, 4, 4])
    D2 = np.array([0, 0, 2, 2, 2, 5])
    E = bound.envelope([D1, D2], 7)
    assert list(E[:6]) == [0, 3, 3, 3, 5, 5]
    assert E[6] == E[5] + E[1] and E[7] == E[6] + E[1]  # past the curves: the peak rate


def test_departure_bound_is_the_closure():
    P = np.array([0, 10, 10, 10, 10, 10])
    E = np.array([0, 2, 3, 5, 6, 8])
    D = bound.departure_bound(P, E)
    assert list(D) == [0, 2, 3, 5, 6, 8]
    D = bound.departure_bound(np.array([0, 1, 1, 9, 9, 9]), E)
    assert list(D) == [0, 1, 1, 3, 4, 6]  # held to 1 by presence, then the envelope from there


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.integers(0, 3), min_size=20, max_size=60), hs.integers(0, 5),
       hs.integers(1, 8))
def test_every_feasible_curve_lies_below_the_bound(per_step, present, travel):
    """Any departure curve that respects the envelope it was measured from and presence
    (vehicles on the road at the reset, later ones only after ``travel`` steps) is below the
    bound, so its total time spent is above the bound's."""
    a = np.array([0, *per_step], dtype=float)
    D = np.cumsum(a)
    n_road = np.full(len(a), float(present))
    n_pending = np.zeros(len(a))
    L = np.concatenate([[0.0], np.cumsum(np.ones(len(a) - 1) * 3.0)])
    P = bound.presence_cap(present, 0.0, L, travel)
    D = np.minimum(D, P)  # a feasible curve: cut to presence
    a = np.diff(D, prepend=0.0)
    E = bound.envelope([D], len(a) - 1)
    D_ub = bound.departure_bound(P, E)
    assert (D <= D_ub + 1e-9).all()
    n_road = n_road + L - D  # the state this curve leaves, with the same loading
    b = bound.tts_lower_bound(n_road, n_pending, a, E, travel, 1.0, [len(a) - 1])
    (w,) = b
    assert b[w]["violations"] == 0 and b[w]["gain_bound_pct"] >= -1e-9


@pytest.mark.slow
def test_the_bound_of_a_committed_state_holds_in_sumo():
    """State 0 of the committed search: Krauss's window through the committed envelope gives
    bound.csv's rows again, and the searched best plan, replayed in SUMO, does not beat it."""
    from replication.config import EvalConfig
    from replication.io import repo_root
    from replication.pipeline.experiments import evaluation_controllers, evaluation_env_config
    from replication.sim.env import PlatoonEnv
    from replication.sim.rollout import window_rollout
    from replication.studies.evaluation import load_window
    from replication.studies.limit import Plan, plan_policy

    folder = repo_root() / "data" / "results" / "limit"  # the committed search
    table = pd.read_csv(folder / "bound.csv")
    env_E = pd.read_csv(folder / "envelope.csv")
    assert (table["below_bound"] == 0).all()  # no searched plan of any search beats it
    assert (table["bound_pct"] >= table["found_pct"]).all()
    assert (env_E["measured"] <= env_E["headway"]).all()  # the headway bound is looser
    cfg = evaluation_env_config("paper")
    sc = cfg.scenario
    krauss = next(c for c in evaluation_controllers("paper", {}) if c.name == "krauss")
    rec = load_window(cfg, krauss, 0, EvalConfig(window=1200.0, long_windows=()))
    r = rec[["n_hdv", "n_pending", "arrived_hdv"]].to_numpy(dtype=float)
    travel = int(np.ceil(sc.road_length / sc.speed_limit / sc.dt))
    mine = bound.tts_lower_bound(r[:, 0], r[:, 1], r[:, 2], env_E["measured"].to_numpy(),
                                 travel, sc.dt, (600, 900, 1200))
    rows = table[table["state"] == 0].set_index("window")
    for w, b in mine.items():
        assert b["tts_bound_vehh"] == pytest.approx(rows.loc[float(w), "bound_tts"], rel=1e-12)
    doc = json.loads((folder / "state-000.json").read_text())
    plan = Plan.from_dict(doc["best"]["plan"])
    env = PlatoonEnv(cfg)
    try:
        df = window_rollout(env, plan_policy(plan, cfg), 1200, 0, seed=0)
    finally:
        env.close()
    for w in (600, 900, 1200):
        tts = float((df["n_hdv"] + df["n_pending"]).iloc[1:w + 1].sum()) / 3600.0
        assert tts == pytest.approx(doc["best"]["measures"][f"{w}"]["tts_vehh"], rel=1e-12)
        assert tts >= rows.loc[float(w), "bound_tts"]
