"""Train Stable-Baselines3's PPO at its default hyperparameters on a profile's training road,
for the benchmark's leaderboard (issue 22).

The environment is the profile's training environment (its warm-up states, episode ``k``
reset with ``episode_seed(seed, k)`` as our runs are, through
:class:`replication.training.peer.EpisodeLog`), raw observations, one environment, PPO's
defaults (``MlpPolicy``, n_steps 2048, batch 64, 10 epochs, lr 3e-4), one torch thread.
Writes ``model.zip``, ``metrics.csv`` (one row per training episode) and ``ppo.json`` to
``--out``; a finished folder is reused. SB3 drives its own loop, so an interrupted run starts
over. Then evaluate it like any controller:

    PYTHONPATH=$PWD .venv/bin/python scripts/train_sb3_ppo.py --profile paper --seed 0
    .venv/bin/python -m replication evaluate --policy data/results/paper/sb3_ppo/model.zip \\
        --profile paper --name sb3_ppo
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--seed", type=at_least(0), default=0)
    ap.add_argument("--steps", type=at_least(1), default=None,
                    help="real steps (default: the profile's train_steps)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder (default: data/results/<profile>/sb3_ppo)")
    args = ap.parse_args(argv)

    import stable_baselines3
    import torch
    from stable_baselines3 import PPO

    from replication.io import atomic_to_csv, atomic_write_json
    from replication.pipeline.experiments import results_dir, train_configs
    from replication.profiles import get_profile
    from replication.sim.env import make_env
    from replication.training.peer import EpisodeLog

    torch.set_num_threads(1)
    p = get_profile(args.profile)
    steps = int(args.steps or p.train_steps)
    if steps < 1 or args.seed < 0:
        raise SystemExit("error: --steps must be >= 1 and --seed >= 0")
    out = args.out or results_dir(p) / "sb3_ppo"
    if (out / "ppo.json").exists():
        print(f"finished already: {out}")
        return
    cfg = train_configs(p)[0]
    rows: list[dict] = []
    env = EpisodeLog(make_env(cfg.env), args.seed, rows.append)
    t0 = time.process_time()
    model = PPO("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps)
    env.close()
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")
    atomic_to_csv(pd.DataFrame(rows), out / "metrics.csv")
    atomic_write_json(out / "ppo.json", {
        "profile": p.key, "seed": args.seed, "steps": steps, "episodes": len(rows),
        "algorithm": "PPO", "policy": "MlpPolicy", "hyperparameters": "SB3 defaults",
        "stable_baselines3": stable_baselines3.__version__, "cpu_s": time.process_time() - t0})
    print(f"wrote {out}")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
