"""The peer DQN (Stable-Baselines3): a short real run on SUMO, its folder, determinism, and
the exported policy acting as SB3's network does."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

from replication.config import AgentConfig, ConfigError, EnvConfig, TrainConfig
from replication.sim.env import PlatoonEnv
from replication.training.train import METRIC_COLUMNS, load_metrics, load_policy, run_training

AGENT = AgentConfig(hidden=(32, 32), buffer_size=5_000, batch_size=32, learning_starts=100,
                    eps_decay_steps=300, target_update=100)


def _cfg(steps: int = 400) -> TrainConfig:
    env = EnvConfig.from_kwargs(variant="paper", time_limit=100, n_warmup_states=2)
    return TrainConfig(algo="sb3_dqn", seed=3, total_steps=steps, env=env, agent=AGENT)


def test_unknown_algorithm_is_refused() -> None:
    with pytest.raises(ConfigError, match="algo.*sb3_dqn"):
        TrainConfig(algo="sb3")


class _Recording(PlatoonEnv):
    """Records the seed of every reset."""

    seeds: list[int | None] = []

    def reset(self, *, seed=None, options=None):
        _Recording.seeds.append(seed)
        return super().reset(seed=seed, options=options)


def test_exported_policy_is_sb3s_network_behind_our_input_map(tmp_path) -> None:
    pytest.importorskip("stable_baselines3")
    from replication.agents.dqn import GreedyPolicy
    from replication.agents.peer import NormalizedObservation, export_policy, make_sb3_dqn

    env = PlatoonEnv(EnvConfig.from_kwargs(variant="paper", time_limit=20, n_warmup_states=1))
    wrapped = NormalizedObservation(env)
    finite = np.isfinite(env.observation_space.low) & np.isfinite(env.observation_space.high)
    assert np.allclose(wrapped.observation_space.low[finite], -1.0)
    assert np.allclose(wrapped.observation_space.high[finite], 1.0)
    model = make_sb3_dqn(wrapped, AGENT, total_steps=1000, seed=0)
    export_policy(model, env.observation_space.low, env.observation_space.high, AGENT,
                  tmp_path / "policy.pt")
    ours = GreedyPolicy(tmp_path / "policy.pt")
    rng = np.random.default_rng(0)
    lo = np.where(finite, env.observation_space.low, -5.0)
    hi = np.where(finite, env.observation_space.high, 5.0)
    for _ in range(5):
        raw = rng.uniform(lo, hi).astype(np.float32)
        with torch.no_grad():
            q_sb3 = model.q_net(torch.as_tensor(wrapped.observation(raw))[None])[0].numpy()
        np.testing.assert_allclose(ours.q_values(raw), q_sb3, rtol=1e-5, atol=1e-5)
    wrapped.close()


@pytest.mark.slow
def test_peer_run_on_sumo_is_deterministic_and_logs_our_episodes(tmp_path) -> None:
    pytest.importorskip("stable_baselines3")
    from replication.training.train import episode_seed

    cfg = _cfg()
    _Recording.seeds = []
    a = run_training(cfg, tmp_path / "a", env_fn=_Recording, progress=False)
    b = run_training(cfg, tmp_path / "b", progress=False)
    assert (a / "done.json").exists() and (a / "manifest.json").exists()
    assert json.loads((a / "done.json").read_text())["steps"] == cfg.total_steps
    ma, mb = load_metrics(a), load_metrics(b)
    assert list(ma.columns) == list(METRIC_COLUMNS) and len(ma) >= 3
    assert (ma["length"].cumsum() == ma["step"]).all()  # no step lost between episodes
    assert ma["step"].iloc[-1] <= cfg.total_steps
    assert ma["epsilon"].iloc[-1] == pytest.approx(AGENT.eps_end)  # decayed by step 300
    pd.testing.assert_frame_equal(ma.drop(columns="wall_time"), mb.drop(columns="wall_time"))
    # episode k starts from our training loop's warm-up state of episode k
    n = len(_Recording.seeds)
    assert n >= len(ma) and _Recording.seeds == [episode_seed(3, k) for k in range(n)]
    policy = load_policy(a)
    env = PlatoonEnv(cfg.env)
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(policy(obs))
    env.close()
    assert run_training(cfg, tmp_path / "a", progress=False) == a  # reused, not retrained
