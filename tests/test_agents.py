"""DQN, Dyna-Q, the training runner and run_many on toy problems (no SUMO)."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from toy_envs import (
    RIGHT,
    ChainEnv,
    ChainModel,
    make_chain_env,
    make_chain_model,
    make_failing_env,
    make_interrupting_env,
    one_hot,
)

from replication.agents.dqn import (
    DQNAgent,
    FusedTD,
    ReplayBuffer,
    linear_epsilon,
    load_greedy_policy,
    make_q_network,
    numpy_forward,
    numpy_layers,
    td_target,
    td_update,
)
from replication.agents.dyna import DynaQAgent
from replication.config import AgentConfig, TrainConfig, to_json
from replication.training.parallel import run_many
from replication.training.train import (
    METRIC_COLUMNS,
    ConfigMismatchError,
    load_metrics,
    load_policy,
    run_training,
)

TESTS = Path(__file__).resolve().parent
N = 5  # chain length

TOY_AGENT = AgentConfig(hidden=(32,), lr=1e-3, buffer_size=5_000, batch_size=32,
                        eps_decay_steps=500, learning_starts=50, target_update=50,
                        planning_steps=2)


def toy_cfg(algo: str = "dqn", seed: int = 0, total_steps: int = 1_000,
            checkpoint_every: int = 200, **agent) -> TrainConfig:
    return TrainConfig(algo=algo, seed=seed, total_steps=total_steps,
                       checkpoint_every=checkpoint_every,
                       agent=dataclasses.replace(TOY_AGENT, **agent))


def run_toy(cfg: TrainConfig, run_dir: Path, env_fn=make_chain_env) -> pd.DataFrame:
    run_training(cfg, run_dir, env_fn=env_fn, model_fn=make_chain_model, progress=False)
    return load_metrics(run_dir)


def same_metrics(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns="wall_time"), b.drop(columns="wall_time"))


def make_agent(algo: str, cfg: AgentConfig, seed: int = 0) -> DQNAgent:
    sp = ChainEnv(N).observation_space
    if algo == "dqn":
        return DQNAgent(N, 3, cfg, sp.low, sp.high, seed)
    return DynaQAgent(N, 3, cfg, sp.low, sp.high, seed, ChainModel(N))


def solved(agent) -> bool:
    return all(agent.greedy(one_hot(i, N)) == RIGHT for i in range(N - 1))


def steps_to_solve(agent, seed: int, budget: int) -> int | None:
    """Real steps until the greedy policy is optimal in every state (4 checks in a row)."""
    env = ChainEnv(N)
    step, episode, streak = 0, 0, 0
    while step < budget:
        obs, _ = env.reset(seed=seed * 1000 + episode)
        episode += 1
        while True:
            a = agent.act(obs, step)
            obs2, r, term, trunc, _ = env.step(a)
            agent.observe(obs, a, r, obs2, term, step)
            step += 1
            obs = obs2
            if step % 25 == 0:
                streak = streak + 1 if solved(agent) else 0
                if streak == 4:
                    return step - 75
            if term or trunc:
                break
    return None


# --------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------


def test_linear_epsilon():
    cfg = AgentConfig()  # paper: greedy probability rises to 0.95 over 20,000 steps
    assert linear_epsilon(0, cfg) == 1.0
    assert linear_epsilon(10_000, cfg) == pytest.approx(0.525)
    assert 1 - linear_epsilon(20_000, cfg) == pytest.approx(0.95)
    assert linear_epsilon(10**7, cfg) == pytest.approx(0.05)


def test_td_target_bootstraps_only_on_non_terminal():
    r = torch.tensor([1.0, 1.0])
    q_next = torch.tensor([[0.0, 2.0], [0.0, 2.0]])
    out = td_target(r, q_next, torch.tensor([1.0, 0.0]), gamma=0.5)
    assert out.tolist() == [1.0, 2.0]  # terminal: r only; truncated/non-terminal: r + g max
    # double Q: the online net picks action 0, whose target value is 0
    online = torch.tensor([[5.0, 0.0], [5.0, 0.0]])
    assert td_target(r, q_next, torch.zeros(2), 0.5, online).tolist() == [1.0, 1.0]


def test_replay_buffer_ring_and_state():
    buf = ReplayBuffer(3, 2)
    for i in range(5):
        buf.add(np.full(2, i), i, -i, np.full(2, i + 1), i == 4)
    assert len(buf) == 3 and buf.ptr == 2
    assert sorted(buf.a.tolist()) == [2, 3, 4]  # the two oldest were replaced
    assert buf.terminated[buf.a == 4].item() == 1.0
    other = ReplayBuffer(3, 2)
    other.load_state_dict(buf.state_dict())
    for k in ("s", "a", "r", "s_next", "terminated"):
        np.testing.assert_array_equal(getattr(other, k), getattr(buf, k))
    assert (other.ptr, other.size) == (buf.ptr, buf.size)


def test_input_normalisation_and_numpy_forward():
    low = np.array([0.0, -5.0, -np.inf], dtype=np.float32)
    high = np.array([1000.0, 5.0, np.inf], dtype=np.float32)
    net = make_q_network(3, 4, (8, 8), low, high)
    x = torch.tensor([[0.0, -5.0, 7.0], [1000.0, 5.0, 7.0]])
    assert net[0](x).tolist() == [[-1.0, -1.0, 7.0], [1.0, 1.0, 7.0]]
    obs = (np.random.default_rng(0).uniform(-1, 1, (6, 3)) * [500, 5, 1]).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(numpy_forward(obs, *numpy_layers(net)), expected, atol=1e-5)


def test_numpy_views_follow_updates():
    agent = make_agent("dqn", dataclasses.replace(TOY_AGENT, learning_starts=0))
    before = agent.q_values(one_hot(0, N)).copy()
    for t in range(20):
        agent.observe(one_hot(0, N), 1, -1.0, one_hot(0, N), False, t)
    with torch.no_grad():
        q_torch = agent.q_net(torch.as_tensor(one_hot(0, N))).numpy()
    assert not np.allclose(before, q_torch)
    np.testing.assert_allclose(agent.q_values(one_hot(0, N)), q_torch, atol=1e-5)


# --------------------------------------------------------------------------------------
# The fast update path (issue 12) is the autograd update, bit for bit
# --------------------------------------------------------------------------------------


def _twin_agents(cfg: AgentConfig, obs_dim: int = 34, n_actions: int = 9, seed: int = 3):
    rng = np.random.default_rng(seed)
    low, high = np.zeros(obs_dim, np.float32), np.full(obs_dim, 100.0, np.float32)
    agents = [DQNAgent(obs_dim, n_actions, cfg, low, high, seed) for _ in range(2)]
    for _ in range(500):
        tr = (rng.uniform(0, 100, obs_dim).astype(np.float32), int(rng.integers(n_actions)),
              float(rng.normal(0, 10)), rng.uniform(0, 100, obs_dim).astype(np.float32),
              bool(rng.random() < 0.1))
        for ag in agents:
            ag.buffer.add(*tr)
    return agents, rng


@pytest.mark.parametrize("over", [{}, {"loss": "huber"}, {"double_q": True},
                                  {"grad_clip": 0.0}, {"grad_clip": 0.01},
                                  {"hidden": (64, 32, 16), "batch_size": 16}])
def test_fused_update_equals_autograd_update(over):
    """FusedTD.update and td_update, run side by side from the same state on the same
    minibatches, give the same losses and weights to the last bit (Adam state included)."""
    cfg = dataclasses.replace(AgentConfig(lr=1e-3), **over)
    (ref, fast), rng = _twin_agents(cfg)
    for k in range(30):
        idx = rng.integers(0, len(ref.buffer), cfg.batch_size)
        l_ref = td_update(ref.q_net, ref.target_net, ref.optimizer, **ref.buffer.batch(idx),
                          cfg=cfg)
        l_fast = fast._td.update_rows(idx)
        assert l_ref == l_fast
        if k % 10 == 9:
            for ag in (ref, fast):
                ag.target_net.load_state_dict(ag.q_net.state_dict())
    for a, b in zip(ref.q_net.state_dict().values(), fast.q_net.state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)
    sa, sb = ref.optimizer.state_dict()["state"], fast.optimizer.state_dict()["state"]
    for i in sa:
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(sa[i][key], sb[i][key])


def test_flushing_subnormals_is_confined_to_adams_step_and_moves_no_weight():
    """FLUSH_DENORMALS (docs/assumptions.md A-23d): inside the block a subnormal float32 is
    zero, outside it (torch and numpy alike) it is not; a fused Adam step whose moments are
    a fifth subnormal (units without gradient) gives the same weights, bit for bit, with
    and without flushing, over 200 steps."""
    from replication.agents.dqn import FLUSH_DENORMALS, fused_adam_

    adam = {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0,
            "amsgrad": False, "maximize": False}
    tiny = torch.tensor(1e-39)
    assert (tiny * 1.0).item() != 0.0 and float(np.float32(1e-39) * np.float32(1.0)) != 0.0
    with FLUSH_DENORMALS:
        assert (tiny * 1.0).item() == 0.0
    assert (tiny * 1.0).item() != 0.0 and float(np.float32(1e-39) * np.float32(1.0)) != 0.0

    gen = torch.Generator().manual_seed(0)
    shapes = [(256, 34), (256,), (256, 256), (256,), (9, 256), (9,)]

    def state():
        m1, m2, g = [], [], []
        for sh in shapes:
            dead = torch.rand(sh, generator=gen) < 0.2
            m1.append(torch.where(dead, 1e-39, torch.randn(sh, generator=gen) * 1e-4))
            m2.append(torch.where(dead, 1e-40, torch.rand(sh, generator=gen) * 1e-8))
            g.append(torch.where(dead, 0.0, torch.randn(sh, generator=gen) * 1e-3))
        p = [torch.randn(sh, generator=gen) * 0.05 for sh in shapes]
        return p, g, m1, m2

    p, g, m1, m2 = state()
    runs = []
    for flush in (False, True):
        pk, m1k, m2k = [t.clone() for t in p], [t.clone() for t in m1], [t.clone() for t in m2]
        steps = [torch.tensor(100.0) for _ in shapes]
        for _ in range(200):
            torch._foreach_add_(steps, 1)
            fused_adam_(pk, g, m1k, m2k, steps, adam, flush=flush)
        runs.append(pk)
    assert all(torch.equal(a, b) for a, b in zip(*runs, strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(runs[0], p, strict=True))  # it learned


def test_batched_targets_equal_per_minibatch_targets():
    """One target pass over (N + 1) x 64 rows gives each row the value a 64-row pass
    gives it (true of the installed BLAS; Dyna-Q relies on it for bit-identical runs)."""
    (agent, _), rng = _twin_agents(AgentConfig())
    td: FusedTD = agent._td
    for n in (1, 2, 6, 11):
        idx = torch.from_numpy(rng.integers(0, len(agent.buffer), 64 * n))
        _, s, a, r, s2, d = td._bound
        rows = [t.index_select(0, idx) for t in (r, s2, d)]
        big = td.targets(*rows)
        parts = [td.targets(*(t[64 * k:64 * (k + 1)] for t in rows)) for k in range(n)]
        assert torch.equal(big, torch.cat(parts))
    assert td.rows_independent(6 * 64)
    from replication.core.model import MacroModel

    sp_low, sp_high = np.zeros(34, np.float32), np.full(34, 100.0, np.float32)
    from replication.config import EnvConfig

    dyna = DynaQAgent(34, 9, AgentConfig(), sp_low, sp_high, 0, MacroModel(EnvConfig()))
    assert dyna._batch_targets, "the paper's Dyna-Q should use the one-pass targets here"


GOLDEN = json.loads((TESTS / "data" / "golden_training.json").read_text())
GOLDEN_RUNS = ("fake-dqn-mse", "fake-dyna-mse", "fake-dqn-huber", "fake-dyna-huber",
               "sumo-dqn-mse", "sumo-dyna-mse")

LOSS_RTOL = {"max": 0.5, "p95": 0.1, "median": 1e-3, "mean loss": 0.02, "q0": 0.05}
"""Where this process's numerical family has no fixture, the run against the committed
runs' family: every loss within 50 %, 95 % of them within 10 %, their median relative
difference under 1e-3, the mean loss within 2 %, the final Q values within 5 % and the same
greedy action. Measured on an AMD EPYC under four kernel choices (its own; the AVX2
family; MKL_CBWR=COMPATIBLE; that with ATen's default and OpenBLAS's Sandybridge kernels)
against the committed family (Intel, AVX-512 paths): largest single loss 15 % off (Dyna-Q,
Huber, COMPATIBLE), 95th percentile 4.7 %, median 2.3e-5, mean loss 0.54 %, Q values
1.5 % (docs/assumptions.md A-30). Differences grow with the updates (a tiny change of a
weight changes later minibatch targets), so single losses are held loosely and the run's
summary tightly."""


class PortabilityWarning(UserWarning):
    """A result compared within tolerance because this processor's family has no fixture."""


