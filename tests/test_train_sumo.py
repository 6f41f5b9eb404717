"""Short real training runs on the SUMO environment: outputs, determinism, resume."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from replication.config import AgentConfig, EnvConfig, TrainConfig
from replication.sim.env import PlatoonEnv
from replication.training.train import load_metrics, load_policy, run_training

AGENT = AgentConfig(hidden=(32, 32), buffer_size=5_000, batch_size=32, learning_starts=100,
                    eps_decay_steps=300, target_update=100, planning_steps=2)


def _cfg(algo: str, steps: int = 400) -> TrainConfig:
    env = EnvConfig.from_kwargs(variant="paper", time_limit=100, n_warmup_states=2)
    return TrainConfig(algo=algo, seed=3, total_steps=steps, checkpoint_every=100, env=env,
                       agent=AGENT)


class _Interrupting(PlatoonEnv):
    """Raises KeyboardInterrupt at its ``limit``-th step (a Ctrl-C in the middle of a run)."""

    limit = 250

    def __init__(self, config: EnvConfig) -> None:
        super().__init__(config)
        self.count = 0

    def step(self, action):
        self.count += 1
        if self.count == self.limit:
            raise KeyboardInterrupt
        return super().step(action)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_training_on_sumo_is_deterministic_and_resumes(tmp_path, algo: str) -> None:
    cfg = _cfg(algo)
    a = run_training(cfg, tmp_path / "a", progress=False)
    b = run_training(cfg, tmp_path / "b", progress=False)
    ma, mb = load_metrics(a), load_metrics(b)
    assert len(ma) >= 3 and ma["step"].iloc[-1] <= cfg.total_steps
    pd.testing.assert_frame_equal(ma.drop(columns="wall_time"), mb.drop(columns="wall_time"))
    assert (a / "done.json").exists() and (a / "policy.pt").exists()
    assert not (a / "checkpoint.pt").exists()
    assert (a / "model_params.npz").exists() == (algo == "dyna")
    policy = load_policy(a)
    env = PlatoonEnv(cfg.env)
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(policy(obs))
    env.close()

    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, tmp_path / "c", env_fn=_Interrupting, progress=False)
    assert (tmp_path / "c" / "checkpoint.pt").exists()
    assert not (tmp_path / "c" / "done.json").exists()
    run_training(cfg, tmp_path / "c", progress=False)  # resumes from the checkpoint
    pd.testing.assert_frame_equal(ma.drop(columns="wall_time"),
                                  load_metrics(tmp_path / "c").drop(columns="wall_time"))


def test_other_config_in_the_same_folder_is_refused(tmp_path) -> None:
    cfg = _cfg("dqn", steps=50)
    run_training(cfg, tmp_path / "r", progress=False)
    other = dataclasses.replace(cfg, seed=4)
    with pytest.raises(ValueError, match="different config"):
        run_training(other, tmp_path / "r", progress=False)
