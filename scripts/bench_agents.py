"""Benchmark (not a test): the agents' training speed, every target a ratio from one run.

Measures, on one thread, side by side in one process:

1. the machine's single-thread sgemm rate (``torch.mm`` of 256 x 256 matrices, best of
   several blocks) and from it the FLOP floor of one TD update of the 34-256-256-9 network
   on a batch of 64 (target forward + online forward + backward; Adam and the clipping
   are not counted); then the measured update, ours (``FusedTD``) and the autograd
   ``td_update`` it replaces ("before"), as a multiple of that floor;
2. our DQN's training steps/s against Stable-Baselines3's DQN (if installed) with the same
   hyperparameters: batch 64, one update per step (train_freq 1), target copy every 1000
   steps, Huber loss (SB3's), epsilon fixed at 0.05;
3. Dyna-Q's cost per real step (N = 5, ``MacroModel``) as a multiple of DQN's, on the cheap
   fake environment (the agents' own cost) and on the calibrated SUMO road (what training
   pays; ``--no-sumo`` skips it), with the fast path and with the autograd one;
4. one greedy action: numpy forward pass on views of the weights vs torch.

The fake environment is a numpy stand-in with the platoon MDP's shapes (obs (34,) in the
real observation bounds, 9 actions).

    .venv/bin/python scripts/bench_agents.py [--steps 2000] [--out FILE.md]
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import platform
import sys
import time

import gymnasium as gym
import numpy as np
import torch

from replication.agents.dqn import DQNAgent, td_update
from replication.agents.dyna import DynaQAgent
from replication.config import AgentConfig, EnvConfig

ENV_CFG = EnvConfig()


def obs_bounds(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    try:
        from replication.sim.env import obs_bounds as real_bounds

        return real_bounds(cfg)
    except ImportError:
        sc = cfg.scenario
        n = sc.n_cells
        rho_max = 2.0 * np.asarray(sc.cell_lanes) * sc.dx / sc.hdv_length
        high = np.concatenate([[sc.road_length, sc.speed_limit], rho_max,
                               np.full(n, sc.speed_limit)])
        return np.zeros(2 + 2 * n, np.float32), high.astype(np.float32)


class FakePlatoonEnv(gym.Env):
    """Cheap numpy stand-in with the platoon MDP's spaces (obs (34,), Discrete(9))."""

    def __init__(self, cfg: EnvConfig = ENV_CFG, time_limit: int = 200) -> None:
        self.cfg = cfg
        low, high = obs_bounds(cfg)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Discrete(cfg.n_actions)
        self.n = cfg.scenario.n_cells
        self.time_limit = time_limit
        self.s = np.zeros(2 + 2 * self.n)
        self.t = 0

    def _obs(self) -> np.ndarray:
        return self.s.astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        sc = self.cfg.scenario
        rho = self.np_random.uniform(0, 15, self.n)
        self.s = np.concatenate([[sc.preheat_length, sc.speed_limit], rho,
                                 sc.speed_limit * (1 - rho / 40)])
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        sc = self.cfg.scenario
        a = self.cfg.action_to_accel(action)
        v = float(np.clip(self.s[1] + a, 0, sc.speed_limit))
        self.s[0] += v
        self.s[1] = v
        rho = np.clip(self.s[2:2 + self.n] + self.np_random.normal(0, 0.5, self.n), 0, 30)
        self.s[2:2 + self.n] = rho
        self.s[2 + self.n:] = sc.speed_limit * (1 - rho / 40)
        self.t += 1
        terminated = self.s[0] >= sc.road_length
        truncated = self.t >= self.time_limit and not terminated
        return self._obs(), -1.0 - 0.1 * a * a, terminated, truncated, {}


class FakeModel:
    """A cheap numpy model with MacroModel's interface (a few vectorised ops per batch)."""

    def __init__(self, cfg: EnvConfig = ENV_CFG) -> None:
        self.cfg = cfg
        self.V = np.full(cfg.scenario.n_cells, 15.0)

    def transition(self, s, action):
        s = np.asarray(s, dtype=np.float64)
        n = self.cfg.scenario.n_cells
        a = self.cfg.a_min + np.asarray(action)
        s2 = s.copy()
        s2[:, 1] = np.clip(s[:, 1] + a, 0, 15)
        s2[:, 0] += s2[:, 1]
        rho = s[:, 2:2 + n]
        flow = np.minimum(rho * self.V / 50, 10.0)
        s2[:, 2:2 + n] = rho + np.diff(flow, prepend=flow[:, :1], axis=1)
        s2[:, 2 + n:] = self.V * (1 - s2[:, 2:2 + n] / 40)
        return -1.0 - 0.1 * a * a, s2, s2[:, 0] >= 1000

    def update(self, s_next):
        self.V = 0.99 * self.V + 0.01 * np.asarray(s_next)[-self.cfg.scenario.n_cells:]

    def state_dict(self):
        return {"V": self.V.copy()}

    def load_state_dict(self, state):
        self.V = np.array(state["V"])