def _rel(got: list, want: list) -> np.ndarray:
    pairs = [(g, w) for g, w in zip(got, want, strict=True) if w is not None]
    g, w = np.array(pairs, dtype=float).T
    return np.abs(g - w) / np.maximum(np.abs(w), 1e-6)


def assert_close_to_family(got: dict, want: dict, family: str) -> None:
    """The tolerance contract of :data:`LOSS_RTOL` for runs of an unrecorded family."""
    where = f"(compared with family {family!r} within tolerance)"
    assert [x is None for x in got["losses"]] == [x is None for x in want["losses"]], where
    pairs = [(g, w) for g, w in zip(got["losses"], want["losses"], strict=True)
             if w is not None]
    g, w = np.array(pairs, dtype=float).T
    rel = np.abs(g - w) / np.maximum(np.abs(w), 1e-6)
    q, qw = np.array(got["q0"]), np.array(want["q0"])
    measured = {"max": rel.max(), "p95": np.quantile(rel, 0.95), "median": np.median(rel),
                "mean loss": abs(g.mean() - w.mean()) / abs(w.mean()),
                "q0": np.max(np.abs(q - qw) / np.abs(qw))}
    over = {k: f"{v:.3g} > {LOSS_RTOL[k]}" for k, v in measured.items() if v > LOSS_RTOL[k]}
    assert not over, f"relative differences {over} {where}"
    assert int(q.argmax()) == int(qw.argmax()), f"greedy action {where}"


