"""Benchmark (not a test): seeds trained together (issue 23) against the sequential runner.

Measured side by side in one process (one torch thread), on the paper's network
(34-256-256-9, batch 64, MSE loss, gradient clip 10, fused Adam):

1. **The TD update per seed against its FLOP floor.** The machine's single-thread sgemm
   rate (256^3) and the FLOPs of one update's matrix products give the floor
   (``scripts/bench_agents.py``'s definitions); then one update of a single agent
   (``FusedTD``, today's sequential path) and one fused update of K seeds
   (``BatchedLearner.update``), divided by K, at K = 1, 3, 10.
2. **Per-seed real-step throughput on the calibrated SUMO road.** Each configuration is a
   real run of the project's runners into a temporary folder: the sequential
   ``run_training`` of one seed, and ``run_batched`` of K = 1, 3, 10 seeds (one SUMO worker
   process per seed). Learning starts after ``--warmup`` real steps; the rate is taken from
   the runs' own ``metrics.csv`` (real steps and wall time between the first episode end
   after ``--warmup`` and the last), so process start-up and the warm-up are not counted.
   "seed-steps/s" is K times the rate at which every seed advances: the training work the
   machine gets through; "x seq." divides it by the sequential runner's steps/s.
3. **The env workers' own cost**: the pipe round trip of one real step of K workers whose
   env is a trivial numpy stand-in (what the protocol and the process wake-ups cost).

Record ``uptime`` beside the numbers (the machine may be shared); re-run on a quiet
machine with

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_batched.py [--steps 600] [--ks 1 3 10]
"""

from __future__ import annotations

import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_agents import FakePlatoonEnv, _best_us, sgemm_gflops, update_flops  # noqa: E402

from replication.agents.batched import BatchedLearner  # noqa: E402
from replication.agents.dqn import DQNAgent  # noqa: E402
from replication.config import AgentConfig, EnvConfig, TrainConfig  # noqa: E402

AGENT = AgentConfig()  # the paper's: 256-256, batch 64, MSE, clip 10, lr 1e-4, N = 5


