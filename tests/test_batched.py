"""Seeds trained together (issue 23): the batched learner and the batched runner.

The learner (:class:`replication.agents.batched.BatchedLearner`) must give every seed the
losses and weights of that seed trained alone, bit for bit, whatever the other seeds of
its batch; the runner (:func:`replication.training.batched.run_batched`) must write every
seed's run folder as :func:`~replication.training.train.run_training` does.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from toy_envs import ChainEnv, ChainModel, make_chain_env, make_chain_model, make_failing_env

from replication.agents.batched import BatchedLearner
from replication.agents.dqn import DQNAgent
from replication.agents.dyna import DynaQAgent
from replication.config import AgentConfig, EnvConfig
from replication.core.model import MacroModel, PersistenceModel
from replication.training.batched import BatchedRunError, check_memory, run_batched
from replication.training.train import load_metrics, run_training

ROOT = Path(__file__).resolve().parents[1]

PAPER_NET = dict(learning_starts=60, target_update=50, eps_decay_steps=200, planning_steps=3)


def _fake_env():
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_agents import FakePlatoonEnv

    return FakePlatoonEnv(EnvConfig(), time_limit=40)


def _agent(algo: str, cfg: AgentConfig, seed: int, env, kind: str):
    sp = env.observation_space
    args = (sp.shape[0], int(env.action_space.n), cfg, sp.low, sp.high, seed)
    if algo == "dqn":
        return DQNAgent(*args)
    model = {"chain": lambda: ChainModel(sp.shape[0]), "kalman": lambda: MacroModel(EnvConfig()),
             "persistence": lambda: PersistenceModel(EnvConfig()), "replay": lambda: None}[kind]
    return DynaQAgent(*args, model=model())


def _drive(algo, cfg, seeds, steps, make_env, kind, batched: bool):
    """``steps`` real steps of one agent per seed, each on its own env; the batched way
    (one BatchedLearner for all seeds) or one agent at a time. Returns per seed the list of
    (action, loss, plan_loss) and the final weights."""
    envs = [make_env() for _ in seeds]
    agents = [_agent(algo, cfg, s, e, kind) for s, e in zip(seeds, envs, strict=True)]
    obs = [e.reset(seed=s)[0] for s, e in zip(seeds, envs, strict=True)]
    trace = [[] for _ in seeds]
    learner = BatchedLearner(agents) if batched else None
    for step in range(steps):
        acts = [ag.act(o, step) for ag, o in zip(agents, obs, strict=True)]
        res = [e.step(a) for e, a in zip(envs, acts, strict=True)]
        if batched:
            for ag, o, a, (o2, r, term, _, _) in zip(agents, obs, acts, res, strict=True):
                ag.buffer.add(o, a, float(r), o2, bool(term))
            outs = learner.learn([x[0] for x in res], step)
        else:
            outs = [ag.observe(o, a, float(x[1]), x[0], bool(x[2]), step)
                    for ag, o, a, x in zip(agents, obs, acts, res, strict=True)]
        for k, (a, out, x) in enumerate(zip(acts, outs, res, strict=True)):
            trace[k].append((a, out["loss"], out.get("plan_loss")))
            obs[k] = envs[k].reset(seed=step)[0] if x[2] or x[3] else x[0]
    if batched:
        learner.release()
    weights = [[t.clone() for t in ag.q_net.state_dict().values()] for ag in agents]
    return trace, weights


def _eq_trace(t1, t2) -> None:
    for x, y in zip(t1, t2, strict=True):
        assert x[0] == y[0]
        for u, v in zip(x[1:], y[1:], strict=True):
            assert (u is None and v is None) or (np.isnan(u) and np.isnan(v)) or u == v


@pytest.mark.parametrize("algo,kind,over", [
    ("dqn", "-", {}), ("dyna", "kalman", {}), ("dyna", "kalman", {"loss": "huber"}),
    ("dyna", "persistence", {"grad_clip": 0.01}), ("dyna", "replay", {"double_q": True}),
    ("dqn", "-", {"grad_clip": 0.0})])
def test_batched_learner_is_each_seed_alone_bit_for_bit(algo, kind, over):
    """The paper's network (34-256-256-9, batch 64) on the fake platoon env: seeds {0, 1, 2}
    trained by one BatchedLearner give every seed the actions, losses and weights of that
    seed trained alone by its own agent."""
    cfg = dataclasses.replace(AgentConfig(lr=1e-3, **PAPER_NET), **over)
    if kind != "-":
        cfg = dataclasses.replace(cfg, planning_model=kind)
    together = _drive(algo, cfg, [0, 1, 2], 120, _fake_env, kind, batched=True)
    for k, seed in enumerate([0, 1, 2]):
        alone = _drive(algo, cfg, [seed], 120, _fake_env, kind, batched=False)
        _eq_trace(together[0][k], alone[0][0])
        for x, y in zip(together[1][k], alone[1][0], strict=True):
            assert torch.equal(x, y)


def test_batched_learner_small_network_on_the_chain():
    """A network and batch for which one target pass over N + 1 minibatches is not bit-equal
    to N + 1 passes (Dyna-Q then takes the per-minibatch targets): still seed for seed."""
    cfg = AgentConfig(hidden=(32,), lr=1e-3, buffer_size=5_000, batch_size=32,
                      eps_decay_steps=500, learning_starts=50, target_update=50,
                      planning_steps=2)
    together = _drive("dyna", cfg, [3, 4], 200, ChainEnv, "chain", batched=True)
    for k, seed in enumerate([3, 4]):
        alone = _drive("dyna", cfg, [seed], 200, ChainEnv, "chain", batched=False)
        _eq_trace(together[0][k], alone[0][0])


# --------------------------------------------------------------------------------------
# The runner
# --------------------------------------------------------------------------------------

TOY = AgentConfig(hidden=(32,), lr=1e-3, buffer_size=5_000, batch_size=32, eps_decay_steps=500,
                  learning_starts=50, target_update=50, planning_steps=2)


def _toy(algo: str, seed: int, steps: int = 600, every: int = 150, **over):
    from replication.config import TrainConfig

    return TrainConfig(algo=algo, seed=seed, total_steps=steps, checkpoint_every=every,
                       agent=dataclasses.replace(TOY, **over))


def _files_equal(a: Path, b: Path) -> None:
    ma, mb = load_metrics(a), load_metrics(b)
    pd.testing.assert_frame_equal(ma.drop(columns="wall_time"), mb.drop(columns="wall_time"))
    for name in ("policy.pt", "model_params.npz"):
        assert (a / name).exists() == (b / name).exists()
        if (a / name).exists():
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_run_batched_writes_the_sequential_run_folders(tmp_path, algo):
    """Seeds 0-2 trained together: each folder has the sequential run's metrics, policy.pt
    and model_params.npz byte for byte; done.json says how it was trained."""
    seeds = [0, 1, 2]
    cfgs = [_toy(algo, s) for s in seeds]
    dirs = [tmp_path / f"b{s}" for s in seeds]
    assert run_batched(cfgs, dirs, env_fn=make_chain_env, model_fn=make_chain_model,
                       progress=False) == dirs
    for c, d in zip(cfgs, dirs, strict=True):
        ref = run_training(c, tmp_path / f"s{c.seed}", env_fn=make_chain_env,
                           model_fn=make_chain_model, progress=False)
        _files_equal(d, ref)
        done = json.loads((d / "done.json").read_text())
        assert done["trainer"] == "batched" and done["batch_seeds"] == 3
        assert done["steps"] == c.total_steps and not (d / "checkpoint.pt").exists()
        # the finished folder is reused by either runner, not recomputed
        run_training(c, d, env_fn=make_failing_env, progress=False)
    run_batched(cfgs, dirs, env_fn=make_failing_env, progress=False)


def test_bad_batches_are_refused_before_any_simulation(tmp_path):
    with pytest.raises(ValueError, match="batch_seeds must be >= 1"):
        run_batched([], env_fn=make_failing_env)
    with pytest.raises(ValueError, match=r"differ only in seed: cfgs\[1\] has agent.lr=0.002"):
        run_batched([_toy("dqn", 0), _toy("dqn", 1, lr=2e-3)], [tmp_path / "a", tmp_path / "b"],
                    env_fn=make_failing_env)
    with pytest.raises(ValueError, match="seed 0 appears more than once"):
        run_batched([_toy("dqn", 0), _toy("dqn", 0)], [tmp_path / "a", tmp_path / "b"],
                    env_fn=make_failing_env)
    with pytest.raises(ValueError, match="sb3_dqn"):
        run_batched([dataclasses.replace(_toy("dqn", 0), algo="sb3_dqn")], [tmp_path / "a"])
    huge = _toy("dqn", 0, buffer_size=10**9)
    with pytest.raises(ValueError, match=r"batch_seeds=2 needs about .* agent.buffer_size"):
        run_batched([huge, dataclasses.replace(huge, seed=1)], [tmp_path / "a", tmp_path / "b"],
                    env_fn=make_failing_env)
    with pytest.raises(ValueError, match=r"use batch_seeds <= 3"):
        check_memory(_toy("dqn", 0), 10, available=int(3.5 * 256 * 2**20))
    assert not any(tmp_path.iterdir())  # nothing was written


class _DyingChain(ChainEnv):
    """The chain, whose worker process dies (``os._exit``) at its 250th step if it runs
    seed 1's episodes (reset seeds 100003 + k)."""

    def __init__(self) -> None:
        super().__init__()
        self.n = 0
        self.doomed = False

    def reset(self, *, seed=None, options=None):
        self.doomed = seed is not None and seed // 100_003 == 1
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self.n += 1
        if self.doomed and self.n == 250:
            os._exit(3)
        return super().step(action)