@pytest.mark.numerics
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n.startswith("sumo") else n for n in GOLDEN_RUNS])
def test_training_reproduces_fixture_of_the_autograd_code(name):
    """Seeded short runs (real network size, fake env and real SUMO, DQN and Dyna-Q N = 5)
    give every loss and the final weights of the fixture (``tests/golden_training.py``; the
    first family was made with the code before issue 12, so the committed runs stay valid).

    The contract: bit for bit where the fixture has this process's numerical family (its
    :func:`~replication.agents.numerics.fingerprint`); otherwise bit for bit some recorded
    family, or within the tolerances of :data:`LOSS_RTOL` of the committed runs' family, with
    a :class:`PortabilityWarning` that names the processor either way."""
    import golden_training

    from replication.agents import numerics

    fp = numerics.fingerprint()
    families = GOLDEN["families"]
    got = golden_training.run(name)
    if fp in families:
        want = families[fp]["runs"][name]
        where = (f"numerical family {fp} ({families[fp]['environment']['processor']}, "
                 f"{families[fp]['environment']['variables'] or 'no variables set'})")
        assert got["losses"] == want["losses"], f"losses differ from the fixture of {where}"
        assert got["q0"] == want["q0"], f"final Q values differ from the fixture of {where}"
        assert got["params_sha256"] == want["params_sha256"], f"weights differ: {where}"
        return
    same = [fid for fid, fam in families.items() if fam["runs"][name] == got]
    here = f"{numerics.processor()}, fingerprint {fp}"
    if same:
        warnings.warn(f"{name}: bit for bit the fixture of family {same[0]!r}, but this "
                      f"process's family ({here}) is not recorded in the fixture",
                      PortabilityWarning, stacklevel=1)
        return
    assert_close_to_family(got, families[golden_training.COMMITTED]["runs"][name],
                           golden_training.COMMITTED)
    warnings.warn(f"{name}: this process's numerical family ({here}) has no fixture; the "
                  f"run was compared with the committed runs' within tolerance (add it: "
                  f"python tests/golden_training.py --write)", PortabilityWarning,
                  stacklevel=1)


