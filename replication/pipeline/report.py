"""The replication report: one row per number of the paper, the paper's value against this run.

Each row is one small function in :data:`ROWS` that reads the result tables it needs through
:class:`Context` (a missing table is an error naming it and its notebook) and returns a typed
:class:`Row`; every threshold is a named constant used both by the check and by the rule's
text. :func:`build_report` renders the rows as markdown. The paper's values come from
``data/paper/numbers.json``.
"""

from __future__ import annotations

import dataclasses
import json
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.io import read_paper_numbers, repo_root
from replication.pipeline.artifacts import Artifacts
from replication.pipeline.limit_report import LIMIT_FINDING, LIMIT_ROW_ID, row_limit
from replication.pipeline.style import METHOD_ORDER, METHODS
from replication.pipeline.verdicts import (
    KALMAN_VS_PERSISTENCE,
    MODEL_VS_REPLAY,
    PERSISTENCE_VS_REPLAY,
    STANDING_MIN_DIFF,
)
from replication.profiles import Profile, get_profile

__all__ = ["build_report", "provenance", "Row", "Context", "ROWS", "paper_numbers",
           "report_rows", "summary_lines", "readme_summary", "update_readme", "verdict_class",
           "CLAIMS", "FINDINGS", "VERDICTS", "DECIDING", "clip", "anchor", "refresh_parent",
           "user_overrides", "readable", "COLUMNS"]

# -- the rules' constants: each feeds the check and the rule's text -------------------------
T1_TOLERANCE = 0.5
"""T1 rows agree if ours is within this fraction of the paper's value."""
F3_KALMAN_MAX = 1.5
"""F3: the Kalman-updated error must stay below this, m/s."""
F3_UNTRAINED_MIN = 2.0
"""F3: the untrained error must stay above this, m/s."""
F4_DYNA_BY = 30_000
"""F4: every Dyna-Q seed must be timeout-free by this many steps."""
F4_DQN_BY = 100_000
"""F4: some DQN seed must not be timeout-free by this many steps (and the budget reach it)."""
F4_MIN_BUDGET = 20_000
"""F4 is not testable below this training budget."""
FUEL_TOLERANCE_PP = 5.0
"""R-fuel agrees if within this many percentage points of the paper's reduction."""
F5_SHARE = 0.9
"""F5 agrees if Dyna-Q's rate is below Krauss's at this share of the common steps."""
F5_RUNNING = 0.5
"""F5 compares the steps at which at least this share of the episodes still run."""
RANDOM_HARD = 0.5
"""F4's explanation: reaching the end is hard if the random policy times out this often."""


@cache
def paper_numbers() -> dict[str, dict[str, Any]]:
    """The paper's numbers by id (``data/paper/numbers.json``, part of the repository, read
    through its manifest: :func:`replication.io.read_paper_numbers`)."""
    return read_paper_numbers()


def _paper(qid: str) -> str:
    return paper_numbers()[qid]["paper"]


def _value(qid: str, key: str) -> float:
    return float(paper_numbers()[qid]["values"][key])


@dataclass(frozen=True)
class Row:
    """One row of the report.

    Attributes:
        id: the number's id (``T1-density``, ``R-fuel``, ...).
        paper: the paper's value as the report shows it.
        ours: this run's value, with its spread or interval.
        verdict: ``agree``, ``differ ...``, ``see A3`` ...
        rule: how the verdict follows from the numbers.
        rests_on: the assumptions it depends on.
        figure: the figure's link, if any.
        why_key: which interpretation of :data:`_WHY` applies (default: by the verdict).
        why: a measured interpretation, used instead of :data:`_WHY` when given.
        headline: the table's short "ours": the headline number with its interval (empty:
            ``ours`` clipped at a clause, :func:`clip`).
        short: the findings table's short verdict (empty: ``verdict`` clipped).
    """

    id: str
    paper: str
    ours: str
    verdict: str
    rule: str
    rests_on: str
    figure: str = ""
    why_key: str = ""
    why: str = ""
    headline: str = ""
    short: str = ""


@dataclass
class Context:
    """What a row function reads: the profile and its result tables (each read once).

    Attributes:
        profile: the profile the results come from.
        art: where its tables and figures are.
        tables: tables already read (or given, in tests), by name.
        standing: the studies' standing tables by study, once read (:func:`study_standing`).
        link_base: the folder of the report being written: figure links are relative to it
            (None: the repository's root).
    """

    profile: Profile
    art: Artifacts
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    standing: dict[str, pd.DataFrame] | None = None
    link_base: Path | None = None

    def read(self, name: str, **fmt: str) -> pd.DataFrame:
        """Table ``name`` (raises :class:`MissingArtifact` naming it if it does not exist)."""
        key = name + "".join(f":{v}" for v in fmt.values())
        if key not in self.tables:
            self.tables[key] = self.art.read(name, **fmt)
        return self.tables[key]

    def has(self, name: str) -> bool:
        """Whether table ``name`` exists (or was given)."""
        return name in self.tables or self.art.has(name)

    def method(self, name: str, method: str) -> dict[str, Any] | None:
        """The row of ``method`` in summary table ``name``, as a dict (None if absent)."""
        rows = self.read(name)
        rows = rows[rows["method"] == method]
        return None if rows.empty else rows.iloc[0].to_dict()

    def figure(self, name: str) -> str:
        """The link of figure ``name`` (a key of :data:`FIGURES` or ``study_<study>``),
        relative to :attr:`link_base`."""
        from replication.pipeline.artifacts import FIGURES

        file = FIGURES[name].file if name in FIGURES else f"{name}.png"
        return self.link(self.art.figures / file)

    def link(self, path: Path) -> str:
        """``path`` as a link from the report's folder (POSIX separators)."""
        import os

        base = self.link_base if self.link_base is not None else repo_root()
        return Path(os.path.relpath(Path(path).resolve(), Path(base).resolve())).as_posix()

    @property
    def literal(self) -> bool:
        """Whether the profile runs the literal (``paper``) variant."""
        return dict(self.profile.env).get("variant", self.profile.variant) == "paper"

    @property
    def algos(self) -> tuple[str, ...]:
        """The trained algorithms."""
        return self.profile.algos


def provenance(profile: str, wall_time_s: float | None = None) -> dict[str, str]:
    """Commit, date, profile, machine and wall time of this run."""
    import os

    from replication.agents.numerics import describe
    from replication.provenance import code_commit, now

    return {"commit": code_commit(), "date": now(), "profile": profile,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores reported, "
                       f"Python {platform.python_version()}, {platform.system()}",
            "numerical environment": describe(),
            "wall time of the notebooks": "unknown" if wall_time_s is None
            else f"{wall_time_s / 60:.1f} min (their last runs)"}


def _fmt(mean: float, std: float | None = None, digits: int = 2, unit: str = "") -> str:
    if mean is None or (isinstance(mean, float) and np.isnan(mean)):
        return "n/a"
    s = f"{mean:.{digits}f}"
    if std is not None and np.isfinite(std):
        s += f" ± {std:.{digits}f}"
    return s + (f" {unit}" if unit else "")


def _ci(row: dict[str, Any], key: str) -> str:
    lo, hi = row.get(f"{key}_ci_low", float("nan")), row.get(f"{key}_ci_high", float("nan"))
    return "" if not np.isfinite(lo) else f" [95 % CI {lo:.1f}, {hi:.1f}]"


def _less(pct: float) -> str:
    """``9.3 % less`` for a saving, ``14.5 % more`` for a loss."""
    if pct is None or not np.isfinite(pct):
        return "n/a"
    return f"{pct:.1f} % less" if pct >= 0 else f"{-pct:.1f} % more"


def _k(steps: float) -> str:
    return f"{steps / 1000:.0f}k"


_WHY: dict[str, dict[str, str]] = {
    "T1-density": {
        "differ": "SUMO's cell counts are whole vehicles that cross cell boundaries at times a "
                  "first-order model cannot know, so errors well below 1 veh/cell per cell and "
                  "step are out of reach; the paper's normalisation of 0.12 is not stated "
                  "(docs/validation.md)",
        "agree": "the cell-transmission model tracks the counts as closely as the paper's"},
    "T1-speed": {
        "lower": "ours is lower: the calibrated jam is stationary, so the fitted V and R stay "
                 "valid all episode; the paper's road changes between jam and free flow",
        "higher": "ours is higher: the first-order linear speed-density relation misses the "
                  "stop-and-go waves of the Krauss jam",
        "agree": "the Kalman-fitted linear speed-density relation tracks the cell speeds"},
    "F3": {
        "differ": "the untrained error is around 2 m/s but the paper's peaks above 4 m/s (steps "
                  "100 and 200) come with jam/free-flow transitions our stationary jam lacks",
        "agree": "the Kalman filter adapts V and R to the congested road"},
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
    "R-reward": {
        "agree": "same order as the paper; magnitudes differ with the reward constants (A4)",
        "mean_only": "the means are in the paper's order, but by the median Krauss scores "
                     "higher: the Krauss mean is pulled down by its episodes that time out "
                     "(r_ot, A4), and on the others SUMO's car-following does as well or "
                     "better",
        "differ": "the learned policy is no better than SUMO's car-following on these episodes"},
    "R-fuel": {
        "agree": "the saving matches the paper's; its interval is wide because the held-out "
                 "episodes differ in how long the jam holds the platoon "
                 "(data/results/<profile>/evaluation_episodes.csv)",
        "size": "a real saving, of a different size; fuel is one k per step (A3), so it "
                "follows the episode length, and a few long Krauss episodes weigh on the mean",
        "zero": "the saving is not robust: it varies between seeds (per seed) and over the "
                "held-out episodes as much as its size; more evaluation episodes or seeds "
                "would be needed to tell it from 0",
        "zero_timeout": "the saving is not robust: it varies between seeds (per seed) and "
                        "over the held-out episodes as much as its size, and the Krauss "
                        "episode that times out (a whole time limit of fuel) weighs heavily on the "
                        "means; more evaluation episodes or seeds would be needed to tell it "
                        "from 0",
        "differ": "fuel is one k per step (A3), so it follows the episode length: the saving "
                  "is what a faster, smoother traverse of the jam gives"},
    "F5": {
        "differ": "with one rate per step from the mean speed, the rate moves little; the totals "
                  "differ mostly through the episode length",
        "agree": "the policy keeps the traffic's mean speed where k(v) is lower"},
    "F6": {
        "differ": "our jam is the queue of a demand (3600 veh/h) above the drop's discharge "
                  "(about 3000 veh/h); one platoon cannot dissolve it, whatever it does",
        "agree": "the policy shortens and lightens the jam"},
}


_WHY_LITERAL: dict[str, dict[str, str]] = {
    "T1-speed": {
        "lower": "ours is lower: the literal road never congests (A11), so speeds stay near "
                 "the limit and are easy to predict"},
    "F3": {
        "differ": "the literal road flows freely (A11), so even the untrained parameters "
                  "predict the speeds within about 1 m/s"},
    "R-fuel": {
        "zero": "on the literal road nothing congests (A11): both controllers drive near the "
                "speed limit and there is no fuel to save",
        "zero_timeout": "on the literal road nothing congests (A11): both controllers drive "
                        "near the speed limit and there is no fuel to save"},
    "R-reward": {
        "differ": "on the literal road nothing congests (A11): the learned policy and SUMO's "
                  "car-following drive alike"},
    "F6": {
        "differ": "the literal road never congests (A11): no cell reaches 10 veh/cell under "
                  "either controller"},
}
"""Explanations that replace those of :data:`_WHY` on the literal (``paper``) variant."""


def _why(row: Row, literal: bool = False) -> str:
    if row.why:
        return row.why
    texts = {**_WHY.get(row.id, {}), **(_WHY_LITERAL.get(row.id, {}) if literal else {})}
    if row.verdict.startswith("not "):  # not run, not testable at this budget
        return "this run's budget or tables do not allow the comparison"
    key = row.why_key or ("agree" if row.verdict == "agree" else "differ")
    return texts.get(key, texts.get("differ", ""))


# -- the rows -------------------------------------------------------------------------------

