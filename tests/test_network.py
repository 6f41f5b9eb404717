"""The whole road over a fixed window (issue 10): real SUMO through libsumo."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError, EvalConfig
from replication.pipeline.experiments import env_config
from replication.profiles import get_profile
from replication.sim.env import PlatoonEnv
from replication.sim.rollout import NETWORK_KEYS, rollout, state_columns, window_rollout


@pytest.fixture(scope="module")
def cfg():
    return env_config("quick")


@pytest.mark.slow
def test_the_window_starts_with_exactly_the_paper_episode(cfg) -> None:
    env = PlatoonEnv(cfg)
    try:
        policy = lambda obs: 8 if obs[1] < 12 else 5  # noqa: E731 - a fixed, simple policy
        ep = rollout(env, policy, seed=0, warmup_index=0)
        win = window_rollout(env, policy, 600, 0, seed=0)
    finally:
        env.close()
    assert len(win) == 601 and win["in_episode"].sum() == len(ep) - 1
    head = win.iloc[: len(ep)]
    cols = ["step", *state_columns(cfg.scenario.n_cells), "reward", "fuel"]
    pd.testing.assert_frame_equal(head[cols].iloc[1:].reset_index(drop=True),
                                  ep[cols].iloc[1:].reset_index(drop=True), check_dtype=False)
    after = win.iloc[len(ep):]
    assert after["fuel_platoon"].eq(0).all()  # the platoon left the road
    assert (win["n_hdv"] > 50).all() and win["fuel_hdv"].iloc[1:].gt(0).all()
    assert set(NETWORK_KEYS) <= set(win.columns)
    assert (np.diff(win["time"]) == cfg.scenario.dt).all()


@pytest.mark.slow
def test_no_platoon_and_the_release_after_a_timeout(cfg) -> None:
    short = dataclasses.replace(cfg, time_limit=20)
    env = PlatoonEnv(short)
    try:
        gone = window_rollout(env, None, 60, 1, seed=1, remove_platoon=True)
        stuck = window_rollout(env, lambda obs: 0, 60, 1, seed=1)  # brakes to a stop
    finally:
        env.close()
    assert not gone["in_episode"].any() and gone["fuel_platoon"].eq(0).all()
    assert stuck["truncated"].fillna(False).astype(bool).sum() == 1
    end = int(stuck.index[stuck["truncated"].fillna(False).astype(bool)][0])
    # handed back to SUMO's car-following after the timeout: it drives on
    assert stuck["x_p"].iloc[-1] > stuck["x_p"].iloc[end]
    assert stuck["fuel_platoon"].iloc[end + 1:].gt(0).any()


@pytest.mark.slow
def test_same_state_same_recording(cfg, tmp_path) -> None:
    from replication.studies.evaluation import Controller, record_controller

    ctrl = Controller("random", "random", "policy", stem="random")
    ev = EvalConfig()
    first = record_controller(cfg, ctrl, [1], ev, tmp_path)[0]
    data = first.read_bytes()
    first.unlink()
    again = record_controller(cfg, ctrl, [1], ev, tmp_path)[0]
    assert again.read_bytes() == data


@pytest.mark.parametrize("override, match", [
    ({"window": 100.0}, r"window must be >= the longest episode.*400"),
    ({"references": ("krauss", "fast")}, r"references must be one of"),
    ({"references": ("random",)}, r"references must contain 'krauss'"),
    ({"eval_states": 1}, r"eval_states .* must be >= 2"),
    ({"hold_speed": 20.0}, r"hold_speed must be in \(0, 15\]"),
    ({"sweep_states": 1}, r"sweep_states must be in \[2"),
])
def test_bad_evaluation_settings_fail_before_anything_runs(override, match) -> None:
    with pytest.raises(ConfigError, match=match):
        get_profile("quick", override)


def test_evaluation_overrides_key_a_study_of_their_own() -> None:
    base = get_profile("short", {"variant": "paper"})
    assert base.key == "short-4a57b15a"  # the committed literal-variant study keeps its key
    longer = get_profile("short", {"variant": "paper", "window": 900.0})
    assert longer.evaluation.window == 900.0 and longer.key != base.key
    assert longer.env == base.env  # not an environment field


def test_evaluate_refuses_a_short_window_before_sumo(cfg, tmp_path) -> None:
    from replication.studies.evaluation import evaluate, reference_controllers

    ev = EvalConfig(window=50.0)
    with pytest.raises(ConfigError, match="window"):
        evaluate(cfg, reference_controllers(ev), [0, 1], ev, tmp_path)
    assert not any(tmp_path.iterdir())


def test_get_profile_takes_a_profile_as_it_is() -> None:
    study = get_profile("short", {"variant": "paper", "window": 900.0})
    assert get_profile(study) is study
    with pytest.raises(ConfigError, match="overrides go with a profile's name"):
        get_profile(study, {"inflow": 3000.0})