@pytest.mark.numerics
def test_same_seed_twice_in_one_process_is_bit_identical():
    """The contract that holds on every processor: one seed, one result, in one process."""
    import golden_training

    assert golden_training.run("fake-dyna-huber") == golden_training.run("fake-dyna-huber")


@pytest.mark.numerics
def test_fixture_tolerance_separates_other_runs():
    """The tolerance path passes every recorded family's runs against the committed runs'
    (the measured spread between processors) and fails a run with another learning rate."""
    import golden_training

    committed = GOLDEN["families"][golden_training.COMMITTED]["runs"]
    for fam in GOLDEN["families"].values():
        for name in GOLDEN_RUNS:
            assert_close_to_family(fam["runs"][name], committed[name], "committed-runs")
    other = golden_training.run("fake-dqn-mse", lr=2e-4)
    with pytest.raises(AssertionError):
        assert_close_to_family(other, committed["fake-dqn-mse"], golden_training.COMMITTED)


def test_fixture_families_record_their_environment():
    """Every family but the first names its processor, libraries and variables, and is
    keyed by its fingerprint."""
    for fid, fam in GOLDEN["families"].items():
        env = fam["environment"]
        assert env["processor"]
        if fid != "committed-runs":
            assert env["fingerprint"] == fid
            assert {"torch CPU capability", "MKL", "OpenBLAS core", "variables"} <= set(env)


@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_agent_state_dict_resumes_exactly(algo):
    cfg = dataclasses.replace(TOY_AGENT, learning_starts=20, target_update=7)
    env = ChainEnv(N)

    def drive(agent, start, stop, obs):
        trace = []
        for t in range(start, stop):
            a = agent.act(obs, t)
            obs2, r, term, trunc, _ = env.step(a)
            out = agent.observe(obs, a, r, obs2, term, t)
            trace.append((a, out["loss"]))
            obs = env.reset(seed=t)[0] if term or trunc else obs2
        return trace, obs

    a1 = make_agent(algo, cfg)
    obs = env.reset(seed=0)[0]
    _, obs = drive(a1, 0, 60, obs)
    blob = io.BytesIO()
    torch.save(a1.state_dict(), blob)  # through serialisation, as a checkpoint would
    env_state = (env.pos, env.t)
    trace1, _ = drive(a1, 60, 120, obs)

    a2 = make_agent(algo, cfg, seed=123)  # different seed: everything must come from the state
    blob.seek(0)
    a2.load_state_dict(torch.load(blob, weights_only=False))
    env.pos, env.t = env_state
    trace2, _ = drive(a2, 60, 120, obs)
    assert trace1 == trace2
    for p1, p2 in zip(a1.q_net.parameters(), a2.q_net.parameters(), strict=True):
        assert torch.equal(p1, p2)
    if algo == "dyna":
        assert a2.model.n_updates == a1.model.n_updates == 120
        assert a2.n_planning_updates == a1.n_planning_updates == (120 - 20) * 2


def test_load_state_dict_rejects_other_config():
    a = make_agent("dqn", TOY_AGENT)
    b = make_agent("dqn", dataclasses.replace(TOY_AGENT, lr=5e-4))
    with pytest.raises(ValueError, match="different AgentConfig"):
        b.load_state_dict(a.state_dict())


# --------------------------------------------------------------------------------------
# (a), (b): learning the chain
# --------------------------------------------------------------------------------------


def test_dqn_learns_chain():
    agent = make_agent("dqn", TOY_AGENT)
    assert steps_to_solve(agent, seed=0, budget=3_000) is not None
    # optimal return from cell 0 is -(N - 1)
    env = ChainEnv(N)
    obs, _ = env.reset(seed=1)
    env.pos, obs = 0, one_hot(0, N)
    ret, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(agent.greedy(obs))
        ret += r
        done = term or trunc
    assert ret == -(N - 1)