def _t1(ctx: Context, qid: str, quantity: str) -> Row:
    paper = _value(qid, "value")
    unit = paper_numbers()[qid]["values"]["unit"]
    if "dyna" in ctx.algos and ctx.has("table1_policy"):
        t1, src = ctx.read("table1_policy"), "the Dyna-Q policies' evaluation episodes"
    else:
        t1, src = ctx.read("table1_krauss"), "the Krauss-driven platoon"
    r = t1[t1["quantity"] == quantity].iloc[0]
    ours = r["kalman_abs"]
    verdict = "agree" if abs(ours - paper) <= T1_TOLERANCE * paper else "differ"
    return Row(id=qid, paper=_paper(qid),
               ours=f"{ours:.3f} {unit} ({100 * r['kalman_rel_max']:.1f} % of R0/V0; "
                    f"untrained {r['untrained_abs']:.3f}), on {src}",
               verdict=verdict,
               headline=f"{ours:.3f} {unit} (untrained parameters {r['untrained_abs']:.3f})",
               rule=f"agree if within ±{100 * T1_TOLERANCE:.0f} % of the paper's value",
               why_key="" if verdict == "agree" or qid != "T1-speed"
               else ("lower" if ours < paper else "higher"),
               rests_on="A7, M4-M7, docs/validation.md")


def row_t1_density(ctx: Context) -> Row:
    """T1-density: the model's density error (Table 1)."""
    return _t1(ctx, "T1-density", "Density")


def row_t1_speed(ctx: Context) -> Row:
    """T1-speed: the model's speed error (Table 1)."""
    return _t1(ctx, "T1-speed", "Speed")


def row_f3(ctx: Context) -> Row:
    """F3: the speed error over time, Kalman-updated against untrained parameters."""
    name = "errors_policy" if "dyna" in ctx.algos and ctx.has("errors_policy") else "errors_krauss"
    err = ctx.read(name)
    per_step = err.groupby(["params", "step"])["speed_abs"].mean().unstack(0)
    kal_max = float(per_step["kalman"].max())
    unt_min, unt_max = float(per_step["untrained"].min()), float(per_step["untrained"].max())
    ok = kal_max < F3_KALMAN_MAX and unt_min > F3_UNTRAINED_MIN
    return Row(id="F3", paper=_paper("F3"),
               ours=f"Kalman max {kal_max:.2f} m/s; untrained {unt_min:.2f}-{unt_max:.2f} m/s",
               verdict="agree" if ok else "differ",
               rule=f"agree if Kalman max < {F3_KALMAN_MAX:g} and untrained min > "
                    f"{F3_UNTRAINED_MIN:g} m/s",
               rests_on="M5", figure=ctx.figure("speed_error"))


def _src(ctx: Context) -> tuple[str, str]:
    """Which episodes the model rows use: the Dyna-Q policies' if evaluated, else Krauss's."""
    if "dyna" in ctx.algos and ctx.art.has("predictors", src="policy"):
        return "policy", "the Dyna-Q policies' evaluation episodes"
    return "krauss", "the Krauss-driven platoon"


def row_t1_persistence(ctx: Context) -> Row | None:
    """T1 vs persistence: at which horizon, if any, the model beats "nothing changes"."""
    if not ctx.art.has("predictors", src="krauss"):
        return None
    src, label = _src(ctx)
    pr = ctx.read("predictors", src=src)
    kal = pr[pr["predictor"] == "kalman"].sort_values("horizon")
    if kal.empty:
        return None
    first = {q: next((int(h) for h, r in zip(kal["horizon"], kal[f"{q}_vs_persistence"],
                                             strict=True) if r < 1.0), None)
             for q in ("density", "speed")}
    h1 = kal.iloc[0]
    ratios = "; ".join(f"h = {int(h)}: density {d:.2f}, speed {v:.2f}" for h, d, v in
                       zip(kal["horizon"], kal["density_vs_persistence"],
                           kal["speed_vs_persistence"], strict=True))

    def when(q: str) -> str:
        return f"from h = {first[q]}" if first[q] is not None else "at no horizon"

    unt = pr[pr["predictor"] == "untrained"]
    unt_txt = ""
    if len(unt):
        best = unt[["density_vs_persistence", "speed_vs_persistence"]].min()
        unt_txt = (f"; untrained parameters: best ratios density {best.iloc[0]:.2f}, speed "
                   f"{best.iloc[1]:.2f}")
    return Row(id="T1 vs persistence", paper="(not in the paper: Table 1 has no naive "
                                             "predictor)",
               ours=f"one step on {label}: model {h1['density_abs']:.3f} veh/cell and "
                    f"{h1['speed_abs']:.3f} m/s against persistence (s(k+1) = s(k)) "
                    f"{h1['density_abs'] / h1['density_vs_persistence']:.3f} and "
                    f"{h1['speed_abs'] / h1['speed_vs_persistence']:.3f}; Kalman error over "
                    f"persistence's by open-loop horizon: {ratios}{unt_txt}",
               verdict=f"the model beats persistence on density {when('density')}, on speed "
                       f"{when('speed')}",
               headline=f"model error / persistence error one step ahead: density "
                        f"{h1['density_vs_persistence']:.2f}, speed "
                        f"{h1['speed_vs_persistence']:.2f} (below 1: the model is better)",
               rule="the first horizon at which the Kalman-updated model's mean absolute "
                    "error is below persistence's",
               rests_on="M4-M7, docs/validation.md", figure=ctx.figure("multistep_predictors"),
               why="one step ahead the cells barely change, so predicting no change is hard to "
                   "beat; the model's first-order dynamics pay off only over several steps, "
                   "which is what Dyna-Q's one-step planning never uses")


def row_f3_first_step(ctx: Context) -> Row | None:
    """F3's peak: how much of the Kalman curve's maximum is its first, un-updated step."""
    if not ctx.art.has("fig3_summary", src="krauss"):
        return None
    f3 = ctx.read("fig3_summary", src="krauss").set_index(["params", "steps"])
    try:
        allk, rest = f3.loc[("kalman", "all")], f3.loc[("kalman", "from step 2")]
    except KeyError:
        return None
    thr = float(allk["threshold"])
    return Row(id="F3 first step", paper=_paper("F3"),
               ours=f"on the Krauss-driven platoon, the paper's order (predict, then update): "
                    f"Kalman max {allk['speed_max']:.2f} m/s at step "
                    f"{int(allk['speed_max_step'])}, above {thr:g} m/s at "
                    f"{100 * allk['share_above_threshold']:.1f} % of the steps; without the "
                    f"first step: max {rest['speed_max']:.2f} m/s (step "
                    f"{int(rest['speed_max_step'])}), mean {rest['speed_mean']:.2f} m/s",
               verdict=("the only step above the threshold is the first"
                        if allk["speed_max"] >= thr > rest["speed_max"] else
                        "no step is above the threshold" if allk["speed_max"] < thr else
                        "steps after the first are above the threshold too"),
               headline=f"Kalman max {allk['speed_max']:.2f} m/s at step "
                        f"{int(allk['speed_max_step'])}; {rest['speed_max']:.2f} m/s from step 2",
               rule=f"the Kalman curve's maximum with and without step 1, against {thr:g} m/s",
               rests_on="M5", figure=ctx.figure("speed_error_predictors"),
               why="step 1 is predicted with the initial V and R, before the first update")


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
    return Row(id="F4", paper=_paper("F4"), ours="; ".join(parts) + f" ({budget})",
               verdict=verdict, why_key=why_key, headline=_f4_headline(tr, free),
               rule=f"agree if every Dyna-Q seed is timeout-free by {_k(F4_DYNA_BY)} and some "
                    f"DQN seed is not by {_k(F4_DQN_BY)} (needs a budget >= {_k(F4_DQN_BY)})",
               rests_on="A4, A5, docs/assumptions.md (agents)",
               figure=ctx.figure("learning_curves"))


def _study(ctx: Context, name: str) -> pd.DataFrame | None:
    """A training study's ``summary.csv`` (``data/results/studies/<name>/``), if it ran."""
    path = ctx.art.studies / name / "summary.csv"
    if not path.exists():
        return None
    df = pd.read_csv(path)
    return df[df["seeds_done"] > 0].set_index("variant")


STUDY_NEVER = 0.9
"""A variant whose mean last timeout is at or beyond this share of the budget is still timing
out at the end of it."""
STUDY_METRIC = "last_timeout_step"
"""How fast a variant learns in the studies: the real step at which its last timed-out
episode ended (mean over seeds), which does not depend on the size of the timeout penalty."""


def _speed(r: pd.Series) -> str:
    return (f"{r[f'{STUDY_METRIC}_mean'] / 1000:.1f}k [{r[f'{STUDY_METRIC}_ci_low'] / 1000:.1f}, "
            f"{r[f'{STUDY_METRIC}_ci_high'] / 1000:.1f}] ({int(r['seeds_done'])} seeds)")


def row_f4_studies(ctx: Context) -> Row | None:
    """F4 explained: which ingredient makes an agent stop timing out sooner (issues 13, 20).

    Every verdict is :func:`replication.studies.stats.verdict` of an exact permutation test,
    Holm-corrected over the family of comparisons (the studies' ``verdicts.csv``, written by
    :mod:`replication.pipeline.verdicts`); the interval-overlap reading is gone.
    """
    from replication.pipeline import verdicts as vd
    from replication.studies.stats import FASTER, SLOWER, VERDICT_RULE

    found = {n: _study(ctx, n) for n in ("planning_steps", "replay_control", "planning_model",
                                          "reward_density", "peer_dqn")}
    table = vd.read_verdicts(ctx.art.studies, vd.PRIMARY_METRIC)
    text = vd.f4_explained_text(table)
    if text is None:
        return None
    claims = [(str(r["claim"]), r["where"] if isinstance(r["where"], str)
               and r["where"].startswith("N = ") else "", r["verdict"])
              for _, r in table.iterrows()]
    holds = [(c, w) for c, w, v in claims if v == FASTER]
    fails = [(c, w) for c, w, v in claims if v not in (FASTER, SLOWER)]
    budget, steps = "", float("inf")
    specs = sorted(ctx.art.studies.glob("*/study.json"))
    if specs:
        steps = float(json.loads(specs[0].read_text())["budget"])
        budget = f" (studies of {steps / 1000:.0f}k real steps)"
    n_f = sum(v == FASTER for *_, v in claims)
    n_s = sum(v == SLOWER for *_, v in claims)
    return Row(id="F4 explained", paper=_paper("F4"),
               ours="real step of the last timed-out episode, per comparison" + budget + ": "
                    + "; ".join(text.body),
               verdict=text.headline,
               headline=(f"{central}; " if (central := vd.central_text(table)) else "")
               + f"of {len(claims)} comparisons{budget}: {n_f} faster with the "
                 f"ingredient, {n_s} slower, {len(claims) - n_f - n_s} not "
                 f"distinguishable (exact tests, Holm)",
               short=clip(text.headline, 200),
               rule=VERDICT_RULE,
               rests_on="A4, A5, A21, A24, A25, A26, A27, docs/studies.md",
               figure=ctx.figure("study_planning_steps"),
               why=_f4_why(found, bool(holds), steps) + _content_why(holds, fails)
               + _policy_why(ctx, found.get("reward_density")))


POLICY_ARMS = (("reward_density", "dqn default", "DQN"),
               ("reward_density", "dyna default", "Dyna-Q N = 5"))
"""The arms whose greedy learning curves (``policy_curves.csv``) row F4 explained reads."""


def _policy_why(ctx: Any, summary: pd.DataFrame | None) -> str:
    """What the greedy policy itself does during training (issue 20), measured on held-out
    states: its timed-out share at the first evaluation point, the point from which no
    held-out episode times out, and its reward at the end; empty without curves. Where every
    arm's greedy policy is timeout-free before its training episodes' mean last timeout
    (``summary``, the study's), the sentence says what F4's measure counts."""
    parts, earlier = [], []
    for study, variant, label in POLICY_ARMS:
        path = ctx.art.studies / study / "policy_curves.csv"
        if not path.exists():
            continue
        c = pd.read_csv(path)
        c = c[c["variant"] == variant].sort_values("eval")
        if c.empty:
            continue
        first, last = c.iloc[0], c.iloc[-1]
        later_free = c["timeout_share_mean"][::-1].eq(0).cummin()[::-1]
        free_step = c.loc[later_free, "step"].min() if later_free.any() else np.inf
        free = (f"none from {free_step / 1000:.1f}k steps on" if later_free.any()
                else "still timing out at the end")
        train = (summary.loc[variant, f"{STUDY_METRIC}_mean"]
                 if summary is not None and variant in summary.index else np.nan)
        earlier.append(bool(free_step < train))
        n = (f"{int(c['seeds'].min())}" if c["seeds"].min() == c["seeds"].max()
             else f"{int(c['seeds'].min())}-{int(c['seeds'].max())}")
        parts.append(f"{label} ({n} seeds): {100 * first['timeout_share_mean']:.0f} % of the "
                     f"held-out episodes timed out at {first['step'] / 1000:.1f}k steps, {free}; "
                     f"final reward {last['reward_mean']:.0f} [95 % CI "
                     f"{last['reward_ci_low']:.0f}, {last['reward_ci_high']:.0f}]")
    if not parts:
        return ""
    link = ctx.figure("study_reward_density_policy")
    txt = ("; the greedy policy itself, evaluated on held-out states during training "
           f"([figure]({link})): " + "; ".join(parts))
    if all(earlier):
        txt += (". Each greedy policy is timeout-free before its training episodes' last "
                "timeout (mean over seeds): the timed-out training episodes that F4 counts "
                "measure the exploration of epsilon-greedy training more than the policy")
    return txt


