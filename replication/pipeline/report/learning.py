"""The learning row F4: how soon each algorithm stops timing out in this profile's own
training runs (the studies' explanation of it is :mod:`replication.pipeline.report.studies`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context, Row, _paper
from replication.pipeline.report.text import (
    _LABELS,
    _k,
)

F4_DYNA_BY = 30_000
"""F4: every Dyna-Q seed must be timeout-free by this many steps."""


F4_DQN_BY = 100_000
"""F4: some DQN seed must not be timeout-free by this many steps (and the budget reach it)."""


F4_MIN_BUDGET = 20_000
"""F4 is not testable below this training budget."""


RANDOM_HARD = 0.5
"""F4's explanation: reaching the end is hard if the random policy times out this often."""


def _timeout_free(tr: pd.DataFrame) -> tuple[list[str], dict[str, np.ndarray]]:
    parts, free = [], {}
    for algo in ("dyna", "dqn"):
        g = tr[tr["algo"] == algo]
        if g.empty:
            continue
        steps = g["timeout_free_step"].to_numpy(dtype=float)
        marks = (g["timeout_line_marks"].astype(bool).to_numpy() if "timeout_line_marks" in g
                 else np.ones(len(g), dtype=bool))
        free[algo] = steps
        txt = ", ".join("n/a" if not mk else "never" if np.isnan(s) else f"{s / 1000:.1f}k"
                        for s, mk in zip(steps, marks, strict=True))
        early = ""
        if "early_timeout_share" in g:
            early = (f", {100 * g['early_timeout_share'].mean():.0f} % of its episodes in "
                     f"the first 20k steps timed out (mean reward "
                     f"{g['early_reward'].mean():.0f})")
        parts.append(f"{algo}: timeout-free from {txt}{early}")
    return parts, free


def _f4_verdict(train_steps: int, free: dict[str, np.ndarray]) -> str:
    dyna_ok = "dyna" in free and bool(np.all(free["dyna"] <= F4_DYNA_BY))
    dqn = free.get("dqn", np.array([]))
    dqn_fails = bool(np.any(np.isnan(dqn) | (dqn > F4_DQN_BY))) if dqn.size else False
    dqn_fast = bool(dqn.size and np.all(dqn <= F4_DYNA_BY))
    if train_steps < F4_MIN_BUDGET:
        return "not testable at this budget"
    if dyna_ok and dqn_fails and train_steps >= F4_DQN_BY:
        return "agree"
    if dyna_ok and dqn_fast:
        return "differ (Dyna-Q as claimed, but DQN learns as fast)"
    return "differ"


def _f4_headline(tr: pd.DataFrame, free: dict[str, np.ndarray]) -> str:
    """``timeout-free from: Dyna-Q 1.1k-2.6k, DQN 2.3k-3.7k steps (range over 3 seeds)``."""
    parts = []
    for algo in ("dyna", "dqn"):
        if algo not in free:
            continue
        g = tr[tr["algo"] == algo]
        marks = (g["timeout_line_marks"].astype(bool).to_numpy() if "timeout_line_marks" in g
                 else np.ones(len(g), dtype=bool))
        steps = free[algo][marks]
        name = _LABELS[algo]
        if not marks.any():
            parts.append(f"{name} n/a")
        elif np.isnan(steps).any():
            parts.append(f"{name} never ({int(np.isnan(steps).sum())} of {len(steps)} seeds)")
        elif len(steps) == 1:
            parts.append(f"{name} {steps[0] / 1000:.1f}k")
        else:
            parts.append(f"{name} {steps.min() / 1000:.1f}k-{steps.max() / 1000:.1f}k")
    n = max((len(v) for v in free.values()), default=0)
    return (f"timeout-free from: {', '.join(parts)} steps "
            + (f"(range over {n} seeds)" if n > 1 else "(one seed)"))


def row_f4(ctx: Context) -> Row:
    """F4: how soon each algorithm stops timing out."""
    p = ctx.profile
    tr = ctx.read("training_summary")
    parts, free = _timeout_free(tr)
    verdict = _f4_verdict(p.train_steps, free)
    if "timeout_line_marks" in tr and not tr["timeout_line_marks"].astype(bool).all():
        verdict = ("not testable: under this reward the -3000 line does not split the "
                   "timed-out episodes from the arrivals (A15)")
    rnd = ctx.method("evaluation_summary", "random")
    why_key = ""
    if rnd and "timed_out_mean" in rnd and verdict.startswith("differ"):
        why_key = "differ_hard" if rnd["timed_out_mean"] >= RANDOM_HARD else "differ_easy"
    if rnd and "timed_out_mean" in rnd:
        parts.append(f"a uniformly random policy times out in "
                     f"{100 * rnd['timed_out_mean']:.0f} % of the {int(rnd['n'])} held-out "
                     f"episodes (mean reward {rnd['reward_mean']:.0f})")
    budget = f"budget {p.train_steps / 1000:.0f}k steps x {len(p.seeds)} seeds"
    from replication.pipeline.verdicts import f4_text

    test = f4_text(tr)  # Dyna-Q against DQN by the studies' test and rule (issue 20)
    if test is not None:
        parts.append("timeout-free step, " + test.body[0])
    from replication.pipeline.report.studies import primary_sentence

    primary = primary_sentence(ctx)  # issue 36: the pre-registered test comes first
    if primary is not None:
        parts.insert(0, primary + "; this profile's own runs")
    return Row(id="F4", paper=_paper("F4"), ours="; ".join(parts) + f" ({budget})",
               verdict=verdict, why_key=why_key, headline=_f4_headline(tr, free),
               rule=f"agree if every Dyna-Q seed is timeout-free by {_k(F4_DYNA_BY)} and some "
                    f"DQN seed is not by {_k(F4_DQN_BY)} (needs a budget >= {_k(F4_DQN_BY)})",
               rests_on="A4, A5, docs/assumptions.md (agents)",
               figure=ctx.figure("learning_curves"))


WHY: dict[str, dict[str, str]] = {
    "F4": {
        "differ": "both agents stop timing out within a few thousand steps; the paper's "
                  "reward constants, network and C, N are unknown (A4, A5)",
        "differ_easy": "both agents stop timing out within a few thousand steps: under our "
                       "time limit and reward constants (A4) even a random policy mostly "
                       "reaches the end, while the paper's agents are penalised for timeouts "
                       "until about 20k steps",
        "differ_hard": "a random policy times out, so reaching the end must be learned, yet "
                       "both agents learn it within the first few thousand updates (learning "
                       "starts at 1k); which of the paper's ingredients would make the "
                       "difference is measured by the ablation studies (row F4 explained)",
        "agree": "the model's virtual experience speeds up learning"},
}
"""The rows' interpretations by row id and key (``why_key``, else by the verdict),
used where a row gives no measured ``why`` (:func:`replication.pipeline.report.render._why`)."""
