"""Cost of the held-out policy evaluations during training (issue 20, docs/studies.md).

Drives the final greedy policy of committed study runs on the held-out warm-up states
(``replication.training.policy_eval``: scenario seed + 1000, warm-up indices 0..E-1), as the
worker process does at every evaluation point, and prints the CPU seconds per episode and the
projected share of each run's training wall time for evaluation points every ``--every``
real steps. The first call builds the held-out warm-up states if they are not cached (the
studies' evaluation uses the same ones); that one-time cost is reported apart. Run it niced.

    python scripts/bench_policy_eval.py --runs dqn-seed0-... dyna-seed0-... --episodes 4
"""

from __future__ import annotations

import json
import os
import sys
import time

from replication.config import TrainConfig, from_dict
from replication.sim.env import PlatoonEnv
from replication.sim.scenario import data_dir
from replication.training.policy_eval import evaluate_policy_file, held_out_env


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", required=True, help="run folder names in data/runs")
    ap.add_argument("--episodes", type=at_least(1), default=4)
    ap.add_argument("--every", type=at_least(1), default=2500)
    args = ap.parse_args(argv)
    for name in args.runs:  # every run before the first is measured
        if not (data_dir() / "runs" / name / "done.json").is_file():
            ap.error(f"--runs: {data_dir() / 'runs' / name} is not a finished run folder (no "
                     f"done.json)")
    print(f"load: {os.getloadavg()}")
    for name in args.runs:
        run = data_dir() / "runs" / name
        cfg = from_dict(TrainConfig, json.loads((run / "config.json").read_text()))
        wall = json.loads((run / "done.json").read_text())["wall_time"]
        env = PlatoonEnv(held_out_env(cfg.env))
        eps = tuple(range(args.episodes))
        t0 = time.process_time()
        for e in eps:  # warm-up states: built once, cached
            env.warmup_state(e)
        warm = time.process_time() - t0
        rows = evaluate_policy_file(env, run / "policy.pt", eps)
        env.close()
        cpu = sum(r["cpu_s"] for r in rows)
        points = -(-cfg.total_steps // args.every)
        print(f"{name}: {args.episodes} episodes {cpu:.2f} s CPU ({cpu / len(rows):.3f} s each, "
              f"{sum(r['steps'] for r in rows) / len(rows):.0f} steps), {points} points: "
              f"{points * cpu:.1f} s = {100 * points * cpu / wall:.1f} % of its {wall:.0f} s "
              f"training (warm-up states {warm:.1f} s, once)")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