def _content_why(holds: list[tuple[str, str]], fails: list[tuple[str, str]]) -> str:
    """The measured reading when planning with persistence beats the replayed updates at
    some N but cannot be told from the Kalman model there; empty otherwise (the claims are
    the verdict tables' ``claim`` column, :mod:`replication.pipeline.verdicts`)."""
    ns = [w for c, w in holds if c == PERSISTENCE_VS_REPLAY
          and (KALMAN_VS_PERSISTENCE, w) in fails and (MODEL_VS_REPLAY, w) in holds]
    if not ns:
        return ""
    return (f"; at {', '.join(ns)} planning with persistence beats the same number of replayed "
            f"updates as the Kalman-updated model does, and the two models cannot be told "
            f"apart: what helps there is planning on model-made transitions, not what the "
            f"macroscopic model knows about traffic")


def _f4_why(found: dict[str, pd.DataFrame | None], holds: bool, budget: float) -> str:
    """Which variants learn to reach the end within the budget, and how soon, measured."""
    rows = [(f"{name} {v}", r) for name, df in found.items() if df is not None
            for v, r in df.iterrows() if np.isfinite(r[f"{STUDY_METRIC}_mean"])]
    if not rows:
        return ""
    never = [(n, r) for n, r in rows if r[f"{STUDY_METRIC}_mean"] >= STUDY_NEVER * budget]
    names = {n for n, _ in never}
    learn = [r[f"{STUDY_METRIC}_mean"] for n, r in rows if n not in names]
    parts = []
    if learn:
        parts.append(f"every {'other ' if never else ''}variant has its last timeout by "
                     f"{max(learn) / 1000:.1f}k real steps (mean over seeds)")
    if never:
        parts.append("still timing out at the end of the budget (timed-out share of the "
                     "episodes in the first 20k steps, then in the last tenth): "
                     + ", ".join(f"{n}{_timeout_shares(r)}" for n, r in never))
    txt = "; ".join(parts)
    peer = found.get("peer_dqn")
    if peer is not None and "sb3 dqn" in peer.index:
        r = peer.loc["sb3 dqn"]
        m = r[f"{STUDY_METRIC}_mean"]
        if np.isfinite(m) and m < STUDY_NEVER * budget:
            txt += (f"; Stable-Baselines3's DQN with the same hyperparameters has its last "
                    f"timeout at {_speed(r)}: a DQN still unstable at 100k is a property of "
                    f"neither implementation on this road")
    gap = _largest_gap(found.get("reward_density"))
    if gap:
        txt += (f"; the largest lead of Dyna-Q over DQN under any reward here: {gap}, against "
                f"the paper's ~20k for Dyna-Q and > 100k for DQN")
    if not holds:
        txt += ("; so the paper's gap between Dyna-Q (~20k) and DQN (> 100k) does not appear "
                "under any of these choices")
    return txt


def _timeout_shares(r: pd.Series) -> str:
    """`` (5 %, then 12 %)``: a variant's timed-out shares early and at the end of training
    (a variant that learns and then relapses has the second above the first); empty if the
    summary lacks them."""
    early, final = r.get("early_timeout_share_mean"), r.get("final_timeout_share_mean")
    if early is None or final is None or not (np.isfinite(early) and np.isfinite(final)):
        return ""
    return f" ({100 * early:.0f} %, then {100 * final:.0f} %)"


def _largest_gap(rd: pd.DataFrame | None) -> str:
    """``2.6k vs 3.7k (default)``: the reward under which DQN's mean last timeout exceeds
    Dyna-Q's the most; empty if it does under none."""
    if rd is None:
        return ""
    best, where = 0.0, ""
    for v in rd.index:
        if not v.startswith("dyna ") or f"dqn {v[5:]}" not in rd.index:
            continue
        a, b = (rd.loc[v, f"{STUDY_METRIC}_mean"], rd.loc[f"dqn {v[5:]}", f"{STUDY_METRIC}_mean"])
        if np.isfinite(a) and np.isfinite(b) and b - a > best:
            best, where = b - a, f"{a / 1000:.1f}k vs {b / 1000:.1f}k ({v[5:]})"
    return where


def _share(r: pd.Series) -> str:
    return (f"{100 * r['standing_share_mean']:.1f} % [{100 * r['standing_share_ci_low']:.1f}, "
            f"{100 * r['standing_share_ci_high']:.1f}]")


def study_standing(ctx: Context) -> dict[str, pd.DataFrame]:
    """Each study's ``standing.csv`` (non-empty ones), by study name, read once per report."""
    if ctx.standing is None:
        folder = ctx.art.studies
        paths = sorted(folder.glob("*/standing.csv")) if folder.exists() else []
        ctx.standing = {p.parent.name: pd.read_csv(p) for p in paths if p.stat().st_size > 1}
    return ctx.standing


def row_standing_studies(ctx: Context) -> Row | None:
    """B-standing in the studies: the share of steps each trained policy of the ablation
    studies stands past the lane drop, by variant, each against its study's reference
    (issue 13 item 6), decided by an exact test with Holm over the standing family (issue 20,
    :func:`replication.pipeline.verdicts.standing_text`)."""
    from replication.pipeline import verdicts as vd
    from replication.studies.stats import LESS_STANDING, MORE_STANDING

    tables = study_standing(ctx)
    parts, top = [], None
    for study, st in tables.items():
        for _, r in st.iterrows():
            parts.append(f"{study} {r['variant']}: {_share(r)}")
            if top is None or r["standing_share_mean"] > top[1]["standing_share_mean"]:
                top = (f"{study} {r['variant']}", r)
    if not parts:
        return None
    table = vd.read_verdicts(ctx.art.studies, vd.STANDING_METRIC)
    text = vd.standing_text(table)
    more = int((table["verdict"] == MORE_STANDING).sum()) if text else 0
    less = int((table["verdict"] == LESS_STANDING).sum()) if text else 0
    tests = ("; the tests: " + "; ".join(text.body)) if text else ""
    return Row(id="B-standing in the studies", paper="(not in the paper)",
               ours="share of the evaluation steps with the platoon below 0.5 m/s past the lane "
                    "drop, held-out states, mean [95 % CI over seeds]: " + "; ".join(parts)
                    + tests,
               verdict=text.headline if text else "no standing verdicts (verdicts.csv missing)",
               rule=f"a variant stands more (less) than its study's reference (its study's "
                    f"first variant of the same algorithm; for replay_control: planning_steps "
                    f"N=0; for peer_dqn: our DQN) if an exact permutation test of the "
                    f"difference of mean shares gives a Holm-corrected p < 0.05 over the "
                    f"standing family and the means differ by at least "
                    f"{100 * STANDING_MIN_DIFF:g} percentage point(s)",
               rests_on="A19, A27, docs/studies.md",
               headline=f"most: {top[0]} {_share(top[1])} of the steps past the drop",
               short=(f"{more} variant(s) stand more, {less} less than their "
                      f"study's reference (exact tests, Holm)"),
               why=_standing_why(ctx, top, tables))


def _standing_why(ctx: Context, top: tuple[str, pd.Series],
                  tables: dict[str, pd.DataFrame]) -> str:
    """The most any study variant stands, the variants whose policies do not always arrive
    on the held-out states, beside the profile's own Dyna-Q policies."""
    txt = f"the most any study variant stands is {_share(top[1])} ({top[0]})"
    short = [f"{study} {r['variant']} {100 * r['arrived_mean']:.0f} %"
             for study, st in tables.items() if "arrived_mean" in st.columns
             for _, r in st.iterrows() if r["arrived_mean"] < 1.0]
    if short:
        txt += ("; held-out episodes that arrive, where not all do (a policy that times out "
                "instead of standing): " + ", ".join(short))
    dy = ctx.method("evaluation_summary", "dyna") if ctx.has("evaluation_summary") else None
    if _finite(dy, "stand_two_mean") and _finite(dy, "steps_mean") and dy["steps_mean"] > 0:
        txt += (f"; this profile's Dyna-Q policies ({ctx.profile.train_steps / 1000:.0f}k "
                f"steps) stand past the drop {dy['stand_two_mean']:.1f} of "
                f"{dy['steps_mean']:.0f} steps per episode "
                f"({100 * dy['stand_two_mean'] / dy['steps_mean']:.1f} %, B-standing)")
    return txt


def _headline(ctx: Context) -> tuple[dict | None, dict | None, dict | None]:
    return tuple(ctx.method("evaluation_summary", m) for m in ("krauss", "dyna", "dqn"))


def row_r_reward(ctx: Context) -> Row | None:
    """R-reward: Dyna-Q's episode reward against Krauss's."""
    kr, dy, dq = _headline(ctx)
    if not (kr and dy):
        return None
    better = dy["reward_mean"] > kr["reward_mean"]
    mean_only = better and dy.get("reward_median", 0.0) < kr.get("reward_median", 0.0)
    dqn_txt = (f"; DQN {_fmt(dq['reward_mean'], dq['reward_std'])}" if dq else "")
    return Row(id="R-reward", paper=_paper("R-reward"),
               ours=f"Dyna-Q {_fmt(dy['reward_mean'], dy['reward_std'])} vs Krauss "
                    f"{_fmt(kr['reward_mean'], kr['reward_std'])}{dqn_txt} "
                    f"(mean ± std over {int(dy['n'])} policy-episodes and "
                    f"{int(kr['n'])} Krauss episodes; medians "
                    f"{_fmt(dy.get('reward_median', float('nan')))} vs "
                    f"{_fmt(kr.get('reward_median', float('nan')))})",
               verdict=("differ" if not better else
                        "agree by the mean, not by the median" if mean_only else "agree"),
               why_key="mean_only" if mean_only else "",
               headline=f"Dyna-Q {dy['reward_mean']:.0f} vs Krauss {kr['reward_mean']:.0f} "
                        f"(means; medians {dy.get('reward_median', float('nan')):.0f} vs "
                        f"{kr.get('reward_median', float('nan')):.0f})",
               rule="agree if Dyna-Q's mean reward is above Krauss's (the constants "
                    "of the reward are not the paper's, so magnitudes differ)",
               rests_on="A3, A4")


def _seed_details(ep: pd.DataFrame, method: str = "dyna") -> str:
    """Per-seed reduction of the mean fuel and the baseline's timeouts, from the episodes."""
    if "fuel_baseline" not in ep:
        return ""
    g = ep[ep["method"] == method]
    if g.empty:
        return ""
    per = g.groupby("seed").apply(
        lambda d: 100 * (1 - d["fuel"].mean() / d["fuel_baseline"].mean()), include_groups=False)
    txt = "; per seed " + ", ".join(f"{v:.1f}" for v in per) + " %"
    kr = ep[ep["method"] == "krauss"]
    if not kr.empty and "timed_out" in kr:
        txt += (f"; Krauss timed out in {int(kr['timed_out'].astype(bool).sum())} of "
                f"{len(kr)} episodes")
    return txt


def _fuel_verdict(red: float, lo: float, hi: float, paper: float, krauss_timeouts: float
                  ) -> tuple[str, str]:
    significant = bool(np.isfinite(lo) and lo > 0.0)
    if abs(red - paper) <= FUEL_TOLERANCE_PP and significant:
        return "agree", "agree"
    if significant and lo <= paper <= hi:
        return "differ in size (the paper's value is inside our 95 % interval)", "size"
    if not significant and np.isfinite(lo):
        return ("differ (no reduction distinguishable from 0)",
                "zero_timeout" if krauss_timeouts > 0 else "zero")
    return "differ", "differ"