class AutogradDQN(DQNAgent):
    """DQN with the autograd update of before issue 12 (``td_update``), for comparison."""

    def real_update(self) -> float:
        idx = self.buffer.sample_indices(self.rng, self.cfg.batch_size)
        loss = td_update(self.q_net, self.target_net, self.optimizer,
                         **self.buffer.batch(idx), cfg=self.cfg)
        self.n_updates += 1
        return loss


class AutogradDynaQ(DynaQAgent):
    """Dyna-Q as before issue 12: autograd updates, one target pass per update."""

    real_update = AutogradDQN.real_update

    def observe(self, s, a, r, s_next, terminated, step):
        self.buffer.add(s, a, r, s_next, terminated)
        learn = self.learn_now(step)
        loss = self.real_update() if learn else float("nan")
        self.model.update(np.asarray(s_next))
        if learn:
            B, n = self.cfg.batch_size, self.cfg.planning_steps
            idx = self.buffer.sample_indices(self.rng, n * B)
            s_, a_ = self.buffer.s[idx], self.buffer.a[idx]
            r_m, s2_m, d_m = self.model.transition(s_, a_)
            for k in range(n):
                b = slice(k * B, (k + 1) * B)
                td_update(self.q_net, self.target_net, self.optimizer, s_[b], a_[b],
                          np.asarray(r_m[b], np.float32), np.asarray(s2_m[b], np.float32),
                          np.asarray(d_m[b], np.float32), cfg=self.cfg)
        self.maybe_copy_target(step)
        return {"loss": loss}