@pytest.mark.parametrize("seed", [0, 1])
def test_dyna_learns_chain_with_fewer_real_steps(seed):
    # a small learning rate makes the number of TD updates the bottleneck, which is what
    # planning multiplies (N = 4 planning updates per real update)
    cfg = dataclasses.replace(TOY_AGENT, lr=2e-4, planning_steps=4)
    n_dqn = steps_to_solve(make_agent("dqn", cfg, seed), seed, budget=3_000)
    n_dyna = steps_to_solve(make_agent("dyna", cfg, seed), seed, budget=3_000)
    assert n_dyna is not None and n_dqn is not None
    assert n_dyna < n_dqn, (n_dyna, n_dqn)


# --------------------------------------------------------------------------------------
# The runner: (c) determinism, (d) resume, (e) no recomputation, (f) config mismatch
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_runner_outputs_and_same_seed_determinism(tmp_path, algo):
    cfg = toy_cfg(algo)
    m1 = run_toy(cfg, tmp_path / "a")
    m2 = run_toy(cfg, tmp_path / "b")
    same_metrics(m1, m2)
    assert tuple(m1.columns) == METRIC_COLUMNS
    assert m1["step"].is_monotonic_increasing and m1["step"].iloc[-1] <= cfg.total_steps
    assert (m1["step"].diff().fillna(m1["step"].iloc[0]) == m1["length"]).all()
    assert (m1["reward"] == -m1["length"]).all() and (m1["fuel"] == m1["length"]).all()
    assert m1["r_bonus"].isna().all()  # not reported by the toy env
    assert m1["timed_out"].iloc[:3].any() and not m1["timed_out"].iloc[-5:].any()
    assert m1["reward"].iloc[-5:].mean() >= -(N - 1)
    for name in ("config.json", "metrics.csv", "policy.pt", "done.json"):
        assert (tmp_path / "a" / name).exists()
    assert json.loads((tmp_path / "a" / "config.json").read_text()) == json.loads(to_json(cfg))
    policy = load_policy(tmp_path / "a")
    assert all(policy(one_hot(i, N)) == RIGHT for i in range(N - 1))
    # a different seed gives a different run
    m3 = run_toy(toy_cfg(algo, seed=1, total_steps=300), tmp_path / "c")
    assert not m3["length"].equals(m1["length"].iloc[:len(m3)])


@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_resume_after_interrupt_matches_uninterrupted(tmp_path, algo):
    cfg = toy_cfg(algo, total_steps=700, checkpoint_every=150)
    ref = run_toy(cfg, tmp_path / "ref")

    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C mid-episode after 2 checkpoints
        run_toy(cfg, run, env_fn=functools.partial(make_interrupting_env, k=417))
    assert (run / "checkpoint.pt").exists() and not (run / "done.json").exists()
    partial = load_metrics(run)
    assert 300 <= partial["step"].iloc[-1] <= 417

    # a new run folder holding only the checkpoint (with its manifest and config) resumes the
    # same way
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    for name in ("config.json", "checkpoint.pt", "manifest.json"):
        shutil.copy(run / name, fresh / name)

    same_metrics(run_toy(cfg, run), ref)
    same_metrics(run_toy(cfg, fresh), ref)
    p_ref, p_run = load_greedy_policy(tmp_path / "ref" / "policy.pt"), load_policy(run)
    obs = np.eye(N, dtype=np.float32)
    np.testing.assert_array_equal(p_ref.q_values(obs), p_run.q_values(obs))