def row_r_fuel(ctx: Context) -> Row | None:
    """R-fuel: Dyna-Q's fuel against Krauss's, the paper's 1 - 395.60 / 440.12 (A16)."""
    kr, dy, dq = _headline(ctx)
    if not (kr and dy):
        return None
    paper = _value("R-fuel", "reduction_pct")
    red = dy.get("fuel_reduction_of_means_pct", float("nan"))
    lo = dy.get("fuel_reduction_of_means_pct_ci_low", float("nan"))
    hi = dy.get("fuel_reduction_of_means_pct_ci_high", float("nan"))
    median = _fmt(dy.get("fuel_reduction_pct_median", float("nan")), None, 1)
    txt = (f"Dyna-Q {_fmt(dy['fuel_mean'], dy['fuel_std'], 1)} L vs Krauss "
           f"{_fmt(kr['fuel_mean'], kr['fuel_std'], 1)} L: {_less(red)}"
           f"{_ci(dy, 'fuel_reduction_of_means_pct')}"
           f"{_seed_details(ctx.read('evaluation_episodes'))}; mean of the per-episode "
           f"reductions {_fmt(dy['fuel_reduction_pct_mean'], dy['fuel_reduction_pct_std'], 1)} %"
           f"{_ci(dy, 'fuel_reduction_pct')}, median {median} %")
    if dq:
        txt += (f"; DQN {_less(dq.get('fuel_reduction_of_means_pct', float('nan')))}"
                f"{_ci(dq, 'fuel_reduction_of_means_pct')}")
    verdict, key = _fuel_verdict(red, lo, hi, paper, kr.get("timed_out_mean", 0.0))
    refs = [(m, r) for m, r in _methods(ctx) if m in ("max_accel", "speed_hold")
            and _finite(r, "fuel_reduction_of_means_pct")]
    why = ""
    if refs and np.isfinite(lo):
        inside = "inside" if lo <= paper <= hi else "outside"
        why = (f"over {int(kr['n'])} paired states the paper's {paper:.2f} % is {inside} our "
               f"interval; controllers that need no learning save "
               + ", ".join(f"{r['fuel_reduction_of_means_pct']:.1f} % ({_LABELS[m]})"
                           for m, r in refs)
               + f", because the measure rewards leaving the road sooner than a Krauss platoon "
                 f"that times out in {100 * kr.get('timed_out_mean', 0.0):.0f} % of the states "
                 f"(R-fuel decomposed, R-fuel vs references)")
    return Row(id="R-fuel", paper=_paper("R-fuel"), ours=txt, verdict=verdict, why_key=key,
               why=why, figure=ctx.figure("forest"),
               headline=f"Dyna-Q {_less(red)}{_ci(dy, 'fuel_reduction_of_means_pct')} "
                        f"({dy['fuel_mean']:.1f} L vs {kr['fuel_mean']:.1f} L)",
               rule=f"reduction of the mean fuel (the paper's arithmetic, A16); agree if within "
                    f"±{FUEL_TOLERANCE_PP:g} percentage points of {paper:.2f} % and its 95 % "
                    f"paired bootstrap interval excludes 0",
               rests_on="A3 (fuel total), A11 (calibration), A16 (definition)")


def row_r_fuel_convention(ctx: Context) -> Row | None:
    """R-fuel by convention: the same episodes with the fuel summed under each fuel_mode."""
    kr, dy, _ = _headline(ctx)
    if not (kr and dy):
        return None
    summ = ctx.read("evaluation_summary")
    modes = [c[len("reduction_pct_"):-len("_mean")] for c in summ.columns
             if c.startswith("reduction_pct_") and c.endswith("_mean")]
    if not modes:
        return None
    paper = _value("R-fuel", "reduction_pct")
    return Row(id="R-fuel by convention", paper=f"{paper:.2f} % (convention unstated)",
               ours="; ".join(
                   f"{m}: " + _fmt(100 * (1 - dy[f"fuel_{m}_mean"] / kr[f"fuel_{m}_mean"]),
                                   None, 1)
                   + " % (per-episode mean " + _fmt(dy[f"reduction_pct_{m}_mean"],
                                                     dy[f"reduction_pct_{m}_std"], 1)
                   + " %)" for m in modes if f"fuel_{m}_mean" in dy),
               verdict="see A3", short="depends on the convention (A3)",
               rule="the same episodes, fuel summed under each fuel_mode; "
                                      "reduction of the mean fuel (A16)",
               rests_on="A3")


def row_r_fuel_trainstates(ctx: Context) -> Row | None:
    """R-fuel on training states: the same policies on the states they trained on (A13)."""
    kr_t = ctx.method("evaluation_summary_trainstates", "krauss")
    dy_t = ctx.method("evaluation_summary_trainstates", "dyna")
    if not (kr_t and dy_t):
        return None
    paper = _value("R-fuel", "reduction_pct")
    return Row(id="R-fuel on training states", paper=f"{paper:.2f} % (states unstated)",
               ours="Dyna-Q's reduction of the mean fuel against Krauss "
                    + _fmt(dy_t.get("fuel_reduction_of_means_pct", float("nan")), None, 1)
                    + " %" + _ci(dy_t, "fuel_reduction_of_means_pct")
                    + " (negative: more fuel; mean of the per-episode reductions "
                    + _fmt(dy_t["fuel_reduction_pct_mean"], dy_t["fuel_reduction_pct_std"], 1)
                    + f" %); reward {_fmt(dy_t['reward_mean'])} vs "
                      f"{_fmt(kr_t['reward_mean'])}",
               verdict="see A13", short="see A13",
               headline="Dyna-Q " + _change(dy_t, "fuel_reduction_of_means_pct"),
               rule="the same policies on the warm-up states they trained on",
               rests_on="A13")


def row_f5(ctx: Context) -> Row | None:
    """F5: Dyna-Q's fuel rate below Krauss's over the episode."""
    fr = ctx.read("fuel_rate")
    if not {"krauss", "dyna"} <= set(fr["method"]):
        return None

    def running(method: str) -> pd.Series:  # steps where enough of the episodes still run
        g = fr[fr["method"] == method].set_index("step")
        return g.loc[g["count"] >= F5_RUNNING * g["count"].max(), "mean"]

    a, b = running("krauss"), running("dyna")
    common = a.index.intersection(b.index)
    share = float((b[common] < a[common]).mean()) if len(common) else float("nan")
    half = "half" if F5_RUNNING == 0.5 else f"{100 * F5_RUNNING:.0f} %"
    extra = ""
    dy, kr = ctx.method("evaluation_summary", "dyna"), ctx.method("evaluation_summary", "krauss")
    if _finite(dy, "fuel_rate_mean_diff"):
        extra = (f"; the mean k(v) rate of an episode, over all {int(dy['n'])} policy-episodes: "
                 f"Dyna-Q {dy['fuel_rate_mean_mean']:.4f} vs Krauss "
                 f"{kr['fuel_rate_mean_mean']:.4f} L/s, paired difference "
                 f"{dy['fuel_rate_mean_diff']:+.4f} [95 % CI "
                 f"{dy['fuel_rate_mean_diff_ci_low']:+.4f}, "
                 f"{dy['fuel_rate_mean_diff_ci_high']:+.4f}]")
    why = ""
    if _finite(dy, "fuel_rate_mean_diff"):
        why = (f"k(v) lies between 0.99 and 1.49 L/s, so the rate moves little: Dyna-Q's mean "
               f"rate differs from Krauss's by "
               f"{100 * dy['fuel_rate_mean_diff'] / kr['fuel_rate_mean_mean']:+.1f} %, and the "
               f"totals differ through the episode's length (R-fuel decomposed)")
    return Row(id="F5", paper=_paper("F5"), why=why,
               ours=f"below at {100 * share:.0f} % of the steps at which at least {half} "
                    f"of the episodes of both still run{extra}",
               verdict="agree" if share >= F5_SHARE else "differ",
               headline=f"Dyna-Q's rate below Krauss's at {100 * share:.0f} % of the steps"
                        + (f"; mean rate {dy['fuel_rate_mean_diff']:+.4f} L/s [95 % CI "
                           f"{dy['fuel_rate_mean_diff_ci_low']:+.4f}, "
                           f"{dy['fuel_rate_mean_diff_ci_high']:+.4f}]"
                           if _finite(dy, "fuel_rate_mean_diff") else ""),
               rule=f"agree if below at >= {100 * F5_SHARE:.0f} % of the common steps",
               rests_on="A3", figure=ctx.figure("fuel_rate"))


def row_f6(ctx: Context) -> Row:
    """F6: how long and how dense the congestion is under Krauss and Dyna-Q."""
    ep = ctx.read("evaluation_episodes")

    def cong(method: str) -> str:
        g = ep[ep["method"] == method]
        if g.empty:
            return "n/a"
        cells = g["congested_cells"].dropna()
        return (f"{method}: some cell > 10 veh/cell {100 * g['share_congested'].mean():.0f} "
                f"% of the time, peak {g['peak_density'].mean():.1f} veh/cell, "
                f"cells {cells.mode().iloc[0] if len(cells) else '-'}")

    k, d = ep[ep["method"] == "krauss"], ep[ep["method"] == "dyna"]
    ok = (not k.empty and not d.empty
          and d["share_congested"].mean() < k["share_congested"].mean()
          and d["peak_density"].mean() <= k["peak_density"].mean())
    ours, rule = cong("krauss") + "; " + cong("dyna"), ("agree if Dyna-Q's congestion is "
                                                         "shorter and its peak not higher")
    dy = ctx.method("evaluation_summary", "dyna")
    if _finite(dy, "share_congested_diff") and _finite(dy, "peak_density_diff"):
        ours += (f"; paired differences Dyna-Q - Krauss over {int(dy['n'])} policy-episodes: "
                 f"congested share {100 * dy['share_congested_diff']:+.1f} pp [95 % CI "
                 f"{100 * dy['share_congested_diff_ci_low']:+.1f}, "
                 f"{100 * dy['share_congested_diff_ci_high']:+.1f}], peak "
                 f"{dy['peak_density_diff']:+.2f} [{dy['peak_density_diff_ci_low']:+.2f}, "
                 f"{dy['peak_density_diff_ci_high']:+.2f}] veh/cell")
        ok = bool(dy["share_congested_diff_ci_high"] < 0 and dy["peak_density_diff"] <= 0)
        rule = ("agree if the 95 % paired interval of Dyna-Q's congested share minus Krauss's "
                "is below 0 and its peak is not higher on average")
    nop = ctx.method("evaluation_summary", "no_platoon")
    why = ""
    if _finite(nop, "tts_vehh_reduction_pct") and _finite(dy, "window_share_congested_mean"):
        why = (f"our jam is the queue of a demand above the drop's discharge: even without a "
               f"platoon some cell is above 10 veh/cell "
               f"{100 * nop['window_share_congested_mean']:.0f} % of the window, and removing "
               f"the platoon lowers the road's total time spent by only "
               f"{nop['tts_vehh_reduction_pct']:.1f} % (N-TTS); one platoon cannot dissolve it")
    headline = (f"congested share Krauss {100 * k['share_congested'].mean():.0f} %, Dyna-Q "
                f"{100 * d['share_congested'].mean():.0f} %" if len(k) and len(d) else "n/a")
    if _finite(dy, "share_congested_diff"):
        headline += (f"; Dyna-Q - Krauss {100 * dy['share_congested_diff']:+.1f} pp [95 % CI "
                     f"{100 * dy['share_congested_diff_ci_low']:+.1f}, "
                     f"{100 * dy['share_congested_diff_ci_high']:+.1f}]")
    return Row(id="F6", paper=_paper("F6"), ours=ours, why=why, headline=headline,
               verdict="agree" if ok else "differ", rule=rule,
               rests_on="A2, A11", figure=ctx.figure("density"))


_LABELS = {k: v.name for k, v in METHODS.items()}
"""The controllers' display names, as every figure names them (pipeline/style.py)."""
_ORDER = METHOD_ORDER


def _methods(ctx: Context) -> list[tuple[str, dict[str, Any]]]:
    """(method, summary row) of every method but Krauss, in the report's order."""
    out = []
    for m in _ORDER:
        r = ctx.method("evaluation_summary", m)
        if r is not None:
            out.append((m, r))
    return out


def _finite(r: dict[str, Any] | None, key: str) -> bool:
    return bool(r) and key in r and r[key] is not None and np.isfinite(r[key])


def _change(r: dict[str, Any], key: str) -> str:
    """``2.1 % less [95 % CI 0.3, 3.9]`` or ``1.7 % more [95 % CI 0.6, 2.7]`` of a reduction
    column (the interval is of the saving, or of the increase)."""
    pct, lo, hi = r[key], r.get(f"{key}_ci_low"), r.get(f"{key}_ci_high")
    if pct >= 0 or lo is None or not np.isfinite(lo):
        return _less(pct) + _ci(r, key)
    return f"{-pct:.1f} % more [95 % CI {-hi:.1f}, {-lo:.1f}]"