def make_dying_env(env_cfg=None):
    return _DyingChain()


def test_a_dead_worker_names_its_seed_and_the_batch_resumes(tmp_path):
    seeds = [0, 1, 2]
    cfgs = [_toy("dyna", s, steps=700, every=100) for s in seeds]
    dirs = [tmp_path / f"run{s}" for s in seeds]
    with pytest.raises(BatchedRunError, match=rf"seed 1 \({dirs[1]}\).*died.*exit code 3"):
        run_batched(cfgs, dirs, env_fn=make_dying_env, model_fn=make_chain_model,
                    progress=False)
    for d in dirs:  # every seed checkpointed (seed 1: its last scheduled one), none finished
        assert (d / "checkpoint.pt").exists() and not (d / "done.json").exists()
    # seed 0's batched checkpoint resumed by the sequential runner, the others as a batch
    run_training(cfgs[0], dirs[0], env_fn=make_chain_env, model_fn=make_chain_model,
                 progress=False)
    run_batched(cfgs, dirs, env_fn=make_chain_env, model_fn=make_chain_model, progress=False)
    for c, d in zip(cfgs, dirs, strict=True):
        ref = run_training(c, tmp_path / f"ref{c.seed}", env_fn=make_chain_env,
                           model_fn=make_chain_model, progress=False)
        _files_equal(d, ref)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_seed_trained_in_a_batch_is_the_seed_trained_alone_on_sumo(tmp_path, algo):
    """Real SUMO (one worker process per seed): seeds {0, 1, 2} trained together, seed 1
    trained alone by the batched runner (K = 1) and by the sequential runner give seed 1 the
    same metrics.csv (but wall_time), policy.pt and model_params.npz, byte for byte."""
    from replication.config import TrainConfig

    env = EnvConfig.from_kwargs(variant="calibrated", time_limit=60, n_warmup_states=2)
    agent = AgentConfig(hidden=(32, 32), buffer_size=2_000, batch_size=32, learning_starts=40,
                        eps_decay_steps=100, target_update=50, planning_steps=2)
    cfgs = [TrainConfig(algo=algo, seed=s, total_steps=180, checkpoint_every=100, env=env,
                        agent=agent) for s in (0, 1, 2)]
    together = run_batched(cfgs, [tmp_path / f"k3-{s}" for s in (0, 1, 2)], progress=False)
    alone = run_batched(cfgs[1:2], [tmp_path / "k1"], progress=False)[0]
    seq = run_training(cfgs[1], tmp_path / "seq", progress=False)
    assert len(load_metrics(seq)) >= 2
    _files_equal(together[1], alone)
    _files_equal(together[1], seq)
    assert not load_metrics(together[0]).drop(columns="wall_time").equals(
        load_metrics(together[1]).drop(columns="wall_time"))


