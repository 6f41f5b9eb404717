"""How long evaluating one new controller takes once the references are recorded (issue 22).

First the references' windows on the profile's first ``--states`` held-out states are
recorded (or reused); then a new controller (a proportional speed controller, never
recorded before) is evaluated with :func:`replication.evaluate_controller` and timed: its
own windows are simulated, every reference's are read from their recordings. Run it on a
quiet machine and record ``uptime`` beside the numbers (docs/benchmarks.md).

    .venv/bin/python scripts/bench_evaluate.py --profile paper --states 8 --workers 1
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid

import numpy as np


def proportional(obs: np.ndarray) -> int:
    """Drive at 8 m/s before the lane drop, 15 m/s after: a = clip(target - v, -5, 3)."""
    target = 8.0 if obs[0] < 700.0 else 15.0
    return int(np.clip(round(target - float(obs[1])), -5, 3)) + 5


def _remove_recordings(name: str, profile: str, states: int) -> None:
    """Remove the timed controller's recordings (a new name each run: they would pile up)."""
    from replication.pipeline.benchmark import as_controller
    from replication.pipeline.experiments import evaluation_env_config
    from replication.profiles import get_profile
    from replication.studies.evaluation import recording_path

    p = get_profile(profile)
    cfg = evaluation_env_config(p)
    ctrl = as_controller(proportional, name)
    for i in range(states):
        recording_path(cfg, ctrl, i, p.evaluation).unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> None:
    import replication
    from replication.__main__ import at_least, script_parser


    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--states", type=at_least(1), default=8)
    ap.add_argument("--workers", type=at_least(1), default=1)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    replication.evaluate_controller(proportional, profile=args.profile, states=args.states,
                                    name="bench-warm", workers=args.workers)
    t1 = time.perf_counter()
    name = f"bench-{uuid.uuid4().hex[:8]}"  # never recorded: its windows are simulated
    res = replication.evaluate_controller(proportional, profile=args.profile,
                                          states=args.states, name=name, workers=args.workers)
    t2 = time.perf_counter()
    again = replication.evaluate_controller(proportional, profile=args.profile,
                                            states=args.states, name=name, reuse=True,
                                            workers=args.workers)
    t3 = time.perf_counter()
    assert again.episodes.to_csv() == res.episodes.to_csv()
    _remove_recordings(name, args.profile, args.states)
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"profile {args.profile}, {args.states} states, workers {args.workers}, "
          f"cores {len(os.sched_getaffinity(0))}")
    print(f"first call (references recorded or reused, warm-up states made): {t1 - t0:.1f} s")
    print(f"one new controller (its {args.states} windows; references reused): "
          f"{t2 - t1:.1f} s ({(t2 - t1) / args.states:.2f} s per state)")
    print(f"the same controller again with reuse=True (nothing simulated): {t3 - t2:.1f} s")
    print(f"uptime: {load}")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