def _sign_verdict(r: dict[str, Any] | None, key: str, worse: str) -> tuple[str, str]:
    """Agree if the reduction's interval is above 0; say which way it differs otherwise."""
    if not _finite(r, key):
        return "not run", ""
    lo, hi = r[f"{key}_ci_low"], r[f"{key}_ci_high"]
    if lo > 0:
        return "agree", ""
    if hi < 0:
        return f"differ ({worse})", "worse"
    return "differ (no change distinguishable from 0)", "zero"


def _window_text(ctx: Context) -> str:
    ev = ctx.profile.evaluation
    return (f"over the {ev.window:g} s window from the platoon's entry, "
            f"{ctx.profile.eval_states} paired held-out states")


def _standing(ctx: Context) -> str:
    parts = []
    for m in ("dyna", "dqn", "krauss", "speed_hold", "max_accel"):
        r = ctx.method("evaluation_summary", m)
        if _finite(r, "stand_two_mean"):
            parts.append(f"{_LABELS[m]} {r['stand_two_mean']:.1f}")
    return ", ".join(parts)


def _per_method(ctx: Context, key: str) -> list[str]:
    """``Dyna-Q 4.7 % more [...]`` for every method with a finite ``key``, in order."""
    return [f"{_LABELS[m]} {_change(r, key)}" for m, r in _methods(ctx) if _finite(r, key)]


def _window_row(ctx: Context, method: str, measure: str, window: float | None = None
                ) -> dict[str, Any] | None:
    """``network_windows.csv``'s row of ``method`` and ``measure`` (at ``window``; default
    the evaluation's), as a dict with the change under ``change`` (None if absent)."""
    if not ctx.has("network_windows"):
        return None
    t = ctx.read("network_windows")
    w = ctx.profile.evaluation.window if window is None else window
    rows = t[(t["method"] == method) & (t["measure"] == measure) & np.isclose(t["window"], w)]
    if rows.empty:
        return None
    r = rows.iloc[0]
    return {"mean": r["mean"], "krauss_mean": r["krauss_mean"], "change": r["change"],
            "change_ci_low": r["ci_low"], "change_ci_high": r["ci_high"],
            "unfinished_mean": r["unfinished_mean"]}


_WINDOW_METHODS = (*_ORDER, "stand_entry")
"""The methods of the window and trip-set rows (the stand-at-the-entry rule too)."""


def _per_method_windows(ctx: Context, measure: str, window: float | None = None) -> list[str]:
    """``Dyna-Q 1.2 % more [...]`` for every method of ``network_windows.csv``."""
    out = []
    for m in _WINDOW_METHODS:
        r = _window_row(ctx, m, measure, window)
        if _finite(r, "change"):
            out.append(f"{_LABELS.get(m, m)} {_change(r, 'change')}")
    return out


def _trip_set_text(ctx: Context, measure: str, what: str, unit: str) -> str:
    """``; the fixed trip set's <what>: Krauss 37.2 veh h; Dyna-Q 6.1 % more [...]; ...`` for
    a measure of ``network_windows.csv``; empty without it."""
    trips = _per_method_windows(ctx, measure)
    kr = _window_row(ctx, "krauss", measure)
    if not trips or kr is None:
        return ""
    return f"; the fixed trip set's {what}: Krauss {kr['mean']:.1f} {unit}; " + "; ".join(trips)


def _window_sensitivity(ctx: Context) -> str:
    """How the road's time spent against Krauss moves with the window (issue 21)."""
    ev = ctx.profile.evaluation
    if not ev.long_windows or _window_row(ctx, "dyna", "tts_vehh") is None:
        return ""
    parts = []
    for m in ("dyna", "dqn", "no_platoon", "stand_entry"):
        cells = []
        for w in sorted({ev.window, *ev.long_windows}):
            r = _window_row(ctx, m, "tts_vehh", w)
            if _finite(r, "change"):
                cells.append(f"{w:g} s {_change(r, 'change')}")
        if cells:
            parts.append(f"{_LABELS.get(m, m)}: " + ", ".join(cells))
    trip = _window_row(ctx, "dyna", "trip_tts_vehh")
    tail = (f"; over the fixed trip set (every vehicle loaded in the {ev.window:g} s window, "
            f"followed until it leaves the road, its wait to enter included) Dyna-Q "
            f"{_change(trip, 'change')}" if _finite(trip, "change") else "")
    return ("the window's length (the road's time spent against Krauss, from one rollout per "
            "controller and state whose first " f"{ev.window:g} s are the window): "
            + "; ".join(parts) + tail)


def row_n_tts(ctx: Context) -> Row | None:
    """N-TTS: the road's total time spent over the window, every controller against Krauss."""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "tts_vehh_reduction_pct"):
        return None
    kr = ctx.method("evaluation_summary", "krauss")
    verdict, _ = _sign_verdict(dy, "tts_vehh_reduction_pct",
                               "the road spends more time under Dyna-Q than under Krauss")
    parts = _per_method(ctx, "tts_vehh_reduction_pct")
    nop = ctx.method("evaluation_summary", "no_platoon")
    why = []
    if _finite(nop, "tts_vehh_reduction_pct"):
        why.append(f"the road is jammed whatever the platoon does (a mean of "
                   f"{kr['pending_mean_mean']:.0f} vehicles wait to enter under Krauss): even "
                   f"removing the platoon changes its time by only "
                   f"{_change(nop, 'tts_vehh_reduction_pct')}")
    if _standing(ctx):
        why.append(f"platoon steps standing past the lane drop per episode (one of the two "
                   f"remaining lanes blocked): {_standing(ctx)}")
    if sensitivity := _window_sensitivity(ctx):
        why.append(sensitivity)
    trip_text = _trip_set_text(ctx, "trip_tts_vehh", "time spent (every vehicle loaded in the "
                               "window, from its desired departure until it leaves the road)",
                               "veh h")
    return Row(id="N-TTS", paper=_paper("N-road") + " (congestion)",
               ours=f"total time spent by all human-driven vehicles (those waiting to enter "
                    f"included) {_window_text(ctx)}: Krauss {kr['tts_vehh_mean']:.1f} veh h; "
                    + "; ".join(parts) + trip_text,
               verdict=verdict,
               rule="reduction of the mean total time spent against Krauss; agree if Dyna-Q's "
                    "95 % paired bootstrap interval is above 0",
               rests_on="A17, A18, A19", figure=ctx.figure("forest"), why="; ".join(why),
               headline=f"Dyna-Q {_change(dy, 'tts_vehh_reduction_pct')} than Krauss's "
                        f"{kr['tts_vehh_mean']:.1f} veh h"
                        + (f"; no platoon at all {_change(nop, 'tts_vehh_reduction_pct')}"
                           if _finite(nop, "tts_vehh_reduction_pct") else ""))


def row_n_fuel(ctx: Context) -> Row | None:
    """N-fuel: SUMO's fuel of every vehicle over the window, against Krauss; with issue 21's
    tables, the verdict is on the fuel that cannot be gamed (the insertion backlog charged at
    SUMO's idling rate), beside the old number and the fixed trip set's fuel."""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "fuel_all_L_reduction_pct"):
        return None
    kr = ctx.method("evaluation_summary", "krauss")
    corrected = _finite(dy, "fuel_all_backlog_L_reduction_pct")
    key = "fuel_all_backlog_L_reduction_pct" if corrected else "fuel_all_L_reduction_pct"
    verdict, _ = _sign_verdict(dy, key, "the road burns more fuel under Dyna-Q than under Krauss")
    parts = _per_method(ctx, "fuel_all_L_reduction_pct")
    kv = _per_method(ctx, "kv_window_L_reduction_pct")
    ours = (f"fuel of all vehicles from SUMO's emission model {_window_text(ctx)}: "
            f"Krauss {kr['fuel_all_L_mean']:.1f} L; " + "; ".join(parts))
    rule = ("reduction of the mean fuel of all vehicles against Krauss; agree if Dyna-Q's "
            "95 % paired bootstrap interval is above 0")
    headline = (f"Dyna-Q {_change(dy, 'fuel_all_L_reduction_pct')} than Krauss's "
                f"{kr['fuel_all_L_mean']:.1f} L")
    if corrected:
        ours += (f"; with the vehicles waiting to enter charged SUMO's idling rate (issue 21, "
                 f"the measure of the verdict): Krauss {kr['fuel_all_backlog_L_mean']:.1f} L; "
                 + "; ".join(_per_method(ctx, "fuel_all_backlog_L_reduction_pct")))
        rule = ("reduction of the mean fuel of all vehicles, those waiting to enter charged "
                "SUMO's idling rate, against Krauss; agree if Dyna-Q's 95 % paired bootstrap "
                "interval is above 0 (the fuel without the backlog is shown beside it)")
        headline = (f"Dyna-Q {_change(dy, 'fuel_all_backlog_L_reduction_pct')} than "
                    f"Krauss's {kr['fuel_all_backlog_L_mean']:.1f} L (backlog charged; "
                    f"without: {_change(dy, 'fuel_all_L_reduction_pct')})")
    ours += _trip_set_text(ctx, "trip_fuel_all_L", "fuel (every vehicle loaded in the window, "
                           "followed until it leaves the road, its wait at the idling rate, "
                           "and the platoon's)", "L")
    ours += "; the paper's k(v) summed over the same window: " + "; ".join(kv)
    return Row(id="N-fuel", paper=_paper("N-road") + " (fuel)", ours=ours, verdict=verdict,
               rule=rule, rests_on="A17 (emission class), A18"
               + (", A-21a-c (idling rate, trip set)" if corrected else ""),
               figure=ctx.figure("forest"), headline=headline, why=_n_fuel_why(ctx, kr))


def _n_fuel_why(ctx: Context, kr: dict[str, Any]) -> str:
    """What the fuel rows' numbers say about where the road's fuel goes, measured."""
    dy = ctx.method("evaluation_summary", "dyna")
    txt = (f"the platoon's own fuel is {kr['fuel_platoon_L_mean']:.2f} L of "
           f"{kr['fuel_all_L_mean']:.1f} L under Krauss, so the differences are the human "
           f"drivers'")
    if _finite(dy, "tts_vehh_reduction_pct"):
        txt += (f"; they go with the road's time spent: Dyna-Q "
                f"{_change(dy, 'tts_vehh_reduction_pct')} time and "
                f"{_change(dy, 'fuel_all_L_reduction_pct')} fuel (N-TTS)")
    txt += _stand_entry_text(ctx)
    return txt


def _stand_entry_text(ctx: Context) -> str:
    """What the stand-at-the-entry rule scores under each fuel (issue 21's loophole)."""
    old = _window_row(ctx, "stand_entry", "fuel_all_L")
    new = _window_row(ctx, "stand_entry", "fuel_all_backlog_L")
    trip = _window_row(ctx, "stand_entry", "trip_fuel_all_L")
    if not (_finite(old, "change") and _finite(new, "change") and _finite(trip, "change")):
        return ""
    return (f"; SUMO burns no fuel for a vehicle waiting to enter, so a platoon that stands "
            f"just past the entry until the time limit moves vehicles off the road and scores "
            f"{_change(old, 'change')} fuel without the backlog, but "
            f"{_change(new, 'change')} with it and {_change(trip, 'change')} over the fixed "
            f"trip set")


def row_n_discharge(ctx: Context) -> Row | None:
    """N-discharge: vehicles discharged past the lane drop over the window."""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "discharged_diff"):
        return None
    kr = ctx.method("evaluation_summary", "krauss")

    def diff(r: dict[str, Any]) -> str:
        return (f"{r['discharged_diff']:+.1f} [95 % CI {r['discharged_diff_ci_low']:+.1f}, "
                f"{r['discharged_diff_ci_high']:+.1f}]")

    parts = [f"{_LABELS[m]} {diff(r)}" for m, r in _methods(ctx) if _finite(r, "discharged_diff")]
    lo, hi = dy["discharged_diff_ci_low"], dy["discharged_diff_ci_high"]
    verdict = ("agree" if lo > 0 else "differ (fewer vehicles discharged)" if hi < 0
               else "differ (no change distinguishable from 0)")
    return Row(id="N-discharge", paper=_paper("N-road") + " (throughput)",
               ours=f"vehicles past the lane drop {_window_text(ctx)}: Krauss "
                    f"{kr['discharged_mean']:.1f}; difference from Krauss: " + "; ".join(parts),
               verdict=verdict,
               rule="mean paired difference from Krauss; agree if Dyna-Q's 95 % interval is "
                    "above 0 (more vehicles through the bottleneck)",
               rests_on="A18", figure=ctx.figure("forest"),
               headline=f"Dyna-Q {diff(dy)} vehicles against Krauss's "
                        f"{kr['discharged_mean']:.1f}",
               why=(f"platoon steps standing past the lane drop per episode: {_standing(ctx)}"
                    if _standing(ctx) else ""))