def bench_update(ks: list[int], n: int = 100) -> dict[str, float]:
    """Microseconds per seed of one TD update: sequential (``seq``) and fused at each K."""
    env = FakePlatoonEnv()
    sp = env.observation_space
    rng = np.random.default_rng(0)
    kmax = max(ks)
    agents = [DQNAgent(34, 9, AGENT, sp.low, sp.high, seed) for seed in range(kmax)]
    for ag in agents:
        for _ in range(2000):
            ag.buffer.add(rng.uniform(sp.low, sp.high).astype(np.float32),
                          int(rng.integers(9)), float(rng.normal()),
                          rng.uniform(sp.low, sp.high).astype(np.float32), False)
        ag.real_update()  # Adam's state initialised
    out = {"seq": _best_us(agents[0].real_update, n)}
    B = AGENT.batch_size
    for k in ks:
        group = [DQNAgent(34, 9, AGENT, sp.low, sp.high, seed) for seed in range(k)]
        for g, src in zip(group, agents, strict=False):
            g.load_state_dict(src.state_dict())
        learner = BatchedLearner(group)
        idx = [torch.from_numpy(rng.integers(0, 2000, B)) for _ in range(k)]
        bufs = [g._td._bound for g in group]
        s, a, r, s2, d = (torch.stack([b[j].index_select(0, i) for b, i in
                                       zip(bufs, idx, strict=True)]) for j in range(1, 6))
        out[f"K{k}"] = _best_us(lambda s=s, a=a, r=r, s2=s2, d=d, lr=learner:
                                lr.update(s, a, r, s2, d), max(10, n // k)) / k
        learner.release()
    return out


def bench_learn(algo: str, ks: list[int], n: int = 60) -> dict[str, float]:
    """Microseconds per seed of the learning of one real step, without the env: store the
    transition, the real update and (Dyna-Q, ``MacroModel``) the Kalman update and N = 5
    planning updates, the target copy; ``agent.observe`` alone (``seq``) and the
    ``BatchedLearner`` of K seeds (``K<k>``)."""
    from replication.agents.dyna import DynaQAgent
    from replication.core.model import MacroModel

    env = FakePlatoonEnv()
    sp = env.observation_space
    rng = np.random.default_rng(1)
    cfg = dataclasses.replace(AGENT, learning_starts=0, target_update=10**9)

    def make(seed: int) -> DQNAgent:
        if algo == "dqn":
            ag = DQNAgent(34, 9, cfg, sp.low, sp.high, seed)
        else:
            ag = DynaQAgent(34, 9, cfg, sp.low, sp.high, seed, MacroModel(EnvConfig()))
        obs, _ = env.reset(seed=seed)
        for _ in range(1500):
            o2, r, term, trunc, _ = env.step(int(rng.integers(9)))
            ag.buffer.add(obs, int(rng.integers(9)), r, o2, term)
            obs = env.reset()[0] if term or trunc else o2
        return ag

    tr = (env.reset(seed=0)[0], 4, -1.0, env.step(4)[0], False)
    seq = make(0)
    out = {"seq": _best_us(lambda: seq.observe(*tr, 2000), n, blocks=3)}
    for k in ks:
        agents = [make(s) for s in range(k)]
        learner = BatchedLearner(agents)

        def learn(agents=agents, learner=learner) -> None:
            for ag in agents:
                ag.buffer.add(*tr)
            learner.learn([tr[3]] * len(agents), 2000)

        out[f"K{k}"] = _best_us(learn, max(5, n // k), blocks=3) / k
        learner.release()
    return out


def bench_ipc(ks: list[int], n: int = 2000) -> dict[int, float]:
    """Microseconds per real step of the env workers' pipe protocol alone: K workers with a
    numpy stand-in env (``FakePlatoonEnv``, ~30 us a step), every worker sent its action
    before any reply is read, as the batched runner does."""
    from replication.training.batched import EnvWorker

    out = {}
    for k in ks:
        workers = [EnvWorker(FakePlatoonEnv, EnvConfig(), f"bench {i}") for i in range(k)]
        try:
            for w in workers:
                w.spaces()
                w.send_reset(0)
                w.recv()

            def step(workers=workers) -> None:
                for w in workers:
                    w.send_step(4)
                for w in workers:
                    if w.recv()[3]:
                        w.send_reset(0)
                        w.recv()

            out[k] = _best_us(step, n // k, blocks=3)
        finally:
            for w in workers:
                w.close()
    return out


def _rate(run_dir: Path, warmup: int) -> float:
    """Real steps per second of one run between its first episode end after ``warmup``
    and its last (from its metrics.csv)."""
    m = pd.read_csv(run_dir / "metrics.csv")
    m = m[m["step"] > warmup]
    if len(m) < 2:
        raise RuntimeError(f"{run_dir}: fewer than two episode ends after the warm-up; "
                           f"use more --steps")
    return float((m["step"].iloc[-1] - m["step"].iloc[0])
                 / (m["wall_time"].iloc[-1] - m["wall_time"].iloc[0]))


def bench_throughput(algo: str, ks: list[int], steps: int, warmup: int, root: Path
                     ) -> dict[str, float]:
    """Per-seed steps/s of the sequential runner (``seq``) and of run_batched at each K."""
    from replication.training.batched import run_batched
    from replication.training.train import run_training

    env = EnvConfig.from_kwargs(variant="calibrated", time_limit=100)
    agent = dataclasses.replace(AGENT, learning_starts=warmup, planning_steps=5)
    cfgs = [TrainConfig(algo=algo, seed=s, total_steps=warmup + steps,
                        checkpoint_every=10 * (warmup + steps), env=env, agent=agent)
            for s in range(max(ks))]
    out = {"seq": _rate(run_training(cfgs[0], root / f"{algo}-seq", progress=False), warmup)}
    for k in ks:
        dirs = run_batched(cfgs[:k], [root / f"{algo}-K{k}-{s}" for s in range(k)],
                           progress=False)
        out[f"K{k}"] = float(np.mean([_rate(d, warmup) for d in dirs]))
    return out


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    p = script_parser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=at_least(1), default=600, help="timed real steps per run")
    p.add_argument("--warmup", type=at_least(0), default=300, help="real steps before learning")
    p.add_argument("--ks", type=at_least(0), nargs="+", default=[1, 3, 10], help="batch sizes K")
    p.add_argument("--no-sumo", action="store_true", help="only the TD update")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; uptime: {load}")
    print(f"# {platform.machine()}, {os.cpu_count()} cores reported, Python "
          f"{platform.python_version()}, torch {torch.__version__}, numpy {np.__version__}")
    rate = sgemm_gflops()
    flops = update_flops(34, AGENT.hidden, 9, AGENT.batch_size)
    floor = flops / (rate * 1e9) * 1e6
    upd = bench_update(args.ks)
    rate = max(rate, sgemm_gflops())  # the better of two measurements, before and after
    floor = flops / (rate * 1e9) * 1e6
    print(f"\nsgemm {rate:.0f} GFLOP/s; TD update floor {flops / 1e6:.1f} MFLOP = "
          f"{floor:.0f} us\n")
    print("| TD update per seed | us | x floor |\n|---|---|---|")
    print(f"| sequential (FusedTD) | {upd['seq']:.0f} | {upd['seq'] / floor:.2f} |")
    for k in args.ks:
        print(f"| batched, K = {k} | {upd[f'K{k}']:.0f} | {upd[f'K{k}'] / floor:.2f} |")
    learn = {a: bench_learn(a, args.ks) for a in ("dqn", "dyna")}
    print("\n| learning of one real step per seed, no env (us) | DQN | Dyna-Q N=5 |\n"
          "|---|---|---|")
    print(f"| sequential (agent.observe) | {learn['dqn']['seq']:.0f} | "
          f"{learn['dyna']['seq']:.0f} |")
    for k in args.ks:
        print(f"| batched, K = {k} | {learn['dqn'][f'K{k}']:.0f} | "
              f"{learn['dyna'][f'K{k}']:.0f} |")
    ipc = bench_ipc(args.ks)
    print("\n| env workers, pipe round trip per real step (trivial env) | us per step | "
          "us per seed |\n|---|---|---|")
    for k in args.ks:
        print(f"| K = {k} | {ipc[k]:.0f} | {ipc[k] / k:.0f} |")
    if args.no_sumo:
        return
    with tempfile.TemporaryDirectory(prefix="bench-batched-") as tmp:
        res = {algo: bench_throughput(algo, args.ks, args.steps, args.warmup, Path(tmp))
               for algo in ("dqn", "dyna")}
    print("\n| runner | DQN: steps/s of each seed | DQN: seed-steps/s | x seq. | "
          "Dyna-Q N=5: steps/s of each seed | Dyna-Q: seed-steps/s | x seq. |")
    print("|---|---|---|---|---|---|---|")
    cells = [f"{res[a]['seq']:.0f} | {res[a]['seq']:.0f} | 1" for a in ("dqn", "dyna")]
    print(f"| sequential (run_training) | {' | '.join(cells)} |")
    for k in args.ks:
        cells = [f"{res[a][f'K{k}']:.0f} | {k * res[a][f'K{k}']:.0f} | "
                 f"{k * res[a][f'K{k}'] / res[a]['seq']:.2f}" for a in ("dqn", "dyna")]
        print(f"| batched, K = {k} | {' | '.join(cells)} |")
    print(f"\n# done {time.strftime('%H:%M UTC', time.gmtime())}; uptime: "
          f"{subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
