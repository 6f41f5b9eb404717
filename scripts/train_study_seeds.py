"""Train the missing seeds of chosen study variants in a given order (one at a time, or K
seeds of a variant together with ``--batch-seeds K``).

The ten-seed runs of issue 20: each (study, variant) pair gets the seeds asked for, with
the greedy policy's held-out learning curve (``policy_eval.csv``, every 2.5k real steps).
Finished runs are reused and interrupted ones resume from their checkpoint, so the script
can be restarted at any time. It writes no study summary: the study tables are
regenerated, once the runs are committed, by ``reproduce --profile paper --only 05``.
With ``--backfill``, finished runs of those seeds that were trained without the curve get it
(:func:`replication.training.backfill.backfill_policy_eval`: trained again in a scratch
folder, adopted only if the retraining equals the committed run).

    PYTHONPATH=$PWD .venv/bin/python scripts/train_study_seeds.py --seeds 3 4 5 6 7 8 9 \\
        planning_model:kalman reward_density:"dqn no_cell_bonus"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from replication.pipeline import ablations
from replication.training.parallel import run_many
from replication.training.policy_eval import PolicyEval


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("arms", nargs="+", metavar="STUDY:VARIANT")
    ap.add_argument("--seeds", type=at_least(0), nargs="+", required=True)
    ap.add_argument("--policy-eval", type=at_least(0), default=2_500, metavar="STEPS",
                    help="real steps between greedy-policy evaluations (0: off)")
    ap.add_argument("--batch-seeds", type=int, default=1, metavar="K",
                    help="seeds of a variant trained together in one learner (issue 23; "
                         "the same runs as one at a time)")
    ap.add_argument("--backfill", action="store_true",
                    help="give finished runs without a curve theirs (retrained, checked)")
    args = ap.parse_args(argv)
    if args.backfill:
        _backfill(args)
        return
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
    run_many(cfgs, n_workers=1, policy_eval=ev, batch_seeds=args.batch_seeds)


def _backfill(args: argparse.Namespace) -> None:
    import tempfile

    from replication.training.backfill import backfill_policy_eval
    from replication.training.policy_eval import load_policy_eval

    spec = PolicyEval(every=args.policy_eval or 2_500)
    for arm in args.arms:
        name, _, variant = arm.partition(":")
        for r in ablations.study_runs(ablations.get_study(name, seeds=args.seeds),
                                      only=[variant]):
            if r.cfg is None or not r.done or load_policy_eval(r.run_dir) is not None:
                continue
            print(f"{arm} seed {r.seed}: backfilling {r.run_dir}", flush=True)
            with tempfile.TemporaryDirectory(prefix="backfill-") as tmp:
                backfill_policy_eval(r.run_dir, spec, Path(tmp) / "run")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