def row_n_sweep(ctx: Context) -> Row | None:
    """N-sweep: at which demand, if any, a controller lowers the road's total time spent."""
    if not ctx.has("network_sweep"):
        return None
    sw_all = ctx.read("network_sweep")
    kr_n = sw_all.loc[sw_all["method"] == "krauss", "n"]
    sw = sw_all[sw_all["method"] != "krauss"]
    key = "tts_vehh_reduction_pct"
    parts, wins = [], []
    for q, g in sw.groupby("inflow"):
        best = g.loc[g[key].idxmax()]
        parts.append(f"{q:.0f} veh/h: best {_LABELS.get(best['method'], best['method'])} "
                     f"{_change(best.to_dict(), key)}")
        wins += [f"{_LABELS.get(m, m)} at {q:.0f} veh/h"
                 for m, lo in zip(g["method"], g[f"{key}_ci_low"], strict=True) if lo > 0]
    dyna_wins = [w for w in wins if w.startswith("Dyna-Q")]
    only_removal = bool(wins) and all(w.startswith(_LABELS["no_platoon"]) for w in wins)
    verdict = ("agree" if dyna_wins else
               "differ (no controller lowers it anywhere)" if not wins else
               "differ (only removing the platoon lowers it)" if only_removal else
               "differ (only controllers that need no learning lower it)")
    n = int(kr_n.iloc[0]) if len(kr_n) else 0
    dy_sw = sw[sw["method"] == "dyna"]
    best_dy = (f"Dyna-Q at best {_change(dy_sw.loc[dy_sw[key].idxmax()].to_dict(), key)} "
               f"({dy_sw.loc[dy_sw[key].idxmax(), 'inflow']:.0f} veh/h); "
               if len(dy_sw) else "")
    headline = (best_dy + f"{len(wins)} of {len(sw)} controller-demand pairs lower the time "
                f"({sw['inflow'].nunique()} demands, {n} states each)")
    return Row(id="N-sweep", headline=headline, paper=_paper("N-road") + " (at any demand)",
               ours=f"total time spent against Krauss, {n} states per demand: "
                    + "; ".join(parts) + ("; intervals above 0: " + ", ".join(wins) if wins
                                          else "; no interval above 0"),
               verdict=verdict,
               rule="agree if Dyna-Q's 95 % paired interval of the reduction is above 0 at some "
                    "demand",
               rests_on="A18, A19", figure=ctx.figure("network_sweep"), why=_sweep_why(ctx, sw))


def _sweep_why(ctx: Context, sw: pd.DataFrame) -> str:
    """What the trained platoon does at each demand of the sweep, measured."""
    dy, nop = sw[sw["method"] == "dyna"], sw[sw["method"] == "no_platoon"]
    parts = [] if not {"stand_two_mean", "timed_out_mean"} <= set(dy.columns) else [
        f"{q:.0f}: {st:.1f} steps, {100 * to:.0f} %" for q, st, to in
        zip(dy["inflow"], dy["stand_two_mean"], dy["timed_out_mean"], strict=True)]
    txt = ""
    if parts:
        txt = ("Dyna-Q's platoon (trained at "
               f"{dict(ctx.profile.env).get('inflow', 3600.0):g} veh/h only) stands past the "
               "lane drop, blocking a lane, and times out, per episode at each demand: "
               + "; ".join(parts))
    if len(nop):
        txt += (("; " if txt else "") + "removing the platoon altogether saves at most "
                f"{nop['tts_vehh_reduction_pct'].max():.1f} %: the road's time is the queue's")
    return txt


def row_r_fuel_references(ctx: Context) -> Row | None:
    """R-fuel against the references: does a controller that needs no learning save as much?"""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "fuel_reduction_of_means_pct"):
        return None
    key = "fuel_reduction_of_means_pct"
    parts = _per_method(ctx, key)
    refs = [(m, r) for m, r in _methods(ctx) if m in ("max_accel", "speed_hold", "random")
            and _finite(r, key)]
    beaten = [_LABELS[m] for m, r in refs if r[key] >= dy[key]]
    verdict = (f"a reference saves as much ({', '.join(beaten)})" if beaten
               else "Dyna-Q saves more than every reference")
    return Row(id="R-fuel vs references", paper=_paper("R-fuel") + " (against Krauss only)",
               ours="the paper's episode fuel against Krauss, the same states: " + "; ".join(parts),
               verdict=verdict, figure=ctx.figure("forest"),
               headline=f"Dyna-Q {_change(dy, key)}"
                        + "".join(f"; {_LABELS[m]} {_change(r, key)}" for m, r in refs),
               rule="reduction of the mean episode fuel against Krauss (A16), each with its 95 % "
                    "paired interval; compared with the controllers that need no learning",
               rests_on="A3, A16, A19",
               why="the episode's fuel is mostly its number of steps (k(v) lies between 0.99 and "
                   "1.49 L/s), so any controller that leaves the road sooner than the "
                   "Krauss-driven platoon, which sometimes times out, 'saves' fuel (R-fuel "
                   "decomposed)")


def row_r_fuel_decomposed(ctx: Context) -> Row | None:
    """R-fuel decomposed: episode fuel = steps x mean rate; length or rate?"""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "dfuel_length_mean"):
        return None

    def split(r: dict[str, Any]) -> str:
        return (f"{r['dfuel_mean']:+.1f} L = length {r['dfuel_length_mean']:+.1f} "
                f"[{r['dfuel_length_ci_low']:+.1f}, {r['dfuel_length_ci_high']:+.1f}] + rate "
                f"{r['dfuel_rate_mean']:+.1f} [{r['dfuel_rate_ci_low']:+.1f}, "
                f"{r['dfuel_rate_ci_high']:+.1f}]")

    parts = [f"{_LABELS[m]} {split(r)}" for m, r in _methods(ctx)
             if _finite(r, "dfuel_length_mean") and _finite(r, "dfuel_length_ci_low")]
    length_led = abs(dy["dfuel_length_mean"]) >= abs(dy["dfuel_rate_mean"])
    kr = ctx.method("evaluation_summary", "krauss")
    return Row(id="R-fuel decomposed", paper="(not in the paper)",
               ours="mean episode fuel difference from Krauss, F - F_K = (S - S_K) r_K + "
                    "S (r - r_K), with 95 % intervals: " + "; ".join(parts)
                    + f"; Krauss times out in {100 * kr['timed_out_mean']:.0f} % of the states",
               verdict=("mostly the episode's length" if length_led else "mostly the rate"),
               figure=ctx.figure("fuel_decomposition"),
               headline=f"Dyna-Q {split(dy)} L",
               rule="the larger in size of the two parts of Dyna-Q's difference",
               rests_on="A3, A16",
               why="the rate k(v) moves little between controllers; the length (and every "
                   "Krauss timeout, a whole time limit of fuel) moves the total")


def row_behaviour(ctx: Context) -> Row | None:
    """B-standing: where each controller makes the platoon stand."""
    parts = []
    for m in ("krauss", *_ORDER):
        r = ctx.method("evaluation_summary", m)
        if _finite(r, "stand_two_mean"):
            parts.append(f"{_LABELS[m]} {r['stand_three_mean']:.1f} / {r['stand_two_mean']:.1f}"
                         f" (timeouts {100 * r['timed_out_mean']:.0f} %)")
    if not parts:
        return None
    sp = ctx.profile.evaluation.standing_speed
    return Row(id="B-standing", paper="(not in the paper)",
               ours=f"steps per episode with the platoon below {sp:g} m/s, front before / past "
                    "the lane drop: " + "; ".join(parts),
               verdict="see N-TTS", short="blocks a lane: its cost is in N-TTS",
               headline="steps per episode standing past the drop: " + ", ".join(
                   f"{_LABELS[m]} {ctx.method('evaluation_summary', m)['stand_two_mean']:.1f}"
                   for m in ("dyna", "dqn", "krauss")
                   if _finite(ctx.method("evaluation_summary", m), "stand_two_mean")),
               rule="mean over the held-out states (and seeds)",
               rests_on="A19", figure=ctx.figure("trajectories"),
               why="a platoon standing past the drop blocks one of the two remaining lanes; "
                   "its cost to the road is in N-TTS and N-sweep")


ROWS: list[Callable[[Context], Row | None]] = [
    row_t1_density, row_t1_speed, row_t1_persistence, row_f3, row_f3_first_step, row_f4,
    row_f4_studies,
    row_r_reward, row_r_fuel,
    row_r_fuel_references, row_r_fuel_decomposed, row_r_fuel_convention,
    row_r_fuel_trainstates, row_f5, row_f6, row_n_tts, row_n_fuel, row_n_discharge,
    row_n_sweep, row_limit, row_behaviour, row_standing_studies,
]
"""The report's rows in order; each returns None where it does not apply to the profile."""


def report_rows(ctx: Context) -> list[Row]:
    """Every row of :data:`ROWS` that applies."""
    return [r for r in (f(ctx) for f in ROWS) if r is not None]


def _provenance(ctx: Context, wall_time_s: float | None) -> dict[str, str]:
    p = ctx.profile
    prov = provenance(p.key, wall_time_s)
    if p.custom:
        prov["overrides"] = user_overrides(p)
    tr = ctx.read("training_summary") if ctx.has("training_summary") else None
    if tr is not None and "wall_time_s" in tr:
        prov["training compute"] = (f"{tr['wall_time_s'].sum() / 60:.1f} min over "
                                    f"{len(tr)} runs (from each run's done.json; finished runs "
                                    f"are reused, not recomputed)")
    return prov


CLAIMS: dict[str, str] = {
    "T1-density": "the model's one-step density error",
    "T1-speed": "the model's one-step speed error",
    "F3": "speed error over time, Kalman vs untrained",
    "F4": "Dyna-Q stops timing out long before DQN",
    "R-reward": "Dyna-Q's reward above Krauss's",
    "R-fuel": "Dyna-Q saves about 10 % fuel against Krauss",
    "F5": "Dyna-Q's fuel rate below Krauss's",
    "F6": "Dyna-Q shortens and lightens the jam",
}
"""The paper's claims (rows of the first table), in a few words, by row id."""

FINDINGS: dict[str, str] = {
    "T1 vs persistence": "the model against \"nothing changes\"",
    "F3 first step": "where Fig. 3's peak comes from",
    "F4 explained": "which ingredient speeds up learning",
    "R-fuel vs references": "the saving of controllers that need no learning",
    "R-fuel decomposed": "fuel difference: episode length or rate",
    "R-fuel by convention": "the saving under each way of summing fuel",
    "R-fuel on training states": "the saving on the states trained on",
    "N-TTS": "the road's total time spent",
    "N-fuel": "the road's fuel (SUMO's emission model)",
    "N-discharge": "vehicles through the lane drop",
    "N-sweep": "the road's time at other demands",
    "B-standing": "where the platoon stands",
    "B-standing in the studies": "standing of the ablations' policies",
    LIMIT_ROW_ID: LIMIT_FINDING,
}
"""Findings that are not claims of the paper (rows of the second table), by row id."""

VERDICTS = ("agree", "differ", "not testable")
"""The closed vocabulary of the claims table."""

DECIDING = ("R-fuel", "R-fuel vs references", "R-fuel decomposed", "N-TTS", "N-limit", "F4",
            "F4 explained")
"""The rows whose findings decide the summary's verdict, in the summary's order: the
headline saving, what controllers that need no learning save, what the saving is made of,
what the controllers do to the road, the best any controller could do for it, and the
learning claim with its ten-seed test (F4 explained)."""

CELL_MAX = 300
"""No cell of the two tables is longer than this many characters (a test checks it)."""


def verdict_class(verdict: str) -> str:
    """A claim's verdict in the closed vocabulary :data:`VERDICTS`: ``agree ...`` is
    agree, ``differ ...`` differ, ``not ...`` (not run, not testable) not testable.

    Raises:
        ValueError: a verdict outside the vocabulary (a row that must say which it is).
    """
    for prefix, cls in (("agree", "agree"), ("differ", "differ"), ("not ", "not testable")):
        if verdict.startswith(prefix):
            return cls
    raise ValueError(f"verdict {verdict!r} is not one of {', '.join(VERDICTS)} (or a "
                     f"qualified form of one)")


def clip(text: str, limit: int = 240) -> str:
    """``text`` if it is at most ``limit`` characters, else its first clauses (split at
    ``; ``) that fit, with `` ...`` (the whole text is in the row's section)."""
    if len(text) <= limit:
        return text
    out = ""
    for part in text.split("; "):
        cand = f"{out}; {part}" if out else part
        if len(cand) > limit - 4:
            break
        out = cand
    return (out or text[:limit - 4].rsplit(" ", 1)[0]) + " ..."


