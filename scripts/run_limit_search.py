"""Search the road's limit on held-out states (issue 21, item 3), resumable.

Per state: the references and trained policies over the search's window, then Optuna's seeded
TPE over the plan family (replication/studies/limit.py), then the best plans replayed
perturbed. One JSON file per state is written atomically under ``--out``; a rerun reuses the
finished states of the same search and searches the rest. Then the summary with the paired
intervals is written beside them (replication/pipeline/limit_report.py), which is all the
report reads.

The committed search (docs/benchmarks.md has its measured cost):

    PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_search.py --states 16 --trials 50 \\
        --perturbations 6 --idle-rate 0.6646

A bigger one, elsewhere (and on two cores): ``--trials 300 --states 32 --workers 2 --out
data/results/limit-big``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def _idle_rate(given: float | None) -> float:
    """The idle fuel rate: the one given, else SUMO's (``sumo_sim.idle_fuel_rate_ml_s``)."""
    if given is not None:
        return given
    from replication.sim import sumo_sim

    fn = getattr(sumo_sim, "idle_fuel_rate_ml_s", None)
    if fn is None:
        raise SystemExit("give --idle-rate (ml/s per waiting vehicle): "
                         "replication.sim.sumo_sim.idle_fuel_rate_ml_s is not there")
    return float(fn() if callable(fn) else fn)


def main() -> None:
    from replication.pipeline.limit_report import write_summary
    from replication.pipeline.limit_search import limit_dir, run_limit_search
    from replication.studies.limit import SearchConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="paper", help="named profile whose held-out states "
                    "are searched (default paper)")
    ap.add_argument("--states", type=int, default=16, help="the first N held-out states")
    ap.add_argument("--trials", type=int, default=SearchConfig.trials)
    ap.add_argument("--perturbations", type=int, default=SearchConfig.perturbations)
    ap.add_argument("--window", type=float, default=SearchConfig.window)
    ap.add_argument("--seed", type=int, default=SearchConfig.seed)
    ap.add_argument("--idle-rate", type=float, default=None, metavar="ML_S",
                    help="fuel of an idling vehicle, ml/s (default: SUMO's, from sumo_sim)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-trained", action="store_true",
                    help="do not measure the trained policies on the states")
    ap.add_argument("--out", type=Path, default=None, help="results folder (default "
                    "data/results/limit)")
    args = ap.parse_args()
    search = SearchConfig(trials=args.trials, perturbations=args.perturbations,
                          window=args.window, seed=args.seed,
                          idle_rate_ml_s=_idle_rate(args.idle_rate))
    out = args.out if args.out is not None else limit_dir()
    t0 = time.perf_counter()
    res = run_limit_search(args.profile, list(range(args.states)), search, out,
                           workers=args.workers, with_trained=not args.no_trained)
    wall = time.perf_counter() - t0
    write_summary(out)
    print(f"searched {len(res['searched'])} states, reused {len(res['reused'])}, in "
          f"{wall:.0f} s wall (load average now {os.getloadavg()[0]:.2f}); results in {out}")


if __name__ == "__main__":
    main()
