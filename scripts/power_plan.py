"""The analysis plan's power simulation (issue 36): what each pre-registered test detects
with 80 % power, from the committed (exploratory) runs' spreads.

    PYTHONPATH=. python scripts/power_plan.py [--n-sim 200]

Prints, for the primary hypothesis, the shift detected with 80 % power at one-sided 0.05 for
n = 4 ... 10 seeds per arm; and for every member of the plan's families the shift detected
with 80 % power at its own level, alpha / m (Holm's first step: the level at which it passes
whatever the rest of its family), at its committed n. Reads only ``runs.csv`` of the
committed studies (the exploratory seeds); the measure is the censored last timeout
(``replication.studies.plan.CENSOR_TAIL``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from replication.io import repo_root
from replication.studies import plan, stats


def _arm(arm: tuple[str, str], seeds: tuple[int, ...] | None = None) -> np.ndarray:
    study, variant = arm
    df = pd.read_csv(repo_root() / "data" / "results" / "studies" / study / "runs.csv")
    df = df[df["variant"] == variant]
    if seeds is not None:
        df = df[df["seed"].isin(seeds)]
    v = df["last_timeout_step"].to_numpy(dtype=float)
    budget = df["steps"].to_numpy(dtype=float)
    return np.where(v > (1.0 - plan.CENSOR_TAIL) * budget, budget, v)


def main(argv: list[str] | None = None) -> int:
    """Print the power of every pre-registered test (a bad argument is one line, exit 2)."""
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-sim", type=at_least(1), default=stats.N_SIM)
    args = ap.parse_args(argv)
    p = plan.PRIMARY
    a, b = _arm(p.a, p.exploratory_seeds), _arm(p.b, p.exploratory_seeds)
    print(f"primary: {p.label}; exploratory spreads sd {a.std(ddof=1):.0f} and "
          f"{b.std(ddof=1):.0f} steps")
    for n in range(4, 11):
        s = stats.power_shift(a, b, 2 * p.alpha, n, n, p.power, args.n_sim)
        print(f"  n = {n} vs {n}: 80 % power for a shift of {s.shift:.0f} "
              f"[MC 95 % {s.low:.0f}, {s.high:.0f}] at one-sided {p.alpha:g}")
    for fam in plan.all_families():
        m = len(fam.members)
        print(f"family {fam.name!r} (m = {m}, own level {p.alpha / m:.4f} two-sided)")
        for h in fam.members:
            if isinstance(h, plan.TrendHypothesis):
                print(f"  {h.label}: trend (rank test; no shift model)")
                continue
            a, b = _arm(h.a), _arm(h.b)
            s = stats.power_shift(a, b, p.alpha / m, n_sim=args.n_sim)
            what = ("not powered for any shift at this n" if s.shift == np.inf else
                    f"powered for +-{s.shift:.0f} [MC 95 % {s.low:.0f}, {s.high:.0f}]")
            print(f"  {h.label} (n = {a.size} vs {b.size}): {what}")
    return 0


if __name__ == "__main__":
    import sys

    from replication.__main__ import run_script

    sys.exit(run_script(main))