def anchor(row_id: str) -> str:
    """The GitHub anchor of the section ``### <row_id>`` (lower case, punctuation dropped,
    spaces to hyphens)."""
    keep = "".join(c for c in row_id.lower() if c.isalnum() or c in " -_")
    return keep.replace(" ", "-")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _headline_cell(row: Row) -> str:
    return clip(row.headline or row.ours, CELL_MAX - 20)


def _figure_cell(row: Row, base: Path) -> str:
    if not row.figure:
        return ""
    name = Path(row.figure).stem
    return f"[{name}]({row.figure})" if (base / row.figure).exists() else f"{name} (not drawn)"


def summary_lines(rows: list[Row], base: Path, forest: str = "") -> list[str]:
    """The report's summary, from the rows alone: the overall verdict with its counts, the
    deciding findings (:data:`DECIDING`) one sentence each, and the headline figure.

    Args:
        rows: the report's rows (:func:`report_rows`).
        base: the report's folder (figure links are relative to it).
        forest: the headline figure's link (empty: none).
    """
    claims = [r for r in rows if r.id in CLAIMS]
    counts = {v: sum(verdict_class(r.verdict) == v for r in claims) for v in VERDICTS}
    found = sum(r.id not in CLAIMS for r in rows)
    tested = counts["agree"] + counts["differ"]
    overall = ("the paper's results are not testable on this run" if not tested else
               "the paper's results replicate" if counts["agree"] == tested else
               "the paper's results do not replicate" if counts["agree"] == 0 else
               "the paper's results replicate in part" if 2 * counts["agree"] >= tested else
               "the paper's results mostly do not replicate")
    lines = ["## Summary", "",
             f"**Verdict: {overall}.** Of the paper's {len(claims)} claims compared here, "
             f"{counts['agree']} agree, {counts['differ']} differ and {counts['not testable']} "
             f"{'is' if counts['not testable'] == 1 else 'are'} not testable on this run; "
             f"{found} further findings, which are not claims of the paper, say why.", "",
             "What decides it:", ""]
    by_id = {r.id: r for r in rows}
    for rid in DECIDING:
        r = by_id.get(rid)
        if r is None:
            continue
        words = CLAIMS.get(rid) or FINDINGS.get(rid, rid)
        verdict = verdict_class(r.verdict) if rid in CLAIMS else (r.short or r.verdict)
        fig = _figure_cell(r, base)
        lines.append(f"- **[{rid}](#{anchor(rid)})** ({words}): {_headline_cell(r)}; "
                     f"**{clip(verdict, 220)}**" + (f" ({fig})." if fig else "."))
    if forest and (base / forest).exists():
        lines += ["", f"![Every controller's change against Krauss, with 95 % paired "
                      f"intervals]({forest})"]
    return lines


def readme_summary(rows: list[Row], link: str = "REPORT.md") -> list[str]:
    """The three-line version of the summary for README.md, linking to the report."""
    claims = [r for r in rows if r.id in CLAIMS]
    counts = {v: sum(verdict_class(r.verdict) == v for r in claims) for v in VERDICTS}
    by_id = {r.id: r for r in rows}
    fuel = by_id.get("R-fuel")
    line2 = (f"The headline claim, {CLAIMS['R-fuel']} (paper: {fuel.paper}): "
             f"{_headline_cell(fuel)}, **{verdict_class(fuel.verdict)}**." if fuel else "")
    return [f"**Verdict ([{link}]({link})):** of the paper's {len(claims)} claims, "
            f"{counts['agree']} agree, {counts['differ']} differ, {counts['not testable']} "
            f"not testable; {sum(r.id not in CLAIMS for r in rows)} further findings explain "
            f"why.", line2,
            f"The deciding rows: {', '.join(d for d in DECIDING if d in by_id)} "
            f"([summary]({link}#summary))."]


def _tables(rows: list[Row], base: Path, literal: bool) -> list[str]:
    """The two scannable tables: the paper's claims, then the other findings."""
    head = "| id | {what} | paper | this run | {verdict} | figure |"
    claims = [r for r in rows if r.id in CLAIMS]
    others = [r for r in rows if r.id not in CLAIMS]
    lines = ["", "## The paper's claims", "",
             "One line per claim; the verdict is agree, differ or not testable, by the rule in "
             "the row's section (click its id).", "",
             head.format(what="claim", verdict="verdict"), "|---|---|---|---|---|---|"]
    for r in claims:
        lines.append(f"| [{r.id}](#{anchor(r.id)}) | {CLAIMS[r.id]} | {_cell(r.paper)} | "
                     f"{_cell(_headline_cell(r))} | **{verdict_class(r.verdict)}** | "
                     f"{_figure_cell(r, base)} |")
    lines += ["", "## Findings beyond the paper's claims", "",
              "What this replication measured to explain the verdicts: naive predictors, the "
              "fuel's decomposition, the whole road, where the platoon stands, the ablations.",
              "", head.format(what="finding", verdict="result"), "|---|---|---|---|---|---|"]
    for r in others:
        lines.append(f"| [{r.id}](#{anchor(r.id)}) | {FINDINGS.get(r.id, r.id)} | "
                     f"{_cell(clip(r.paper, 120))} | {_cell(_headline_cell(r))} | "
                     f"{_cell(clip(r.short or r.verdict, 200))} | {_figure_cell(r, base)} |")
    return lines


def _list(text: str) -> list[str]:
    """A long ``a; b; c`` as a list, a short one as it is."""
    parts = text.split("; ")
    if len(parts) < 4:
        return [text]
    return [""] + [f"  - {p}" for p in parts]


def _sections(rows: list[Row], base: Path, literal: bool, seen: tuple[str, ...] = ()
              ) -> list[str]:
    """One section per row: the full numbers, the verdict, its rule, why, what it rests on
    and the figure, embedded where it first appears (``seen``: links embedded before)."""
    lines = ["", "## Every row in detail"]
    shown = set(seen)
    for r in rows:
        words = CLAIMS.get(r.id) or FINDINGS.get(r.id, "")
        lines += ["", f"### {r.id}", "", f"*{words}*" if words else "", "",
                  f"- **paper**: {r.paper}"]
        ours = _list(r.ours)
        lines += [f"- **this run**: {ours[0]}"] + ours[1:]
        lines += [f"- **verdict**: {r.verdict}", f"- **rule**: {r.rule}"]
        why = _why(r, literal)
        if why:
            lines += [f"- **why (interpretation)**: {why}"]
        lines += [f"- **rests on**: {r.rests_on}"]
        if r.figure:
            if (base / r.figure).exists() and r.figure in shown:
                lines += [f"- **figure**: [{Path(r.figure).stem}]({r.figure}) (shown above)"]
            elif (base / r.figure).exists():
                shown.add(r.figure)
                lines += ["", f"![{r.id}: {words}]({r.figure})"]
            else:
                lines += [f"- **figure**: `{r.figure}` (not drawn in this run)"]
    return lines


def _header(p: Profile) -> list[str]:
    lines = ["# Replication report", "",
             "Zou, Jin, Xiong, *Dyna-Style Learning with A Macroscopic Model for Vehicle "
             "Platooning in Mixed-Autonomy Traffic*: each claim of the paper against this "
             "run. Regenerated by `notebooks/06_report.ipynb` from the result tables; every "
             "value below was computed in the run described under Provenance. Assumptions: "
             "[docs/assumptions.md](docs/assumptions.md).", ""]
    if p.name != "paper":
        paper = get_profile("paper")
        lines += [f"**This run used the `{p.name}` profile**: {p.train_steps:,} training steps x "
                  f"{len(p.seeds)} seeds per algorithm, {len(p.eval_episodes)} evaluation "
                  f"episodes, against the paper's {paper.train_steps:,} x {len(paper.seeds)}. "
                  "`make reproduce` runs the `paper` profile and rewrites this file.", ""]
    return lines


def build_report(profile: Profile | str, results: Path, out: Path | None = None,
                 wall_time_s: float | None = None) -> str:
    """Render the report as markdown from ``results`` (``data/results/<profile>``).

    The report opens with its summary (:func:`summary_lines`), then the table of the paper's
    claims and the table of the other findings (short cells, linked to their sections), one
    section per row with its figure embedded, the studies with overrides, the ablations and
    the provenance. Figure links are relative to the folder of ``out`` (the repository's
    root if ``out`` is not given), so they resolve wherever the report is written.

    Args:
        profile: the profile the results come from.
        results: folder of the result tables.
        out: file to write the markdown to (atomically), if given.
        wall_time_s: total wall time of the run, for the provenance.

    Returns:
        The markdown text.

    Raises:
        MissingArtifact: a table a row needs is missing (named, with its notebook).
    """
    from replication.io import atomic_write_json, atomic_write_text

    p = get_profile(profile)
    base = Path(out).parent if out is not None else repo_root()
    ctx = Context(p, Artifacts.of(p.key, Path(results)), link_base=base)
    prov = _provenance(ctx, wall_time_s)
    rows = report_rows(ctx)
    lines = _header(p) + summary_lines(rows, base, ctx.figure("forest"))
    lines += _tables(rows, base, ctx.literal) + _sections(rows, base, ctx.literal,
                                                          (ctx.figure("forest"),))
    lines += _studies_section(Path(results), base)
    lines += _controllers_section(p, Path(results))
    lines += _ablations_section(ctx.art.studies, study_standing(ctx), ctx)
    lines += ["", "## Provenance", ""] + [f"- **{k}**: {v}" for k, v in prov.items()]
    notes = Path(results) / "notes.json"
    if notes.exists():
        lines += ["", "## Notes", ""] + [f"- {n}" for n in json.loads(notes.read_text())]
    text = "\n".join(lines) + "\n"
    if out is not None:
        atomic_write_text(Path(out), text)
        atomic_write_json(Path(results) / "provenance.json", prov)
    return text


def _controllers_section(p: Profile, results: Path) -> list[str]:
    """"Controllers on this benchmark": the leaderboard of the profile's held-out states
    (:func:`replication.pipeline.benchmark.leaderboard`) when anyone's controller has been
    evaluated on them (``python -m replication evaluate``, ``<results>/controllers/``);
    nothing otherwise."""
    from replication.pipeline.benchmark import leaderboard, leaderboard_markdown

    folder = results / "controllers"
    specs = sorted(folder.glob("*/controller.json")) if folder.is_dir() else []
    if not any(json.loads(f.read_text()).get("states") == p.eval_states for f in specs):
        return []
    try:
        board = leaderboard(p)
    except (OSError, ValueError):  # a missing table (MissingArtifact) or a damaged one
        return []
    if not (board["source"] == "evaluated").any():
        return []
    return ["", "## Controllers on this benchmark", "",
            "Every controller evaluated on this profile's paired held-out states with "
            "`python -m replication evaluate` or `replication.evaluate_controller` "
            "(docs/benchmark.md says how to add one), beside the project's own:", "",
            leaderboard_markdown(board, p.key, p.eval_states)]


def refresh_parent(p: Profile, readme: bool = True) -> list[Path]:
    """After a study with overrides (``p.custom``), rewrite its parent profile's reports so
    that their section "Under other choices" lists it: ``data/results/<parent>/report.md``
    and, for the ``paper`` profile of the repository's own data folder, ``REPORT.md`` (and
    README.md's summary). A parent whose tables are missing (never run here) is left alone.

    Returns:
        The reports rewritten.
    """
    from replication.pipeline.artifacts import MissingArtifact
    from replication.pipeline.experiments import results_dir

    if not p.custom:
        return []
    parent = get_profile(p.name)
    results = results_dir(parent)
    timings = results / "timings.json"
    wall = sum(json.loads(timings.read_text()).values()) if timings.exists() else None
    committed = results.resolve() == (repo_root() / "data" / "results" / "paper").resolve()
    outs = [results / "report.md"] + ([repo_root() / "REPORT.md"] if committed else [])
    try:
        for out in outs:
            build_report(parent, results, out=out, wall_time_s=wall)
    except MissingArtifact:
        return []
    if readme and committed:
        update_readme(parent, results, repo_root() / "README.md")
    return outs


