"""The Gymnasium environment over real SUMO (libsumo)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import replication  # noqa: F401  (registers replication/Platoon-v0)
from replication.config import ConfigError, EnvConfig
from replication.sim.env import PlatoonEnv
from replication.sim.sumo_sim import SumoError


@pytest.fixture(scope="module")
def env():
    e = PlatoonEnv(variant="paper", time_limit=120, n_warmup_states=3)
    yield e
    e.close()


def test_spaces(env: PlatoonEnv) -> None:
    assert env.observation_space.shape == (34,)
    assert env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Discrete(9)
    high = env.observation_space.high
    assert high[0] == 1000.0 and high[1] == 15.0
    assert np.all(high[18:] == 15.0)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert 200.0 <= obs[0] < 250.0  # control starts as the platoon enters the 3-lane section
    assert info["time"] > 100.0


def test_check_env(env: PlatoonEnv) -> None:
    check_env(env, skip_render_check=True)


def test_make_with_kwargs() -> None:
    e = gym.make("replication/Platoon-v0", variant="paper", inflow=3000.0, time_limit=30)
    try:
        assert e.unwrapped.config.scenario.inflow == 3000.0
        assert e.unwrapped.config.time_limit == 30
    finally:
        e.close()


def test_bad_kwargs_fail_before_sumo() -> None:
    with pytest.raises(ConfigError, match="inflow"):
        PlatoonEnv(variant="paper", inflow=-1.0)
    with pytest.raises(ConfigError, match="dt"):
        PlatoonEnv(variant="paper", dt=5.0)
    with pytest.raises(ConfigError, match="variant"):
        PlatoonEnv(variant="unknown")


def _rollout(env: PlatoonEnv, seed: int, n: int = 40) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(int(rng.integers(9)))
        out.append(np.concatenate([obs, [r, info["fuel"]]])[:34])
        if term or trunc:
            break
    return np.array(out)


def test_same_seed_same_rollout(env: PlatoonEnv) -> None:
    a = _rollout(env, 5)
    b = _rollout(env, 5)
    np.testing.assert_array_equal(a, b)


def test_actions_and_episode_end(env: PlatoonEnv) -> None:
    with pytest.raises(ValueError, match="action must be an integer in \\[0, 8\\]"):
        env.reset(seed=1)
        env.step(9)
    obs, _ = env.reset(seed=1)
    total_bonus, steps, term = 0.0, 0, False
    while True:
        obs, r, term, trunc, info = env.step(8)  # +3 m/s^2: full speed ahead
        total_bonus += info["r_bonus"]
        for key in ("r_fc", "r_bonus", "r_ot", "r_acc", "fuel"):
            assert key in info
        assert r == pytest.approx(info["r_fc"] + info["r_bonus"] + info["r_ot"] + info["r_acc"])
        assert 0.0 <= obs[1] <= 15.0
        steps += 1
        if term or trunc:
            break
    assert term and not trunc and obs[0] == 1000.0
    cfg = env.config.reward
    assert total_bonus >= cfg.bonus_end + cfg.bonus_cell * 10
    with pytest.raises(RuntimeError, match="reset"):
        env.step(4)


def test_truncation_penalty(env: PlatoonEnv) -> None:
    env.close()  # one open environment per process: the module's is reopened by its next reset
    e = PlatoonEnv(variant="paper", time_limit=5, n_warmup_states=1)
    try:
        e.reset(seed=0)
        for _k in range(5):
            obs, r, term, trunc, info = e.step(0)  # brake
        assert trunc and not term
        assert info["r_ot"] <= -e.config.reward.timeout_base
    finally:
        e.close()


def test_density_counts_vehicles(env: PlatoonEnv) -> None:
    obs, _ = env.reset(seed=2)
    snap = env._sim.snapshot()
    inside = np.sum((snap.pos >= 200.0) & (snap.pos < 1000.0))
    assert obs[2:18].sum() == inside
    assert np.all(obs[2:18] == np.round(obs[2:18]))


def test_sumo_error_surfaces_and_env_recovers(env: PlatoonEnv) -> None:
    import libsumo

    env.reset(seed=0)
    libsumo.vehicle.remove("platoon")  # sabotage: the controlled vehicle disappears
    libsumo.simulationStep()
    with pytest.raises(SumoError, match="platoon"):
        env.step(4)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.step(4)


def test_krauss_control_ignores_actions(env: PlatoonEnv) -> None:
    env.close()  # one open environment per process
    cfg = EnvConfig.from_kwargs(variant="paper", platoon_control="krauss", time_limit=20,
                                n_warmup_states=1)
    e = PlatoonEnv(cfg)
    try:
        e.reset(seed=0)
        a = [e.step(0)[0] for _ in range(10)]
        e.reset(seed=0)
        b = [e.step(8)[0] for _ in range(10)]
        np.testing.assert_array_equal(np.array(a), np.array(b))
    finally:
        e.close()
