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

The second method over the same family (issue 35), and the 600 s window searched for its own
objective:

    PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_search.py --states 16 --trials 100 \
        --method cmaes --perturbations 6 --idle-rate 0.6646 --out data/results/limit-cmaes
    PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_search.py --states 16 --trials 50 \
        --window 600 --perturbations 6 --idle-rate 0.6646 --out data/results/limit-600

A bigger one, elsewhere (and on two cores): ``--trials 300 --states 32 --workers 2 --out
data/results/limit-big``. ``--window`` is any length from the profile's time limit on (400 s on
the named profiles); the shorter windows also measured are those of the default (600 and
900 s) that are shorter than it, or the window itself. A bad setting is one line on stderr and
exit status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path
from typing import Any


def _parser() -> argparse.ArgumentParser:
    from replication.__main__ import _Parser  # one-line argparse errors, exit status 2
    from replication.studies.limit import SearchConfig

    ap = _Parser(prog="run_limit_search.py", description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="paper", help="named profile whose held-out states "
                    "are searched (default paper)")
    ap.add_argument("--states", type=int, default=16, help="the first N held-out states "
                    "(N >= 1)")
    ap.add_argument("--trials", type=int, default=SearchConfig.trials)
    ap.add_argument("--perturbations", type=int, default=SearchConfig.perturbations)
    ap.add_argument("--window", type=float, default=SearchConfig.window,
                    help="seconds the search minimises over, at least the profile's time "
                    "limit")
    ap.add_argument("--seed", type=int, default=SearchConfig.seed)
    ap.add_argument("--method", default=SearchConfig.method,
                    help="search method: tpe (Optuna's TPE, the committed search) or cmaes "
                    "(CMA-ES over the same plan family)")
    ap.add_argument("--idle-rate", type=float, default=None, metavar="ML_S",
                    help="fuel of an idling vehicle, ml/s (default: SUMO's, measured once)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-trained", action="store_true",
                    help="do not measure the trained policies on the states")
    ap.add_argument("--out", type=Path, default=None, help="results folder (default "
                    "data/results/limit)")
    ap.add_argument("--bound", action="store_true",
                    help="only write the bound (bound.csv, envelope.csv) into the committed "
                    "search's folder data/results/limit, with the plans of every search "
                    "(limit, limit-cmaes, limit-600); simulates only reference windows not "
                    "recorded yet")
    return ap


def report_windows(window: float) -> tuple[float, ...]:
    """The shorter windows also measured: the default ones shorter than ``window``, or
    ``window`` itself when none is (so that ``--window 600`` is a search of its own)."""
    from replication.studies.limit import SearchConfig

    shorter = tuple(w for w in SearchConfig.report_windows if w < window)
    return shorter or (float(window),)


def _check(args: argparse.Namespace) -> tuple[Any, Any]:
    """The search and the environment, every setting checked (nothing is written or run).

    Raises:
        ConfigError: a bad setting, named with its range.
    """
    from replication.config import ConfigError
    from replication.pipeline.experiments import evaluation_env_config
    from replication.studies.limit import SearchConfig

    cfg = evaluation_env_config(args.profile)
    if not 1 <= args.states <= cfg.n_warmup_states:
        raise ConfigError(f"--states must be in [1, {cfg.n_warmup_states}] (the profile's "
                          f"held-out states), got {args.states}")
    if args.workers < 1:
        raise ConfigError(f"--workers must be an integer >= 1, got {args.workers}")
    for flag, value in (("--window", args.window), ("--idle-rate", args.idle_rate)):
        if value is not None and not math.isfinite(value):
            raise ConfigError(f"{flag} must be a finite number, got {value}")
    search = SearchConfig(trials=args.trials, perturbations=args.perturbations,
                          window=args.window, report_windows=report_windows(args.window),
                          seed=args.seed, method=args.method,
                          idle_rate_ml_s=0.0 if args.idle_rate is None else args.idle_rate)
    search.check(cfg)
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out {args.out} is a file, not a folder")
    if not args.no_trained:  # the trained policies must be there before the search starts
        from replication.pipeline.experiments import trained_runs

        try:
            trained_runs(args.profile)
        except FileNotFoundError as exc:
            raise ConfigError(f"{exc}, or give --no-trained") from exc
    return search, cfg


def _run(args: argparse.Namespace) -> int:
    from replication.pipeline.limit_report import write_summary
    from replication.pipeline.limit_search import limit_dir, run_limit_search

    if args.bound:
        from replication.pipeline.limit_bound import SEARCHES, bracket_summary, write_bound

        home = limit_dir()
        others = [home.parent / name for _, name in SEARCHES if name != home.name]
        t0 = time.perf_counter()
        table = write_bound(args.profile, home, [p for p in others if p.is_dir()])
        print(bracket_summary(table).round(2).to_string(index=False))
        print(f"bound written to {home} in {time.perf_counter() - t0:.0f} s")
        return 0
    search, cfg = _check(args)
    if args.idle_rate is None:  # SUMO's, measured once the settings are known to be good
        from replication.studies.evaluation import idle_rate

        search = dataclasses.replace(search, idle_rate_ml_s=float(idle_rate(cfg)))
    out = args.out if args.out is not None else limit_dir()
    t0 = time.perf_counter()
    res = run_limit_search(args.profile, list(range(args.states)), search, out,
                           workers=args.workers, with_trained=not args.no_trained)
    wall = time.perf_counter() - t0
    write_summary(out)
    print(f"searched {len(res['searched'])} states, reused {len(res['reused'])}, in "
          f"{wall:.0f} s wall (load average now {os.getloadavg()[0]:.2f}); results in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the search; a user's error is one line on stderr and exit status 2 (as
    ``python -m replication``), the machine's (a full disk) one line and status 1."""
    from replication.__main__ import _one_line, _user_errors
    from replication.io import describe_os_error

    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except _user_errors() as exc:
        return _one_line(exc, 2)
    except OSError as exc:
        msg = describe_os_error(exc)
        if msg is None:
            raise
        return _one_line(msg, 1)


if __name__ == "__main__":
    sys.exit(main())