COLUMNS: dict[str, str] = {
    "method": "controller", "n": "episodes", "run": "run", "episodes": "episodes",
    "reward_mean": "reward (mean)", "fuel_mean": "episode fuel (L, mean)",
    "fuel_reduction_of_means_pct": "fuel saved vs Krauss (%)",
    "fuel_reduction_of_means_pct_ci_low": "fuel saved: 95 % CI low",
    "fuel_reduction_of_means_pct_ci_high": "fuel saved: 95 % CI high",
    "fuel_reduction_pct_mean": "per-episode fuel saved (%, mean)",
    "steps_mean": "episode steps (mean)", "timed_out_mean": "timed-out share",
    "dfuel_mean": "fuel - Krauss (L)", "dfuel_length_mean": "of which length (L)",
    "dfuel_rate_mean": "of which rate (L)", "stand_three_mean": "standing before drop (steps)",
    "stand_two_mean": "standing past drop (steps)", "tts_vehh_mean": "total time spent (veh h)",
    "tts_vehh_reduction_pct": "time saved vs Krauss (%)",
    "tts_vehh_reduction_pct_ci_low": "time saved: 95 % CI low",
    "tts_vehh_reduction_pct_ci_high": "time saved: 95 % CI high",
    "fuel_all_L_reduction_pct": "road fuel saved (%)",
    "fuel_all_L_reduction_pct_ci_low": "road fuel saved: CI low",
    "fuel_all_L_reduction_pct_ci_high": "road fuel saved: CI high",
    "fuel_all_backlog_L_reduction_pct": "road fuel with backlog saved (%)",
    "kv_window_L_reduction_pct": "road k(v) fuel saved (%)",
    "discharged_diff": "discharged - Krauss (veh)",
    "discharged_diff_ci_low": "discharged: CI low",
    "discharged_diff_ci_high": "discharged: CI high",
    "inflow": "demand (veh/h)", "timeout_free_step": "timeout-free from (step)",
    "final_timeout_share": "timed-out share, last tenth",
}
"""Readable names (with units) of the result tables' columns, for the notebooks' tables."""


def readable(df: pd.DataFrame, digits: int = 2) -> pd.DataFrame:
    """``df`` rounded, with :data:`COLUMNS`' names and the controllers' display names."""
    out = df.round(digits)
    if "method" in out:
        out = out.assign(method=[_LABELS.get(m, m) for m in out["method"]])
    return out.rename(columns=COLUMNS)


README_BEGIN = "<!-- summary: written by notebooks/06_report.ipynb from REPORT.md's rows -->"
README_END = "<!-- end of summary -->"


def update_readme(profile: Profile | str, results: Path, readme: Path,
                  link: str = "REPORT.md") -> bool:
    """Rewrite the summary block of ``readme`` (between :data:`README_BEGIN` and
    :data:`README_END`) with :func:`readme_summary` of the profile's rows.

    Returns:
        Whether the file has the block (and so was rewritten where it changed).
    """
    from replication.io import atomic_write_text

    if not Path(readme).exists():
        return False
    text = Path(readme).read_text()
    if README_BEGIN not in text or README_END not in text:
        return False
    p = get_profile(profile)
    ctx = Context(p, Artifacts.of(p.key, Path(results)), link_base=Path(readme).parent)
    block = "\n".join([README_BEGIN, *readme_summary(report_rows(ctx), link), README_END])
    head, rest = text.split(README_BEGIN, 1)
    new = head + block + rest.split(README_END, 1)[1]
    if new != text:
        atomic_write_text(Path(readme), new)
    return True


def _studies(results: Path) -> list[tuple[Path, dict[str, Any], pd.DataFrame]]:
    """The study folders beside ``results`` whose evaluation finished."""
    found = []
    for folder in sorted(results.parent.iterdir()) if results.parent.exists() else []:
        prof, summ = folder / "profile.json", folder / "evaluation_summary.csv"
        if folder == results or not prof.exists() or not summ.exists():
            continue
        desc = json.loads(prof.read_text())
        if desc.get("custom"):
            found.append((folder, desc, pd.read_csv(summ)))
    return found


def user_overrides(desc: dict[str, Any] | Profile) -> str:
    """``inflow=3300, window=900``: the fields a study changed against its named profile
    (its ``profile.json`` or the :class:`Profile`), leaving out the profile's own settings
    (the quick profile's agent fields, ...); empty for a named profile."""
    if isinstance(desc, Profile):
        desc = json.loads(json.dumps({**dataclasses.asdict(desc), "key": desc.key},
                                     default=str))
    if not desc.get("custom"):
        return ""
    base = json.loads(json.dumps(dataclasses.asdict(get_profile(desc["name"])), default=str))
    parts = []
    for group in ("env", "agent"):
        own = {k: v for k, v in base.get(group, [])}
        parts += [f"{k}={v}" for k, v in desc.get(group, []) if own.get(k, object()) != v]
    for k, v in (desc.get("evaluation") or {}).items():
        if base["evaluation"].get(k) != v:
            parts.append(f"{k}={v}")
    if desc.get("eval_states", base["eval_states"]) != base["eval_states"]:
        parts.append(f"eval_states={desc['eval_states']}")
    return ", ".join(parts)


def _study_line(folder: Path, desc: dict[str, Any], summ: pd.DataFrame,
                base: Path | None = None) -> str:
    def row(method: str) -> dict[str, Any] | None:
        r = summ[summ["method"] == method]
        return None if r.empty else r.iloc[0].to_dict()

    def red(r: dict[str, Any] | None) -> str:
        if not r or "fuel_reduction_of_means_pct" not in r:
            return "n/a"
        return _less(r["fuel_reduction_of_means_pct"]) + _ci(r, "fuel_reduction_of_means_pct")

    changes = user_overrides(desc)
    krauss = row("krauss")
    states = int(krauss["n"]) if krauss and "n" in krauss else desc.get("eval_states")
    budget = (f"{desc['train_steps'] / 1000:.0f}k x {len(desc['seeds'])} seeds, "
              f"{states} held-out states")
    kr, dy, dq = row("krauss"), row("dyna"), row("dqn")
    reward = f"{_fmt(dy['reward_mean'])} / {_fmt(kr['reward_mean'])}" if dy and kr else "n/a"
    cong = (f"{100 * kr['share_congested_mean']:.0f} % / {100 * dy['share_congested_mean']:.0f} %"
            if dy and kr and "share_congested_mean" in dy else "n/a")
    tts = (_change(dy, "tts_vehh_reduction_pct") if _finite(dy, "tts_vehh_reduction_pct")
           else "n/a")
    dis = (f"{dy['discharged_diff']:+.1f} [{dy['discharged_diff_ci_low']:+.1f}, "
           f"{dy['discharged_diff_ci_high']:+.1f}]" if _finite(dy, "discharged_diff_ci_low")
           else "n/a")
    prov_path = folder / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
    run = f"{prov.get('commit', '?')}, {prov.get('date', '?')}"
    import os

    link = Path(os.path.relpath((folder / "report.md").resolve(),
                                Path(base if base is not None else repo_root()).resolve()))
    report = f"[report]({link.as_posix()})"
    return (f"| {folder.name} | {changes} | {budget} | {red(dy)} | {red(dq)} | {reward} | "
            f"{cong} | {tts} | {dis} | {run}, {report} |")


def _studies_section(results: Path, base: Path | None = None) -> list[str]:
    """Headline numbers of the studies with overrides found beside ``results``.

    A study is a ``data/results/<profile>-<hash>/`` folder that a run with ``--set`` or
    ``--agent`` wrote (``profile.json`` with ``custom`` true) and whose evaluation finished;
    its numbers are recomputed here from its own tables, and its provenance is the one its
    own notebook 06 recorded.
    """
    studies = _studies(results)
    if not studies:
        return []
    lines = ["", "## Under other choices", "",
             "Studies of this repository run with overrides (`python -m replication reproduce "
             "--set ...`), each from its own run (its commit and date below). They give the "
             "headline numbers under another choice of an assumption; their full reports are "
             "`data/results/<study>/report.md`.", "",
             "| study | overrides | budget | Dyna-Q fuel vs Krauss (A16) | DQN fuel vs Krauss | "
             "reward Dyna-Q / Krauss | congested share Krauss / Dyna-Q | Dyna-Q total time "
             "spent vs Krauss | Dyna-Q discharge - Krauss (veh) | run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    return lines + [_study_line(*s, base=base) for s in studies]


def _mean_ci(r: pd.Series, metric: str, digits: int = 0, scale: float = 1.0) -> str:
    if metric == "timeout_free_step" and not bool(r.get("timeout_line_marks", True)):
        return "n/a"  # the -3000 line does not split this variant's timeouts from arrivals
    m = r.get(f"{metric}_mean", float("nan"))
    if not np.isfinite(m):
        return "never" if metric.endswith("step") else "n/a"
    lo, hi = r.get(f"{metric}_ci_low", float("nan")), r.get(f"{metric}_ci_high", float("nan"))
    ci = f" [{lo / scale:.{digits}f}, {hi / scale:.{digits}f}]" if np.isfinite(lo) else ""
    n = r.get(f"{metric}_n", float("nan"))
    seeds = r.get("seeds_done", float("nan"))
    part = (f" ({int(n)} of {int(seeds)} seeds)" if np.isfinite(n) and np.isfinite(seeds)
            and n < seeds else "")
    return f"{m / scale:.{digits}f}{ci}{part}"


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f}" if np.isfinite(seconds) else "n/a"


def _ablations_section(folder: Path, standing: dict[str, pd.DataFrame],
                       ctx: Context | None = None) -> list[str]:
    """The training studies of issue 13 (``data/results/studies/<study>/``), one table row
    per variant: what each study asks, its budget and commit, and the learning speed; then
    every study's figure (``figures/study_<study>.png``, where drawn).

    Args:
        folder: the studies folder.
        standing: each study's standing table (:func:`study_standing`), by study name.
        ctx: the report's context, for the figures' links (None: no figures).
    """
    found = sorted(folder.glob("*/summary.csv")) if folder.exists() else []
    if not found:
        return []
    lines = ["", "## Ablations (training studies)", "",
             "Each study trains its variants over seeds with one budget "
             "(`python -m replication study NAME`, docs/studies.md); finished runs are reused. "
             "Steps are real environment steps, with the mean over seeds and a 95 % bootstrap "
             "interval over seeds; \"timeout-free\" is the first episode end after which the "
             "10-episode mean reward never falls to -3000 again (A15; n/a where that line does "
             "not split the variant's timed-out episodes from its arrivals), \"last timeout\" the "
             "end of the last episode that timed out; \"stands past the drop\" the share of "
             "the held-out evaluation steps with the platoon below 0.5 m/s past the lane drop "
             "(B-standing in the studies), \"min per run\" the mean training wall time (a "
             "batch's divided by its seeds).", "",
             "| study | variant | seeds | timeout-free from (k steps) | last timeout (k steps) "
             "| mean reward, first 20k | final reward | stands past the drop | min per run "
             "| budget | run |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for path in found:
        summ = pd.read_csv(path)
        st = (standing[path.parent.name].set_index("variant")
              if path.parent.name in standing else pd.DataFrame())
        spec = json.loads((path.parent / "study.json").read_text())
        prov = spec.get("provenance", {})
        run = f"{prov.get('commit', '?')}, {prov.get('date', '?')}"
        planned = pd.Series([x["variant"] for x in spec.get("runs", [])]).value_counts()
        for _, r in summ.iterrows():
            if not r.get("seeds_done", 0):
                continue
            seeds = int(planned.get(r["variant"], len(spec["seeds"])))  # its own (TEN_SEEDS)
            budget = f"{spec['budget'] / 1000:.0f}k x {seeds} seeds"
            lines.append(f"| {spec['name']} | {r['variant']} | {int(r['seeds_done'])} | "
                         f"{_mean_ci(r, 'timeout_free_step', 1, 1000.0)} | "
                         f"{_mean_ci(r, 'last_timeout_step', 1, 1000.0)} | "
                         f"{_mean_ci(r, 'early_reward')} | {_mean_ci(r, 'final_reward')} | "
                         f"{_share(st.loc[r['variant']]) if r['variant'] in st.index else 'n/a'}"
                         f" | {_minutes(r.get('wall_time_s_mean', np.nan))} | "
                         f"{budget} | {run} |")
    from replication.pipeline.verdicts import ablations_text

    tests = ablations_text(folder)
    if tests is not None:
        lines += ["", "### Verdicts: exact tests, Holm-corrected (issue 20)", "",
                  tests.headline, ""] + tests.body
    if ctx is not None:
        for path in found:
            name = path.parent.name
            link = ctx.figure(f"study_{name}")
            base = ctx.link_base if ctx.link_base is not None else repo_root()
            if (base / link).exists():
                lines += ["", f"![study {name}: reward against real steps, and the steps to "
                              f"timeout-free with 95 % intervals over seeds]({link})"]
    return lines
