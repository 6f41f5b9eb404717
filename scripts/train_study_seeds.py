"""Train the missing seeds of chosen study variants, one run at a time, in a given order.

The ten-seed runs of issue 20: each (study, variant) pair gets the seeds asked for, with
the greedy policy's held-out learning curve (``policy_eval.csv``, every 2.5k real steps).
Finished runs are reused and interrupted ones resume from their checkpoint, so the script
can be restarted at any time. It writes no study summary: the study tables are
regenerated, once the runs are committed, by ``reproduce --profile paper --only 05``.

    PYTHONPATH=$PWD .venv/bin/python scripts/train_study_seeds.py --seeds 3 4 5 6 7 8 9 \\
        planning_model:kalman reward_density:"dqn no_cell_bonus"
"""

from __future__ import annotations

import argparse

from replication.pipeline import ablations
from replication.training.parallel import run_many
from replication.training.policy_eval import PolicyEval


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("arms", nargs="+", metavar="STUDY:VARIANT")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--policy-eval", type=int, default=2_500, metavar="STEPS",
                    help="real steps between greedy-policy evaluations (0: off)")
    args = ap.parse_args()
    cfgs, seen = [], set()
    for arm in args.arms:
        name, _, variant = arm.partition(":")
        study = ablations.get_study(name, seeds=args.seeds)
        for r in ablations.study_runs(study, only=[variant]):
            if r.cfg is not None and not r.done and r.run_dir not in seen:
                seen.add(r.run_dir)
                cfgs.append(r.cfg)
                print(f"{arm} seed {r.seed}: {r.run_dir}", flush=True)
    ev = PolicyEval(every=args.policy_eval) if args.policy_eval else None
    run_many(cfgs, n_workers=1, policy_eval=ev)


if __name__ == "__main__":
    main()
