"""The cost of the portable greedy action against float32 inference (docs/benchmarks.md).

Drives a committed policy on held-out warm-up states of its own road (real SUMO) and, at
every step, times the float32 argmax through numpy's BLAS (the rule before A-30),
``portable_greedy`` and the fixed-order reference, and counts the steps at which the fast
pass had to call the reference and those at which the two rules pick other actions. The
platoon is driven by the portable action. Prints one line per measure and the processor.

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_greedy.py \\
        --run data/runs/dyna-seed0-5a75516691fe --states 0 1 2 3
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from replication.agents import dqn
from replication.agents.numerics import describe
from replication.config import TrainConfig, from_dict
from replication.sim.env import PlatoonEnv
from replication.training.policy_eval import held_out_env


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("data/runs/dyna-seed0-5a75516691fe"))
    ap.add_argument("--states", type=at_least(0), nargs="+", default=[0, 1, 2, 3])
    args = ap.parse_args(argv)
    if not (args.run / "config.json").is_file() or not (args.run / "policy.pt").is_file():
        ap.error(f"--run: {args.run} is not a run folder (config.json and policy.pt)")
    cfg = from_dict(TrainConfig, json.loads((args.run / "config.json").read_text()))
    policy = dqn.GreedyPolicy(args.run / "policy.pt")
    calls = {"fallback": 0}
    reference = dqn.reference_q_values

    def counted(*a):
        calls["fallback"] += 1
        return reference(*a)

    dqn.reference_q_values = counted  # count the fast pass's calls of the reference
    env = PlatoonEnv(held_out_env(cfg.env))
    t32 = tp = 0.0
    steps = differ = 0
    try:
        for ep in args.states:
            obs, _ = env.reset(seed=ep, options={"warmup_index": ep})
            done = False
            while not done:
                t0 = time.perf_counter()
                a32 = int(np.argmax(policy.q_values(obs)))
                t1 = time.perf_counter()
                a = dqn.portable_greedy(obs, *policy._net64)
                t2 = time.perf_counter()
                t32, tp = t32 + t1 - t0, tp + t2 - t1
                steps, differ = steps + 1, differ + (a != a32)
                obs, _, term, trunc, _ = env.step(a)
                done = term or trunc
    finally:
        env.close()
        dqn.reference_q_values = reference
    obs = np.asarray(obs, dtype=np.float32)
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        reference(obs, *policy._net64)
    tref = (time.perf_counter() - t0) / n
    print(f"processor: {describe()}")
    print(f"{args.run.name}, states {args.states}: {steps} steps")
    print(f"float32 argmax (numpy BLAS): {1e6 * t32 / steps:.1f} us per step")
    print(f"portable_greedy: {1e6 * tp / steps:.1f} us per step "
          f"(reference called at {calls['fallback']} steps)")
    print(f"fixed-order reference alone: {1e6 * tref:.0f} us per call")
    print(f"steps where the rules pick other actions: {differ}")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