_KILL_SCRIPT = """
import json, sys
sys.path.insert(0, sys.argv[1])
from toy_envs import make_chain_env, make_chain_model
from replication.config import TrainConfig, from_dict
from replication.training.train import run_training
cfg = from_dict(TrainConfig, json.loads(open(sys.argv[2]).read()))
run_training(cfg, sys.argv[3], env_fn=make_chain_env, model_fn=make_chain_model,
             progress=False)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_resume_after_kill9_matches_uninterrupted(tmp_path):
    cfg = toy_cfg("dqn", total_steps=3_000, checkpoint_every=200)
    (tmp_path / "cfg.json").write_text(to_json(cfg))
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, str(TESTS),
                             str(tmp_path / "cfg.json"), str(run)])
    try:
        deadline = time.monotonic() + 60
        while not (run / "checkpoint.pt").exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "no checkpoint within 60 s"
            time.sleep(0.05)
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    if (run / "done.json").exists():
        pytest.skip("the run finished before it could be killed")
    same_metrics(run_toy(cfg, run), run_toy(cfg, tmp_path / "ref"))


def test_finished_run_is_not_recomputed(tmp_path):
    cfg = toy_cfg("dqn", total_steps=300)
    run_toy(cfg, tmp_path)
    stamp = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    t0 = time.perf_counter()
    out = run_training(cfg, tmp_path, env_fn=make_failing_env, progress=False)
    assert time.perf_counter() - t0 < 0.5
    assert out == tmp_path
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == stamp


def test_config_mismatch_raises(tmp_path):
    run_toy(toy_cfg("dqn", total_steps=300), tmp_path)
    with pytest.raises(ConfigMismatchError, match=r"agent\.lr: saved 0\.001, requested 0\.002"):
        run_toy(toy_cfg("dqn", total_steps=300, lr=2e-3), tmp_path)
    with pytest.raises(ConfigMismatchError, match="seed"):
        run_toy(toy_cfg("dqn", total_steps=300, seed=3), tmp_path)


# --------------------------------------------------------------------------------------
# (g) run_many
# --------------------------------------------------------------------------------------


def test_run_many_processes(tmp_path):
    cfgs = [toy_cfg("dqn", total_steps=300), toy_cfg("dyna", total_steps=300)]
    dirs = [tmp_path / "dqn", tmp_path / "dyna"]
    out = run_many(cfgs, n_workers=2, run_dirs=dirs, env_fn=make_chain_env,
                   model_fn=make_chain_model)
    assert out == dirs
    for cfg, d in zip(cfgs, dirs, strict=True):
        assert (d / "done.json").exists()
        same_metrics(load_metrics(d), run_toy(cfg, tmp_path / f"serial-{cfg.algo}"))


def test_run_many_validates_arguments(tmp_path):
    cfgs = [toy_cfg("dqn")]
    with pytest.raises(ValueError, match="backend"):
        run_many(cfgs, backend="threads")
    with pytest.raises(ValueError, match="n_workers"):
        run_many(cfgs, n_workers=0)
    with pytest.raises(ValueError, match="run_dirs"):
        run_many(cfgs, run_dirs=[tmp_path / "a", tmp_path / "b"])
    with pytest.raises(ValueError, match="same run folder"):
        run_many(cfgs * 2, run_dirs=[tmp_path / "a", tmp_path / "a"])
    assert run_many([]) == []


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_run_many_ray_missing_says_how_to_install(tmp_path):
    with pytest.raises(ImportError, match=r"pip install \.\[ray\]"):
        run_many([toy_cfg("dqn")], backend="ray", run_dirs=[tmp_path / "a"],
                 env_fn=make_chain_env)


@pytest.mark.numerics
@pytest.mark.slow
@pytest.mark.parametrize("name", list(GOLDEN["env"]))
def test_env_step_reproduces_fixture_of_the_code_before_issue_12(name):
    """The leaner observation and reward path gives the observations, rewards and info of
    the code before issue 12 bit for bit (three settings: the default, count_platoon with
    fuel_mode=vehicles, Krauss control with fuel_mode=platoon)."""
    import golden_training

    got = golden_training.env_trace(**golden_training.ENV_TRACES[name])
    want = GOLDEN["env"][name]
    assert got["rewards"] == want["rewards"]
    assert got["obs_sha256"] == want["obs_sha256"]
    assert got["info_sha256"] == want["info_sha256"]


# --------------------------------------------------------------------------------------
# planning_model (issue 13's ablation hooks) and the config hash of committed runs
# --------------------------------------------------------------------------------------

ROOT = TESTS.parent


@pytest.mark.parametrize("path", sorted((ROOT / "data" / "runs").glob("*/config.json")),
                         ids=lambda p: p.parent.name)
def test_committed_run_folders_keep_their_names(path):
    """New AgentConfig fields at their defaults leave config.json and the config hash, and
    so ``default_run_dir``, of every committed run unchanged."""
    from replication.config import from_dict
    from replication.training.train import default_run_dir

    cfg = from_dict(TrainConfig, json.loads(path.read_text()))
    assert default_run_dir(cfg).name == path.parent.name
    assert json.loads(to_json(cfg)) == json.loads(path.read_text())


def test_planning_model_is_validated_and_hashed_only_when_set():
    from replication.config import ConfigError, config_hash, from_dict

    with pytest.raises(ConfigError, match="planning_model"):
        AgentConfig(planning_model="oracle")
    base = TrainConfig()
    assert "planning_model" not in to_json(base)
    for kind in ("untrained", "persistence", "replay"):
        cfg = dataclasses.replace(base, agent=AgentConfig(planning_model=kind))
        assert f'"planning_model": "{kind}"' in to_json(cfg)
        assert config_hash(cfg) != config_hash(base)
        assert from_dict(TrainConfig, json.loads(to_json(cfg))) == cfg


def _fake_env(env_cfg=None):
    import sys

    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_agents import FakePlatoonEnv

    return FakePlatoonEnv()


PLAN_AGENT = AgentConfig(hidden=(32, 32), buffer_size=5_000, batch_size=32,
                         learning_starts=50, eps_decay_steps=200, target_update=50,
                         planning_steps=3)


@pytest.mark.parametrize("kind", ["kalman", "untrained", "persistence", "replay"])
def test_each_planning_model_trains_on_the_fake_platoon_env(tmp_path, kind):
    from replication.core.model import MacroModel

    cfg = TrainConfig(algo="dyna", seed=1, total_steps=300, checkpoint_every=100,
                      agent=dataclasses.replace(PLAN_AGENT, planning_model=kind))
    run_training(cfg, tmp_path / kind, env_fn=_fake_env, progress=False)
    m = load_metrics(tmp_path / kind)
    assert len(m) >= 1 and np.isfinite(m["loss"].dropna()).all()
    params = tmp_path / kind / "model_params.npz"
    assert params.exists() == (kind in ("kalman", "untrained"))
    if kind == "untrained":  # no Kalman update: V and R are the initial ones
        init = MacroModel(cfg.env, cfg.model)
        with np.load(params) as p:
            np.testing.assert_array_equal(p["V"], init.V)
            np.testing.assert_array_equal(p["R"], init.R)
    if kind == "kalman":
        with np.load(params) as p:
            assert not np.array_equal(p["V"], MacroModel(cfg.env, cfg.model).V)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["untrained", "persistence", "replay"])
def test_each_planning_model_trains_on_sumo(tmp_path, kind):
    from replication.config import EnvConfig

    env = EnvConfig.from_kwargs(variant="calibrated", time_limit=60, n_warmup_states=2)
    cfg = TrainConfig(algo="dyna", seed=2, total_steps=150, checkpoint_every=100, env=env,
                      agent=dataclasses.replace(PLAN_AGENT, planning_model=kind))
    run_training(cfg, tmp_path / kind, progress=False)
    assert (tmp_path / kind / "done.json").exists()
    assert np.isfinite(load_metrics(tmp_path / kind)["reward"]).all()


def test_replay_planning_is_dqn_with_n_plus_one_updates():
    """Dyna-Q with planning_model="replay" makes N + 1 TD updates per learning step, all on
    real replayed minibatches: step for step the same weights as N + 1 autograd updates on
    the same rows of the replay memory."""
    n = 3
    cfg = AgentConfig(hidden=(16,), buffer_size=1_000, batch_size=8, learning_starts=10,
                      target_update=7, planning_steps=n, planning_model="replay", lr=1e-3)
    env = ChainEnv(N)
    sp = env.observation_space
    agent = DynaQAgent(N, 3, cfg, sp.low, sp.high, 0, model=None)
    ref = DQNAgent(N, 3, cfg, sp.low, sp.high, 0)
    with pytest.raises(ValueError, match="replay"):
        DynaQAgent(N, 3, cfg, sp.low, sp.high, 0, model=ChainModel(N))
    obs, _ = env.reset(seed=0)
    learn_steps = 0
    for step in range(60):
        a = agent.act(obs, step)
        ref.rng.random()  # keep the generators in step with act()'s draws
        ref.rng.bit_generator.state = agent.rng.bit_generator.state
        obs2, r, term, trunc, _ = env.step(a)
        ref.buffer.add(obs, a, r, obs2, term)
        if ref.learn_now(step):
            learn_steps += 1
            idx = [ref.buffer.sample_indices(ref.rng, cfg.batch_size)]
            idx += np.split(ref.buffer.sample_indices(ref.rng, n * cfg.batch_size), n)
            for i in idx:
                td_update(ref.q_net, ref.target_net, ref.optimizer, **ref.buffer.batch(i),
                          cfg=cfg)
        ref.maybe_copy_target(step)
        agent.observe(obs, a, r, obs2, term, step)
        assert ref.rng.bit_generator.state == agent.rng.bit_generator.state
        obs = env.reset()[0] if term or trunc else obs2
    assert agent.n_updates == learn_steps and agent.n_planning_updates == n * learn_steps
    for x, y in zip(agent.q_net.state_dict().values(), ref.q_net.state_dict().values(),
                    strict=True):
        assert torch.equal(x, y)


def test_persistence_model_keeps_the_cells_and_moves_the_platoon():
    from replication.config import EnvConfig
    from replication.core.model import PersistenceModel
    from replication.core.reward import reward

    env_cfg = EnvConfig()
    model = PersistenceModel(env_cfg)
    rng = np.random.default_rng(0)
    low, high = _fake_env().observation_space.low, _fake_env().observation_space.high
    s = rng.uniform(low, high, (200, low.size))
    s[:, 0] = rng.uniform(200, 990, 200)
    s[:, 1] = rng.uniform(5, 10, 200)  # so that no speed clips for a in [-5, 3]
    action = rng.integers(0, env_cfg.n_actions, 200)
    r, s2, term = model.transition(s, action)
    np.testing.assert_array_equal(s2[:, 2:], s[:, 2:])  # traffic unchanged
    a = env_cfg.a_min + action
    dt = env_cfg.scenario.dt
    np.testing.assert_allclose(s2[:, 1], s[:, 1] + a * dt)
    np.testing.assert_allclose(s2[:, 0], s[:, 0] + s[:, 1] * dt + a * dt**2 / 2)
    np.testing.assert_array_equal(term, s2[:, 0] >= env_cfg.scenario.road_length)
    np.testing.assert_array_equal(r, reward(s, a.astype(float), s2, term, False,
                                            env_cfg)["reward"])
    s[:, 1] = 1.0  # clipped at 0: the platoon stops, it does not roll back
    _, s2, _ = model.transition(s, np.zeros(200, dtype=int))
    assert (s2[:, 1] == 0).all() and (s2[:, 0] >= s[:, 0]).all()
    assert model.state_dict() == {} and model.update(s[0]) is None


# --------------------------------------------------------------------------------------
# The greedy policy's action, the same on every processor (docs/assumptions.md A-30)
# --------------------------------------------------------------------------------------

POLICY_RUN = ROOT / "data" / "runs" / "dyna-seed0-5a75516691fe"  # Dyna-Q N = 20, Kalman
"""A committed policy with a near-tie on a held-out state (the episode that changed between
an AVX-512 and an AVX2 processor with float32 inference)."""


def _policy_observations(n: int = 400) -> np.ndarray:
    """Observations spread over the policy's input box (a fixed seed)."""
    from replication.agents.dqn import GreedyPolicy

    p = GreedyPolicy(POLICY_RUN / "policy.pt")
    off, sc = p.net[0].offset.numpy(), p.net[0].scale.numpy()
    rng = np.random.default_rng(3)
    return (off + sc * rng.uniform(-1, 1, size=(n, off.size))).astype(np.float32)