# --------------------------------------------------------------------------------------
# Used everywhere: run_many (reproduce, the study runner, Ray) and the command line
# --------------------------------------------------------------------------------------


def test_plan_batches_groups_runs_that_differ_only_in_seed():
    from replication.training.parallel import plan_batches

    cfgs = ([_toy("dqn", s) for s in range(3)] + [_toy("dyna", s) for s in range(3)]
            + [_toy("dqn", 5, lr=2e-3)]
            + [dataclasses.replace(_toy("dqn", 7), algo="sb3_dqn")])
    assert plan_batches(cfgs, None, 1) == [[0, 1, 2], [3, 4, 5], [6], [7]]
    assert plan_batches(cfgs, None, 3) == [[0], [1], [2], [3], [4], [5], [6], [7]]
    assert plan_batches(cfgs, None, 2) == [[0, 1], [2], [3, 4], [5], [6], [7]]
    assert plan_batches(cfgs, 2, 1) == [[0, 1], [2], [3, 4], [5], [6], [7]]
    assert plan_batches(cfgs, 1, 1) == [[i] for i in range(8)]
    many = [_toy("dyna", s) for s in range(23)]
    assert [len(b) for b in plan_batches(many, None, 1)] == [10, 10, 3]
    with pytest.raises(ValueError, match="batch_seeds must be an integer >= 1"):
        plan_batches(cfgs, 0, 1)


