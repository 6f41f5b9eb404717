"""The "what it shows" sentences under the notebooks' figures and tables (issue 32): each is
computed from the result tables, from the report's own row where there is one (so that the
notebook and REPORT.md say the same), or from a study's tables.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from replication.pipeline.artifacts import Artifacts, MissingArtifact
from replication.pipeline.report.base import Context, Row
from replication.pipeline.report.behaviour import row_behaviour
from replication.pipeline.report.fuel import row_f5, row_r_fuel_trainstates
from replication.pipeline.report.model import row_t1_density, row_t1_persistence, row_t1_speed
from replication.pipeline.report.road import row_f6, row_n_sweep
from replication.pipeline.report.rows import sample_gate
from replication.pipeline.report.text import clip
from replication.profiles import Profile, get_profile

__all__ = ["what_it_shows", "study_caption", "survival_caption", "CAPTION_ROWS"]

CAPTION_ROWS: dict[str, Callable[[Context], Row | None]] = {
    "F5": row_f5, "F6": row_f6, "B-standing": row_behaviour, "N-sweep": row_n_sweep,
    "T1-density": row_t1_density, "T1-speed": row_t1_speed,
    "T1 vs persistence": row_t1_persistence,
    "R-fuel on training states": row_r_fuel_trainstates,
}
"""The report's rows the notebooks' figures and tables are captioned with, by row id."""


def what_it_shows(profile: Profile | str, *row_ids: str) -> str:
    """``**What it shows.** <headline>: <verdict> (<row id>)`` for each row of ``row_ids``
    (:data:`CAPTION_ROWS`), from the profile's result tables, as REPORT.md writes it.

    Raises:
        KeyError: a row id without a caption.
    """
    p = get_profile(profile)
    ctx = Context(p, Artifacts.of(p.key))
    parts = []
    for rid in row_ids:
        try:
            row = CAPTION_ROWS[rid](ctx)
        except MissingArtifact as exc:  # an earlier notebook has not run: say which table
            parts.append(f"{rid}: not computed ({exc})")
            continue
        if row is None:
            parts.append(f"{rid}: does not apply to this profile")
            continue
        row = sample_gate(ctx, row)
        verdict = clip(row.short or row.verdict, 160)
        parts.append(f"{clip(row.headline or row.ours, 300)}: {verdict} ({rid})")
    return "**What it shows.** " + "; ".join(parts) + "."


def _k(steps: float) -> str:
    return "n/a" if not math.isfinite(steps) else f"{steps / 1000:.1f}k"


def study_caption(folder: Path) -> str:
    """What a study's learning figure shows, from its ``summary.csv`` and ``verdicts.csv``:
    which variant stops timing out first and last (mean last timeout over its seeds), and
    what the family's exact tests decide on it."""
    folder = Path(folder)
    summ = pd.read_csv(folder / "summary.csv")
    summ = summ[summ["seeds_done"] > 0]
    if summ.empty or "last_timeout_step_mean" not in summ:
        return "**What it shows.** no finished run of this study yet."
    s = summ.sort_values("last_timeout_step_mean", kind="stable")
    first, last = s.iloc[0], s.iloc[-1]
    text = (f"**What it shows.** Of {len(s)} variants, the runs time out for the last time "
            f"earliest under {first['variant']} ({_k(first['last_timeout_step_mean'])} real "
            f"steps, mean of {int(first['seeds_done'])} seeds) and latest under "
            f"{last['variant']} ({_k(last['last_timeout_step_mean'])}, "
            f"{int(last['seeds_done'])} seeds)")
    path = folder / "verdicts.csv"
    if path.exists():
        v = pd.read_csv(path)
        v = v[v["metric"] == "last_timeout_step"] if "metric" in v else v.iloc[0:0]
        if len(v):
            counts = v["verdict"].str.replace(r" at n = .*", "", regex=True).value_counts()
            said = ", ".join(f"{n} {w}" for w, n in counts.items())
            text += (f"; the family's exact tests of the last timeout (Holm): {said} "
                     f"(of {len(v)} comparison{'s' if len(v) != 1 else ''})")
    return text + "."


def survival_caption(folder: Path) -> str:
    """What a study's survival figure shows, from its ``survival.csv``: per variant the step
    at which half its runs have stopped timing out (the Kaplan-Meier median), earliest and
    latest, and the variants whose median the budget does not reach."""
    km = pd.read_csv(Path(folder) / "survival.csv")
    if km.empty:
        return "**What it shows.** no finished run of this study yet."
    medians = {}
    for variant, g in km.groupby("variant", sort=False):
        half = g[g["still_timing_out"] <= 0.5]
        medians[variant] = float(half["step"].iloc[0]) if len(half) else math.inf
    reached = {k: v for k, v in medians.items() if math.isfinite(v)}
    if not reached:
        return (f"**What it shows.** in none of the {len(medians)} variants have half the runs "
                f"stopped timing out within the budget.")
    lo, hi = min(reached, key=reached.get), max(reached, key=reached.get)
    text = (f"**What it shows.** Half the runs have stopped timing out by {_k(reached[lo])} real "
            f"steps under {lo}, the earliest of {len(medians)} variants, and by "
            f"{_k(reached[hi])} under {hi}, the latest")
    never = [k for k in medians if k not in reached]
    if never:
        text += f"; under {', '.join(never)} more than half still time out at the budget"
    return text + "."
