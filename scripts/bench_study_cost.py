"""Cost per real training step of the study runs (docs/studies.md).

Times ``--steps`` real steps of DQN and of Dyna-Q with N planning updates on the calibrated
road (the paper's hyperparameters, ``learning_starts`` = 1000), each in a scratch folder, and
prints the mean cost per real step after learning starts (from the runs' per-episode wall
times) and over the whole run. Run it niced; the core is shared.

    python scripts/bench_study_cost.py --steps 2000 --planning 0 5 20
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from replication.config import AgentConfig, TrainConfig
from replication.pipeline import experiments
from replication.training.train import load_metrics, run_training


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=at_least(1), default=2000)
    ap.add_argument("--planning", type=at_least(0), nargs="+", default=[0, 5, 20])
    ap.add_argument("--profile", default="short")
    args = ap.parse_args(argv)
    env = experiments.env_config(args.profile)
    variants = [("dqn", 0)] + [("dyna", n) for n in args.planning]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for algo, n in variants:
            cfg = TrainConfig(algo=algo, seed=0, total_steps=args.steps,
                              checkpoint_every=10 * args.steps, env=env,
                              agent=AgentConfig(planning_steps=n))
            t0 = time.perf_counter()
            d = run_training(cfg, Path(tmp) / f"{algo}-{n}", progress=False)
            wall = time.perf_counter() - t0
            m = load_metrics(d)
            done = json.loads((d / "done.json").read_text())
            late = m[m["step"] > cfg.agent.learning_starts]
            if len(late) >= 2:
                rate = float(np.diff(late["wall_time"].to_numpy()[[0, -1]])[0]
                             / np.diff(late["step"].to_numpy()[[0, -1]])[0])
            else:
                rate = float("nan")
            rows.append((algo, n, done["steps"], wall, 1e3 * wall / done["steps"], 1e3 * rate))
            print(f"{algo:4s} N={n:2d}: {done['steps']} steps in {wall:.1f} s "
                  f"({1e3 * wall / done['steps']:.2f} ms/step overall, "
                  f"{1e3 * rate:.2f} ms/step after learning starts)", flush=True)
    print("\n| agent | N | steps | wall (s) | ms/step overall | ms/step learning |")
    print("|---|---|---|---|---|---|")
    for algo, n, steps, wall, overall, learning in rows:
        print(f"| {algo} | {n} | {steps} | {wall:.1f} | {overall:.2f} | {learning:.2f} |")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
