"""run_many on a local Ray instance (the `ray` extra; CI installs it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from toy_envs import make_chain_env, make_chain_model  # noqa: E402

from replication.config import AgentConfig, TrainConfig  # noqa: E402
from replication.training.parallel import run_many  # noqa: E402
from replication.training.train import load_metrics, run_training  # noqa: E402

TESTS = Path(__file__).resolve().parent


@pytest.mark.slow
def test_run_many_on_local_ray(tmp_path):
    agent = AgentConfig(hidden=(16,), buffer_size=2_000, batch_size=16, learning_starts=50,
                        eps_decay_steps=200, target_update=50, planning_steps=2)
    cfgs = [TrainConfig(algo=a, seed=1, total_steps=250, checkpoint_every=100, agent=agent)
            for a in ("dqn", "dyna")]
    dirs = [tmp_path / c.algo for c in cfgs]
    # Ray's worker processes must import the toy environment module
    os.environ["PYTHONPATH"] = os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = run_many(cfgs, backend="ray", run_dirs=dirs, env_fn=make_chain_env,
                       model_fn=make_chain_model)
    finally:
        ray.shutdown()
    assert [Path(p) for p in out] == dirs
    for cfg, d in zip(cfgs, dirs, strict=True):
        assert (d / "done.json").exists()
        serial = tmp_path / f"serial-{cfg.algo}"
        run_training(cfg, serial, env_fn=make_chain_env, model_fn=make_chain_model,
                     progress=False)
        a, b = load_metrics(d), load_metrics(serial)
        assert a.drop(columns="wall_time").equals(b.drop(columns="wall_time"))