@pytest.mark.numerics
def test_portable_greedy_is_the_reference_argmax():
    """The fast pass returns the argmax of the fixed-order float64 Q values on every
    observation (and agrees with float32 inference away from near-ties)."""
    from replication.agents.dqn import GreedyPolicy, reference_q_values

    p = GreedyPolicy(POLICY_RUN / "policy.pt")
    obs = _policy_observations()
    ref = [int(np.argmax(reference_q_values(o, *p._net64))) for o in obs]
    assert [p(o) for o in obs] == ref
    f32 = [int(np.argmax(p.q_values(o))) for o in obs]
    assert sum(a != b for a, b in zip(f32, ref, strict=True)) <= 2


@pytest.mark.numerics
def test_portable_greedy_decides_ties_and_near_ties_by_the_reference():
    """Two actions with the same weights tie exactly (lowest index wins); one ulp more bias
    on the second makes the reference decide, and the fast pass follows it."""
    from replication.agents.dqn import float64_layers, portable_greedy, reference_q_values

    net = make_q_network(34, 9, (256, 256), np.zeros(34), np.full(34, 100.0))
    with torch.no_grad():
        net[-1].weight[4] = net[-1].weight[2]
        net[-1].bias[4] = net[-1].bias[2]
        net[-1].bias[2] -= 50.0  # far from a tie with the others
        net[-1].bias[4] -= 50.0
        net[-1].weight[[0, 1, 3, 5, 6, 7, 8]] = 0.0
        net[-1].bias[[0, 1, 3, 5, 6, 7, 8]] = -1e6
    layers = float64_layers(net)
    obs = np.full(34, 40.0, np.float32)
    assert portable_greedy(obs, *layers) == 2  # exact tie: the lowest index
    with torch.no_grad():
        net[-1].bias[4] = torch.nextafter(net[-1].bias[4], torch.tensor(np.inf))
    layers = float64_layers(net)
    assert portable_greedy(obs, *layers) == int(np.argmax(reference_q_values(obs, *layers)))