def test_run_many_trains_seed_batches(tmp_path):
    from replication.training.parallel import run_many

    cfgs = [_toy("dyna", s, steps=300) for s in (0, 1)] + [_toy("dqn", 0, steps=300)]
    dirs = [tmp_path / f"r{i}" for i in range(3)]
    assert run_many(cfgs, n_workers=1, run_dirs=dirs, env_fn=make_chain_env,
                    model_fn=make_chain_model, batch_seeds=None) == dirs
    dones = [json.loads((d / "done.json").read_text()) for d in dirs]
    assert [d.get("batch_seeds") for d in dones] == [2, 2, None]  # the DQN run: alone
    for c, d in zip(cfgs, dirs, strict=True):
        _files_equal(d, run_training(c, tmp_path / f"seq-{c.algo}{c.seed}",
                                     env_fn=make_chain_env, model_fn=make_chain_model,
                                     progress=False))
    with pytest.raises(ValueError, match="batch_seeds=2 needs about"):
        run_many([_toy("dqn", s, buffer_size=10**9) for s in (0, 1)], n_workers=1,
                 run_dirs=[tmp_path / "x0", tmp_path / "x1"], env_fn=make_failing_env,
                 batch_seeds=2)


def test_train_command_refuses_bad_batches_before_sumo(capsys):
    from replication.__main__ import main

    with pytest.raises(SystemExit):
        main(["train", "--batch-seeds", "0"])
    assert "--batch-seeds" in capsys.readouterr().err
    assert main(["train", "--batch-seeds", "3", "--agent", "buffer_size=1000000000"]) == 2
    err = capsys.readouterr().err
    assert "batch_seeds=3 needs about" in err and "agent.buffer_size" in err


@pytest.mark.slow
def test_train_command_trains_a_seed_batch_on_sumo(capsys):
    from replication.__main__ import main

    argv = ["train", "--algo", "dqn", "--seed", "4", "--batch-seeds", "2", "--steps", "80",
            "--set", "time_limit=40", "--set", "n_warmup_states=2", "--no-progress",
            "--agent", "hidden=[32,32]", "--agent", "learning_starts=30",
            "--agent", "buffer_size=1000"]
    assert main(argv) == 0
    dirs = [Path(line) for line in capsys.readouterr().out.split()]
    assert [d.name.split("-")[1] for d in dirs] == ["seed4", "seed5"]
    for d in dirs:
        assert json.loads((d / "done.json").read_text())["batch_seeds"] == 2
    assert main(argv) == 0  # finished: reused


@pytest.mark.slow
def test_run_many_batches_on_local_ray(tmp_path):
    """The Ray backend runs a seed batch as one task (its env workers are the task's
    child processes)."""
    ray = pytest.importorskip("ray")
    from replication.training.parallel import run_many

    cfgs = [_toy("dyna", s, steps=250) for s in (0, 1)]
    dirs = [tmp_path / f"r{s}" for s in (0, 1)]
    tests = str(Path(__file__).resolve().parent)
    os.environ["PYTHONPATH"] = os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        out = run_many(cfgs, backend="ray", run_dirs=dirs, env_fn=make_chain_env,
                       model_fn=make_chain_model, batch_seeds=2)
    finally:
        ray.shutdown()
    assert [Path(p) for p in out] == dirs
    for c, d in zip(cfgs, dirs, strict=True):
        assert json.loads((d / "done.json").read_text())["batch_seeds"] == 2
        _files_equal(d, run_training(c, tmp_path / f"seq{c.seed}", env_fn=make_chain_env,
                                     model_fn=make_chain_model, progress=False))
