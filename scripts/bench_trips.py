"""Benchmark: the extra cost of issue 21's longer rollout and its trip set, per window.

Usage: ``.venv/bin/python scripts/bench_trips.py [--profile quick] [--states 3] [--rounds 3]``.

From the same warm-up states, in turns (``--rounds`` times, the median kept): the evaluation's
window alone (600 s), a rollout of the longest window without the trip set (1200 s), and the
trip-set rollout (1200 s and on until the vehicles loaded in the window have left, at most the
cap), each with the Krauss-driven platoon and with the stand-at-the-entry rule. Prints a
markdown table of seconds per rollout and the load average beside it (the numbers move with
the machine's load; docs/benchmarks.md holds the numbers of a run).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import sys
import time

from replication.config import EvalConfig
from replication.pipeline.experiments import evaluation_env_config
from replication.sim.env import PlatoonEnv
from replication.sim.rollout import window_rollout
from replication.studies.baseline import krauss_config


def _time(env: PlatoonEnv, policy, steps: int, state: int, trips) -> tuple[float, int]:
    t = time.perf_counter()
    df = window_rollout(env, policy, steps, state, seed=state, trips=trips)
    return time.perf_counter() - t, len(df) - 1


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--states", type=at_least(1), default=3)
    ap.add_argument("--rounds", type=at_least(1), default=3)
    args = ap.parse_args(argv)
    cfg = evaluation_env_config(args.profile)
    ev = EvalConfig()
    dt = cfg.scenario.dt
    window, longest = round(ev.window / dt), round(max(ev.long_windows) / dt)
    cap = round(ev.trip_cap / dt)
    rows = []
    for name, env_cfg, policy in (("krauss", krauss_config(cfg), None),
                                  ("stand_entry", dataclasses.replace(cfg, platoon_control="agent"),
                                   lambda obs: 0)):
        env = PlatoonEnv(env_cfg)
        try:
            for i in range(args.states):  # warm-up states and a first SUMO start, untimed
                env.warmup_state(i)
            window_rollout(env, policy, env_cfg.time_limit, 0, seed=0)
            times: dict[str, list[float]] = {"window": [], "long": [], "trips": []}
            steps = {}
            for _ in range(args.rounds):
                for kind, n, trips in (("window", window, None), ("long", longest, None),
                                       ("trips", longest, (window, cap))):
                    total, count = 0.0, 0
                    for i in range(args.states):
                        dt_s, k = _time(env, policy, n, i, trips)
                        total, count = total + dt_s, count + k
                    times[kind].append(total / args.states)
                    steps[kind] = count / args.states
        finally:
            env.close()
        med = {k: statistics.median(v) for k, v in times.items()}
        rows.append((name, med, steps))
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; profile {args.profile}, "
          f"{args.states} states, median of {args.rounds} rounds, s per rollout\n")
    print("| controller | window (600 s) | 1200 s, no trip set | trip set (steps) | "
          "extra over the window |")
    print("|---|---|---|---|---|")
    for name, med, steps in rows:
        print(f"| {name} | {med['window']:.2f} | {med['long']:.2f} | {med['trips']:.2f} "
              f"({steps['trips']:.0f}) | {med['trips'] - med['window']:+.2f} s "
              f"(trip set alone {med['trips'] - med['long']:+.2f} s) |")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