def _best_us(f, n: int, blocks: int = 5) -> float:
    """Best over ``blocks`` of the mean time of ``n`` calls of ``f``, in microseconds."""
    f()
    best = float("inf")
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def sgemm_gflops(size: int = 256, n: int = 400) -> float:
    """Single-thread sgemm rate of ``torch.mm`` on ``size`` x ``size`` float32 matrices."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    out = torch.empty(size, size)
    us = _best_us(lambda: torch.mm(a, b, out=out), n)
    return 2.0 * size**3 / (us * 1e-6) / 1e9


def update_flops(obs_dim: int, hidden: tuple[int, ...], n_actions: int, batch: int) -> float:
    """FLOPs of one TD update's matrix products: target forward, online forward, backward
    (weight gradients of every layer, input gradients of all but the first)."""
    widths = [obs_dim, *hidden, n_actions]
    fwd = sum(2.0 * batch * i * o for i, o in zip(widths[:-1], widths[1:], strict=True))
    bwd = 2 * fwd - 2.0 * batch * widths[0] * widths[1]
    return 2 * fwd + bwd


def bench_update(cls, cfg: AgentConfig, n: int = 300, seed: int = 0) -> float:
    """Microseconds per real TD update (``real_update``) of an agent with a full buffer."""
    env = FakePlatoonEnv()
    sp = env.observation_space
    agent = cls(sp.shape[0], env.action_space.n, cfg, sp.low, sp.high, seed)
    rng = np.random.default_rng(seed)
    for _ in range(5000):
        agent.buffer.add(rng.uniform(sp.low, sp.high).astype(np.float32),
                         int(rng.integers(9)), float(rng.normal()),
                         rng.uniform(sp.low, sp.high).astype(np.float32), False)
    return _best_us(agent.real_update, n)


AGENT_CFG = AgentConfig(hidden=(256, 256), batch_size=64, train_freq=1, learning_starts=1000,
                        target_update=1000, loss="huber", eps_start=0.05, eps_end=0.05,
                        eps_decay_steps=1, planning_steps=5)


def bench_ours(algo: str, steps: int, warmup: int, model=None, seed: int = 0,
               env_fn=FakePlatoonEnv, autograd: bool = False) -> float:
    """Training steps/s of our agent over ``steps`` steps after ``warmup`` (no-update) steps
    (``autograd``: the update path of before issue 12)."""
    env = env_fn()
    sp = env.observation_space
    cfg = dataclasses.replace(AGENT_CFG, learning_starts=warmup)
    args = (sp.shape[0], env.action_space.n, cfg, sp.low, sp.high, seed)
    if algo == "dqn":
        agent = (AutogradDQN if autograd else DQNAgent)(*args)
    else:
        agent = (AutogradDynaQ if autograd else DynaQAgent)(*args, model)
    obs, _ = env.reset(seed=seed)
    t0 = 0.0
    try:
        for step in range(warmup + steps):
            if step == warmup:
                t0 = time.perf_counter()
            a = agent.act(obs, step)
            obs2, r, term, trunc, _ = env.step(a)
            agent.observe(obs, a, r, obs2, term, step)
            obs = env.reset()[0] if term or trunc else obs2
        return steps / (time.perf_counter() - t0)
    finally:
        env.close()


def bench_sb3(steps: int, warmup: int, seed: int = 0) -> float | None:
    """Training steps/s of Stable-Baselines3's DQN with the same settings, or None."""
    try:
        from stable_baselines3 import DQN
    except ImportError:
        return None
    model = DQN("MlpPolicy", FakePlatoonEnv(), learning_rate=AGENT_CFG.lr,
                buffer_size=AGENT_CFG.buffer_size, learning_starts=warmup,
                batch_size=AGENT_CFG.batch_size, gamma=AGENT_CFG.gamma, train_freq=1,
                gradient_steps=1, target_update_interval=AGENT_CFG.target_update,
                exploration_initial_eps=0.05, exploration_final_eps=0.05,
                max_grad_norm=AGENT_CFG.grad_clip, policy_kwargs={"net_arch": [256, 256]},
                device="cpu", seed=seed, verbose=0)
    model.learn(total_timesteps=warmup + 1)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def bench_greedy(n: int = 5000) -> tuple[float, float]:
    """Microseconds per greedy action: numpy views vs torch.no_grad."""
    env = FakePlatoonEnv()
    sp = env.observation_space
    agent = DQNAgent(sp.shape[0], env.action_space.n, AGENT_CFG, sp.low, sp.high, 0)
    obs = env.reset(seed=0)[0]
    t0 = time.perf_counter()
    for _ in range(n):
        agent.greedy(obs)
    t_np = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(n):
            int(agent.q_net(torch.as_tensor(obs)).argmax())
    t_torch = (time.perf_counter() - t0) / n * 1e6
    return t_np, t_torch


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    p = script_parser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=at_least(1), default=2000,
                   help="timed training steps (DQN, SB3)")
    p.add_argument("--dyna-steps", type=at_least(1), default=500, help="timed real steps (Dyna-Q)")
    p.add_argument("--warmup", type=at_least(0), default=1000, help="steps before learning starts")
    p.add_argument("--no-sumo", action="store_true", help="skip the runs on the SUMO road")
    p.add_argument("--rounds", type=at_least(1), default=3, help="rounds of every measurement")
    p.add_argument("--out", help="also write the tables to this markdown file")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from replication.core.model import MacroModel

    flops = update_flops(34, AGENT_CFG.hidden, 9, AGENT_CFG.batch_size)
    mse = dataclasses.replace(AGENT_CFG, loss="mse")
    env_fn = None
    if not args.no_sumo:
        from replication.sim.env import PlatoonEnv

        def env_fn():
            return PlatoonEnv(ENV_CFG)

    rounds: list[dict[str, float]] = []
    for _ in range(args.rounds):  # everything once per round, so that a round shares a load
        m: dict[str, float] = {"rate": sgemm_gflops()}
        m["upd"] = bench_update(DQNAgent, mse)
        m["upd_auto"] = bench_update(AutogradDQN, mse)
        m["rate"] = max(m["rate"], sgemm_gflops())
        m["dqn"] = bench_ours("dqn", args.steps, args.warmup)
        m["dqn_auto"] = bench_ours("dqn", args.steps, args.warmup, autograd=True)
        sb3 = bench_sb3(args.steps, args.warmup)
        m["sb3"] = math.nan if sb3 is None else sb3
        for auto, tag in ((False, ""), (True, "_auto")):
            m["dyna" + tag] = bench_ours("dyna", args.dyna_steps, args.warmup,
                                         model=MacroModel(ENV_CFG), autograd=auto)
            if env_fn is not None:
                for algo in ("dqn", "dyna"):
                    m[f"sumo_{algo}{tag}"] = bench_ours(
                        algo, args.dyna_steps if algo == "dyna" else args.steps,
                        args.warmup, model=MacroModel(ENV_CFG), env_fn=env_fn,
                        autograd=auto)
        rounds.append(m)
    t_np, t_torch = bench_greedy()

    def med(f) -> float:
        """Median over the rounds of ``f(round)`` (a ratio is taken within each round)."""
        return float(np.median([f(r) for r in rounds]))

    def val(key: str) -> float:
        return med(lambda r: r[key])

    rate = val("rate")
    rows = [
        "| quantity | value (before: the autograd update) | ratio | ratio before | target |",
        "|---|---|---|---|---|",
        f"| sgemm rate, 256^3, one thread | {rate:.0f} GFLOP/s | | | |",
        f"| TD update FLOP floor ({flops / 1e6:.1f} MFLOP at the sgemm rate) | "
        f"{flops / (rate * 1e9) * 1e6:.0f} us | 1 | 1 | |",
        f"| TD update (MSE, grad clip 10, fused Adam); ratio = time / floor | "
        f"{val('upd'):.0f} us (before {val('upd_auto'):.0f} us) | "
        f"{med(lambda r: r['upd'] * r['rate'] * 1e3 / flops):.2f} | "
        f"{med(lambda r: r['upd_auto'] * r['rate'] * 1e3 / flops):.2f} | <= 1.5 |",
        f"| our DQN, fake env | {val('dqn'):.0f} steps/s (before {val('dqn_auto'):.0f}) "
        f"| | | |",
    ]
    if math.isnan(rounds[0]["sb3"]):
        rows.append("| SB3 DQN, fake env; ratio = ours / SB3 | skipped (not installed) "
                    "| | | >= 2 |")
    else:
        rows.append(f"| SB3 DQN, fake env; ratio = ours / SB3 | {val('sb3'):.0f} steps/s | "
                    f"{med(lambda r: r['dqn'] / r['sb3']):.2f} | "
                    f"{med(lambda r: r['dqn_auto'] / r['sb3']):.2f} | >= 2 |")
    rows.append(f"| Dyna-Q N=5, fake env; ratio = cost per real step / DQN's | "
                f"{val('dyna'):.0f} steps/s (before {val('dyna_auto'):.0f}) | "
                f"{med(lambda r: r['dqn'] / r['dyna']):.2f} | "
                f"{med(lambda r: r['dqn_auto'] / r['dyna_auto']):.2f} | <= 2 |")
    if env_fn is not None:
        # the paper profile: 3 seeds x 200k real steps of each algorithm
        def paper(r, tag=""):
            return 3 * 200_000 * (1 / r["sumo_dqn" + tag] + 1 / r["sumo_dyna" + tag]) / 60

        rows += [
            f"| our DQN, SUMO calibrated road | {val('sumo_dqn'):.0f} steps/s (before "
            f"{val('sumo_dqn_auto'):.0f}) | | | |",
            f"| Dyna-Q N=5, SUMO road; ratio = cost per real step / DQN's | "
            f"{val('sumo_dyna'):.0f} steps/s (before {val('sumo_dyna_auto'):.0f}) | "
            f"{med(lambda r: r['sumo_dqn'] / r['sumo_dyna']):.2f} | "
            f"{med(lambda r: r['sumo_dqn_auto'] / r['sumo_dyna_auto']):.2f} | <= 2 |",
            f"| paper profile's training at these rates (3 x 200k real steps each of DQN "
            f"and Dyna-Q) | {med(paper):.0f} min (before "
            f"{med(lambda r: paper(r, '_auto')):.0f} min) | | | <= 60 min |",
        ]
    try:
        sb3_version = importlib.metadata.version("stable-baselines3")
    except importlib.metadata.PackageNotFoundError:
        sb3_version = "not installed"
    lines = [
        f"Machine: {platform.processor() or platform.machine()}, Python "
        f"{platform.python_version()}, torch {torch.__version__}, 1 thread; "
        f"SB3 {sb3_version}.",
        "",
        f"Settings: 34-256-256-9 MLP, batch 64, train_freq 1, target copy every 1000, Huber "
        f"loss (the TD update row: MSE), eps 0.05, {args.warmup} warm-up steps, then "
        f"{args.steps} timed steps ({args.dyna_steps} for Dyna-Q). Every number is the "
        f"median over {args.rounds} rounds, every ratio taken within a round.",
        "",
        *rows,
        "",
        f"Greedy action for one observation: numpy views {t_np:.1f} us, "
        f"torch.no_grad {t_torch:.1f} us.",
    ]
    table = "\n".join(lines)
    print(table)
    if args.out:
        with open(args.out, "w") as f:
            f.write("# Agent benchmarks (scripts/bench_agents.py)\n\n" + table + "\n")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