_PORTABLE_CHILD = """
import hashlib, json, sys
import numpy as np
sys.path.insert(0, {tests!r})
import test_agents as t
from replication.agents.dqn import GreedyPolicy, reference_q_values
from replication.agents.numerics import environment
p = GreedyPolicy(t.POLICY_RUN / "policy.pt")
obs = t._policy_observations()
h = hashlib.sha256()
for o in obs:
    h.update(reference_q_values(o, *p._net64).tobytes())
print(json.dumps({{"actions": [p(o) for o in obs], "reference": h.hexdigest(),
                  "openblas": environment()["OpenBLAS core"]}}))
"""


@pytest.mark.numerics
@pytest.mark.slow
def test_portable_greedy_is_the_same_under_the_avx2_kernels():
    """The reference Q values are the same bits, and the actions the same, in a process
    that takes the AVX2 family's kernels (numerics.AVX2_FAMILY) as in one that takes this
    machine's own; float32 inference differs there (OpenBLAS's Haswell kernels)."""
    from replication.agents.numerics import AVX2_FAMILY

    code = _PORTABLE_CHILD.format(tests=str(TESTS))
    clean = {k: v for k, v in os.environ.items() if k not in AVX2_FAMILY}
    outs = [json.loads(subprocess.run([sys.executable, "-c", code], env=e, check=True,
                                      capture_output=True, text=True).stdout)
            for e in (clean, {**clean, **AVX2_FAMILY})]
    assert outs[1]["openblas"] == "Haswell"
    assert outs[0]["actions"] == outs[1]["actions"]
    assert outs[0]["reference"] == outs[1]["reference"] == REFERENCE_Q_SHA256


REFERENCE_Q_SHA256 = "d9e5afc63469517ccf1c2a7bc720245107fb399f4581482b0b2125676e957339"
"""sha256 of the reference Q values of :func:`_policy_observations` under :data:`POLICY_RUN`:
the same on every IEEE 754 processor (made on an AMD EPYC with AVX-512)."""
