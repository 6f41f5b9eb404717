"""The training studies' verdicts: one family of comparisons, tested and corrected.

The comparisons on which REPORT.md's row "F4 explained" rests (:func:`f4_family`: planning
against none and against as many replayed updates at every N, the models against each
other, Dyna-Q against DQN under each reward, our DQN against Stable-Baselines3's, the sparse
rewards against the default one for DQN, and the rank trends of the last timeout over N)
are tested with :func:`replication.studies.stats.compare` / :func:`~replication.studies.stats.trend`
on each run's value (``runs.csv``), corrected together by Holm, one family per run metric of
:data:`VERDICT_METRICS`, and judged by :func:`replication.studies.stats.verdict`, the one
verdict rule. :func:`write_verdicts` writes each comparison into ``verdicts.csv`` of the
study that asks it (``data/results/studies/<study>/``); :func:`f4_explained_text` and
:func:`ablations_text` render the report's text from those tables.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from replication.io import atomic_to_csv
from replication.pipeline.registry import STUDIES
from replication.studies import plan, stats, survival

__all__ = ["VERDICT_METRICS", "PRIMARY_METRIC", "VERDICT_COLUMNS", "Pair", "Trend",
           "ReportText", "f4_family", "verdict_table", "write_verdicts", "read_verdicts",
           "f4_explained_text", "ablations_text", "f4_text", "standing_text",
           "standing_family", "standing_per_run", "STANDING_METRIC", "STANDING_MIN_DIFF",
           "STANDING_REFERENCE", "MODEL_VS_REPLAY",
           "PERSISTENCE_VS_REPLAY", "KALMAN_VS_PERSISTENCE"]

PRIMARY_METRIC = "last_timeout_step"
"""The run measure of the report's verdicts: the real step at which the last timed-out
training episode ended (lower: learns sooner), as a time-to-event censored at the budget
(:func:`replication.studies.survival.censor`, issue 36)."""
VERDICT_METRICS = (PRIMARY_METRIC, *plan.DESCRIPTIVE_METRICS)
"""Run measures tested, each (family, measure) its own Holm correction: the primary one, then
the number of timed-out episodes and the area under the timed-out share (descriptive). All
lower is better."""

MODEL_VS_REPLAY = "the model beyond more updates"
PERSISTENCE_VS_REPLAY = "persistence beyond more updates"
KALMAN_VS_PERSISTENCE = "a model at all"
"""Claims of F4 explained that the report reads back (the names of REPORT.md's row)."""

VERDICT_COLUMNS = ["family_name", "comparison", "claim", "where", "metric", "a", "b",
                   "mean_a", "mean_b", "n_a", "n_b", "censored_a", "censored_b", "test", "p",
                   "p_mc_se", "p_holm", "family", "level", "effect", "ci_low", "ci_high", "poi",
                   "poi_ci_low", "poi_ci_high", "min_p", "power_shift", "power_low",
                   "power_high", "logrank_p", "verdict"]
"""Columns of ``verdicts.csv``: the question's family (:mod:`replication.studies.plan`), the
comparison's label, claim and where (``N = 5``), the measure, the arms (``study variant``)
with their means (of the censored times for the last timeout: restricted means) and runs, the
runs censored at the budget, the test, raw p with its Monte Carlo standard error (0: exact),
Holm-corrected p over ``family`` comparisons and the comparison's own level 0.05 / m, the
effect (difference of means; a trend's rho) with its 95 % stratified bootstrap interval, the
probability that a run of a is better than one of b with its interval, the smallest p the
exact test can reach at this n, the shift detected with 80 % power at the comparison's own
level with its Monte Carlo interval (inf: not powered for any shift at this n), the log-rank
test's two-sided p (the last timeout only; supporting), and the verdict
(:func:`replication.studies.stats.verdict`)."""


@dataclass(frozen=True)
class Pair:
    """A pairwise comparison: arm a (``(study, variant)``) against arm b."""

    label: str
    claim: str
    where: str
    home: str
    """The study whose ``verdicts.csv`` holds the row."""
    a: tuple[str, str]
    b: tuple[str, str]


@dataclass(frozen=True)
class Trend:
    """A rank trend of the metric over a study's x field (its finished runs)."""

    label: str
    claim: str
    home: str
    x: str = "planning_steps"


@dataclass(frozen=True)
class ReportText:
    """A report row's content: a short headline (its verdict) and the body (one entry per
    comparison, each with n, the test, the corrected p and the effect with its interval)."""

    headline: str
    body: list[str]


def families() -> tuple[tuple[str, tuple[Pair | Trend, ...]], ...]:
    """The plan's families (:func:`replication.studies.plan.all_families`) as
    ``(name, comparisons)``, in the report's order: each a Holm family per measure."""
    out = []
    for fam in plan.all_families():
        members: list[Pair | Trend] = []
        for h in fam.members:
            if isinstance(h, plan.TrendHypothesis):
                members.append(Trend(h.label, h.claim, h.study, h.x))
            else:
                members.append(Pair(h.label, h.claim, h.where, fam.home, h.a, h.b))
        out.append((fam.name, tuple(members)))
    return tuple(out)


def f4_family() -> tuple[Pair | Trend, ...]:
    """Every comparison of the plan's families, in the report's order."""
    return tuple(m for _, members in families() for m in members)


def _arm(runs: Mapping[str, pd.DataFrame], arm: tuple[str, str], metric: str
         ) -> tuple[np.ndarray, int]:
    """An arm's run values (the last timeout censored at the budget) and how many of them
    are censored."""
    study, variant = arm
    df = runs.get(study)
    if df is None or metric not in df.columns:
        return np.array([]), 0
    sub = df.loc[df["variant"] == variant]
    v = sub[metric].to_numpy(dtype=np.float64)
    ok = np.isfinite(v)
    if metric == PRIMARY_METRIC and "steps" in sub.columns:
        t, event = survival.censor(v[ok], sub["steps"].to_numpy(dtype=np.float64)[ok])
        return t, int((~event).sum())
    return v[ok], 0


def _logrank_p(runs: Mapping[str, pd.DataFrame], spec: Pair) -> float:
    """The log-rank test's two-sided p of a pair on the censored last timeout."""
    arms = []
    for study, variant in (spec.a, spec.b):
        df = runs.get(study)
        if df is None or "steps" not in df.columns:
            return math.nan
        sub = df.loc[df["variant"] == variant]
        arms.append(survival.censor(sub[PRIMARY_METRIC].to_numpy(dtype=float),
                                    sub["steps"].to_numpy(dtype=float)))
    return survival.logrank(*arms[0], *arms[1]).p


def _family_rows(runs: Mapping[str, pd.DataFrame], metric: str,
                 family: Iterable[Pair | Trend], words: tuple[str, str] = stats.WORDS,
                 min_effect: float = 0.0, name: str = "",
                 n_sim: int = stats.N_SIM) -> list[dict[str, object]]:
    """The comparisons of ``family`` whose arms have runs, tested and Holm-corrected."""
    done, samples, meta = [], [], []
    for spec in family:
        if isinstance(spec, Trend):
            df = runs.get(spec.home)
            if df is None or metric not in df.columns or spec.x not in df.columns:
                continue
            y = df[metric].to_numpy(dtype=float)
            censored = 0
            if metric == PRIMARY_METRIC and "steps" in df.columns:
                y, event = survival.censor(y, df["steps"].to_numpy(dtype=float))
                censored = int((~event).sum())
            c = stats.trend(df[spec.x], y)
            if not np.isfinite(c.p):
                continue
            levels = df.loc[np.isfinite(df[metric].to_numpy(dtype=float)), spec.x].nunique()
            done.append(c)
            samples.append(None)
            meta.append({"family_name": name, "comparison": spec.label, "claim": spec.claim,
                         "where": f"{levels} values of N", "a": f"{spec.home} {spec.x}",
                         "b": "", "mean_a": math.nan, "mean_b": math.nan,
                         "censored_a": censored, "censored_b": 0, "logrank_p": math.nan})
            continue
        (a, ca), (b, cb) = _arm(runs, spec.a, metric), _arm(runs, spec.b, metric)
        if a.size == 0 or b.size == 0:
            continue
        done.append(stats.compare(a, b))
        samples.append((a, b))
        meta.append({"family_name": name, "comparison": spec.label, "claim": spec.claim,
                     "where": spec.where, "a": " ".join(spec.a), "b": " ".join(spec.b),
                     "mean_a": float(a.mean()), "mean_b": float(b.mean()),
                     "censored_a": ca, "censored_b": cb,
                     "logrank_p": _logrank_p(runs, spec) if metric == PRIMARY_METRIC
                     else math.nan})
    stats.apply_holm(done, samples=samples, words=words, min_effect=min_effect, n_sim=n_sim)
    return [{**m, "metric": metric, **c.as_dict()} for m, c in zip(meta, done, strict=True)]


def verdict_table(runs: Mapping[str, pd.DataFrame],
                  metrics: Iterable[str] = VERDICT_METRICS,
                  family: Iterable[Pair | Trend] | None = None,
                  evaluations: Mapping[str, pd.DataFrame] | None = None,
                  n_sim: int = stats.N_SIM) -> pd.DataFrame:
    """Every comparison of the plan's families, per measure, tested, Holm-corrected within
    its family and judged.

    Args:
        runs: each study's ``runs.csv``, by study name (a missing study or variant drops the
            comparisons that need it from their family).
        metrics: run measures, one Holm correction per (family, measure).
        family: one family of comparisons in place of the plan's (its name empty).
        evaluations: each study's ``evaluation.csv``, by study name: adds the standing
            family (:func:`standing_family`, metric :data:`STANDING_METRIC`).
        n_sim: simulated experiments of each power figure (0: none).

    Returns:
        One row per (metric, comparison), columns :data:`VERDICT_COLUMNS` plus ``home``.
    """
    fams = ((("", tuple(family)),) if family is not None else families())
    homes = {s.label: s.home for _, members in fams for s in members}
    rows = [r for m in metrics for name, members in fams
            for r in _family_rows(runs, m, members, min_effect=plan.PRACTICAL_MIN.get(m, 0.0),
                                  name=name, n_sim=n_sim)]
    if evaluations:
        per_run = standing_per_run(evaluations)
        sfam = standing_family(per_run)
        homes.update({s.label: s.home for s in sfam})
        rows += _family_rows(per_run, STANDING_METRIC, sfam,
                             (stats.LESS_STANDING, stats.MORE_STANDING), STANDING_MIN_DIFF,
                             name="standing", n_sim=n_sim)
    out = pd.DataFrame(rows, columns=VERDICT_COLUMNS)
    out["home"] = out["comparison"].map(homes)
    return out


PRIMARY_STUDY = "f4_primary"
"""The study of the primary test's fresh seeds (``registry.STUDIES``, confirmatory)."""

PRIMARY_COLUMNS = [
    "set", "seeds", "a", "b", "n_a", "n_b", "censored_a", "censored_b", "mean_a", "mean_b",
    "effect", "ci_low", "ci_high", "test", "alternative", "alpha", "p", "verdict",
    "power_shift", "power_low", "power_high",
    "tost_margin_1", "tost_p_1", "tost_equivalent_1",
    "tost_margin_2", "tost_p_2", "tost_equivalent_2",
    "logrank_statistic", "logrank_p", "logrank_p_one_sided", "logrank_o_minus_e",
    "median_a", "median_a_low", "median_a_high", "median_b", "median_b_low", "median_b_high",
    "iqm_a", "iqm_a_low", "iqm_a_high", "iqm_b", "iqm_b_low", "iqm_b_high",
    "poi", "poi_ci_low", "poi_ci_high", "planned_pairs"]
"""Columns of ``f4_primary/primary.csv`` (:func:`primary_table`): per set (``confirmatory``:
the fresh seeds; ``exploratory``: seeds 0-9, already read), the seeds, arms, runs and censored
runs, restricted means (means of the censored last timeouts), the difference with its 95 %
stratified bootstrap interval, the pre-registered test (:data:`replication.studies.plan.PRIMARY`)
with its one-sided p and verdict, the shift it detects with 80 % power (one-sided at alpha,
Monte Carlo interval), the TOST p and outcome at each margin, the log-rank test (chi-square,
two-sided p, one-sided p of "a stops sooner", observed minus expected events of a), the
Kaplan-Meier medians with 95 % intervals, the IQM with bootstrap intervals and the probability
of improvement (rliable) with its interval, and the planned pairs (10)."""


def _primary_arms(runs: Mapping[str, pd.DataFrame], study: str, seeds: Iterable[int]
                  ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    df = runs[study]
    df = df[df["seed"].isin(list(seeds))]
    out = []
    for arm in (plan.PRIMARY.a, plan.PRIMARY.b):
        sub = df[df["variant"] == arm[1]].sort_values("seed")
        out.append(survival.censor(sub[PRIMARY_METRIC].to_numpy(dtype=float),
                                   sub["steps"].to_numpy(dtype=float)))
    return out[0], out[1]


def primary_row(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                set_name: str, seeds: Iterable[int], n_sim: int = stats.N_SIM
                ) -> dict[str, object]:
    """The pre-registered analysis of one set of runs (:data:`PRIMARY_COLUMNS`).

    Args:
        a, b: ``(time, event)`` of Dyna-Q N = 5 and of DQN (:func:`survival.censor`).
        set_name: ``confirmatory`` or ``exploratory``.
        seeds: the seeds of both arms.
        n_sim: simulated experiments of the power figure.
    """
    pr = plan.PRIMARY
    (ta, ea), (tb, eb) = a, b
    effect, lo, hi = stats.diff_ci(ta, tb)
    p = stats.permutation_p_one_sided(ta, tb, pr.alternative)
    n_a, n_b = int(ta.size), int(tb.size)
    smallest = 1.0 / math.comb(n_a + n_b, n_a) if n_a and n_b else math.nan
    signed = effect if pr.alternative == "less" else -effect
    if np.isfinite(p) and p < pr.alpha and signed < 0:
        verdict = stats.FASTER if pr.alternative == "less" else stats.SLOWER
    elif np.isfinite(smallest) and smallest >= pr.alpha:
        verdict = stats.not_decidable(n_a, n_b)
    else:
        verdict = stats.not_distinguishable(n_a, n_b)
    power = stats.power_shift(ta, tb, 2 * pr.alpha, n_sim=n_sim)
    row: dict[str, object] = {
        "set": set_name, "seeds": _span(seeds), "a": " ".join(pr.a), "b": " ".join(pr.b),
        "n_a": n_a, "n_b": n_b, "censored_a": int((~ea).sum()), "censored_b": int((~eb).sum()),
        "mean_a": float(ta.mean()) if n_a else math.nan,
        "mean_b": float(tb.mean()) if n_b else math.nan,
        "effect": effect, "ci_low": lo, "ci_high": hi, "test": pr.test,
        "alternative": pr.alternative, "alpha": pr.alpha, "p": p, "verdict": verdict,
        "power_shift": power.shift, "power_low": power.low, "power_high": power.high,
        "planned_pairs": len(pr.seeds)}
    for i, margin in enumerate(pr.margins[:2], start=1):
        eq = stats.tost(ta, tb, margin, pr.alpha)
        row.update({f"tost_margin_{i}": margin, f"tost_p_{i}": eq.p,
                    f"tost_equivalent_{i}": eq.equivalent})
    lr = survival.logrank(ta, ea, tb, eb)
    row.update({"logrank_statistic": lr.statistic, "logrank_p": lr.p,
                "logrank_p_one_sided": lr.p_one_sided,
                "logrank_o_minus_e": lr.observed_minus_expected})
    for key, (t, e) in (("a", a), ("b", b)):
        m, mlo, mhi = survival.median_ci(t, e)
        iq, ilo, ihi = stats.iqm_ci(t)
        row.update({f"median_{key}": m, f"median_{key}_low": mlo, f"median_{key}_high": mhi,
                    f"iqm_{key}": iq, f"iqm_{key}_low": ilo, f"iqm_{key}_high": ihi})
    poi, plo, phi = stats.probability_of_improvement(ta, tb)
    row.update({"poi": poi, "poi_ci_low": plo, "poi_ci_high": phi})
    return row


def _span(seeds: Iterable[int]) -> str:
    s = sorted(int(x) for x in seeds)
    if not s:
        return ""
    return f"{s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) and len(s) > 2 else \
        ", ".join(map(str, s))


def primary_table(runs: Mapping[str, pd.DataFrame], n_sim: int = stats.N_SIM) -> pd.DataFrame:
    """The pre-registered primary test (:data:`replication.studies.plan.PRIMARY`) on its fresh
    seeds (study :data:`PRIMARY_STUDY`; only the complete pairs in training order,
    :meth:`~replication.studies.plan.Primary.complete_pairs`) and, as the exploratory set,
    on seeds 0-9 (reward_density); a set without runs is left out.

    Returns:
        One row per set, columns :data:`PRIMARY_COLUMNS`.
    """
    pr = plan.PRIMARY
    rows = []
    sets = (("confirmatory", PRIMARY_STUDY, None), ("exploratory", pr.a[0],
                                                     pr.exploratory_seeds))
    for name, study, seeds in sets:
        df = runs.get(study)
        if df is None or df.empty:
            continue
        if seeds is None:
            done = {v: set(df.loc[df["variant"] == v, "seed"]) for v in (pr.a[1], pr.b[1])}
            seeds = pr.complete_pairs(done[pr.a[1]], done[pr.b[1]])
        if not seeds:
            continue
        a, b = _primary_arms(runs, study, seeds)
        if a[0].size and b[0].size:
            rows.append(primary_row(a, b, name, seeds, n_sim))
    return pd.DataFrame(rows, columns=PRIMARY_COLUMNS)


STANDING_METRIC = "standing_share"
"""The standing family's measure: each run's mean share of held-out evaluation steps with the
platoon below 0.5 m/s past the lane drop (``evaluation.csv``; higher: more standing)."""
STANDING_MIN_DIFF = plan.PRACTICAL_MIN["standing_share"]
"""The smallest difference of standing shares (1 percentage point of the steps) called more
or less standing, beside the test (REPORT.md's B-standing in the studies)."""
STANDING_REFERENCE = {"replay_control": ("planning_steps", "N=0"),
                      "peer_dqn": ("peer_dqn", "dqn")}
"""The variant a study's standing is compared with when it is not the study's first variant
of the same algorithm (as in REPORT.md's row B-standing in the studies)."""


def standing_per_run(evaluations: Mapping[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Each run's mean standing share over its held-out episodes, per study (columns
    ``variant, algo, seed, standing_share``), in the study's variant order."""
    out = {}
    for study, ev in evaluations.items():
        if ev is None or ev.empty:
            continue
        per = (ev.groupby(["variant", "algo", "seed"], sort=False)[STANDING_METRIC].mean()
               .reset_index())
        out[study] = per
    return out


def standing_family(per_run: Mapping[str, pd.DataFrame]) -> tuple[Pair, ...]:
    """Every study variant's standing against its reference: the study's first variant of
    the same algorithm, or :data:`STANDING_REFERENCE`'s (one Holm family)."""
    fam = []
    for study, per in per_run.items():
        variants = list(dict.fromkeys(per["variant"]))
        algo = dict(zip(per["variant"], per["algo"], strict=True))
        for v in variants:
            if study in STANDING_REFERENCE:
                ref = STANDING_REFERENCE[study]
            else:
                ref = (study, next(u for u in variants if algo[u] == algo[v]))
            if ref == (study, v) or ref[0] not in per_run:
                continue
            fam.append(Pair(f"{study} {v} against {ref[0]} {ref[1]}", f"{study} {v}", "",
                            study, (study, v), ref))
    return tuple(fam)


def write_verdicts(root: str | Path, fallback: str | Path | None = None) -> pd.DataFrame:
    """Test the plan's families on the studies' ``runs.csv`` (and the standing family on
    their ``evaluation.csv``) and write each study's ``verdicts.csv``, and the primary test
    (:func:`primary_table`) into ``f4_primary/primary.csv``.

    Args:
        root: the studies folder (``data/results/studies/``, or a profile's copy); each
            study's ``runs.csv`` is read from ``root/<study>/``, else from
            ``fallback/<study>/`` (the committed tables, when only some studies were
            regenerated).
        fallback: see ``root``.

    Returns:
        The whole table (:func:`verdict_table`).
    """
    def tables(file: str) -> dict[str, pd.DataFrame]:
        found = {}
        for name in STUDIES:
            for base in (root, fallback):
                path = Path(base) / name / file if base is not None else None
                if path is not None and path.exists() and path.stat().st_size > 1:
                    found[name] = pd.read_csv(path)
                    break
        return found

    runs = tables("runs.csv")
    table = verdict_table(runs, evaluations=tables("evaluation.csv"))
    primary = primary_table(runs)
    if len(primary) and (Path(root) / PRIMARY_STUDY).exists():
        atomic_to_csv(primary, Path(root) / PRIMARY_STUDY / "primary.csv")
    for home, rows in table.groupby("home", sort=False):
        folder = Path(root) / str(home)
        if folder.exists():
            atomic_to_csv(rows[VERDICT_COLUMNS].reset_index(drop=True), folder / "verdicts.csv")
    return table


def read_verdicts(root: str | Path, metric: str | None = PRIMARY_METRIC) -> pd.DataFrame:
    """Every study's ``verdicts.csv`` under ``root``, in the family's order (one metric, or
    all with ``metric`` None); empty (with the columns) when none exists."""
    paths = sorted(Path(root).glob("*/verdicts.csv")) if Path(root).exists() else []
    frames = [pd.read_csv(p) for p in paths if p.stat().st_size > 1]
    if not frames:
        return pd.DataFrame(columns=VERDICT_COLUMNS)
    df = pd.concat(frames, ignore_index=True)
    order = {s.label: i for i, s in enumerate(f4_family())}
    df = df.assign(_o=df["comparison"].map(order).fillna(len(order)),
                   _m=df["metric"].map({m: i for i, m in enumerate(VERDICT_METRICS)}))
    df = df.sort_values(["_m", "_o"], kind="stable").drop(columns=["_o", "_m"])
    if metric is not None:
        df = df[df["metric"] == metric]
    return df.reset_index(drop=True)


# --------------------------------------------------------------------------------------
# The report's text
# --------------------------------------------------------------------------------------

_UNIT = {"last_timeout_step": ("last timeout", 1000.0, "k", 1),
         "timeout_free_step": ("timeout-free from", 1000.0, "k", 1),
         "timeouts": ("timed-out episodes", 1.0, "", 1),
         "timeout_auc": ("mean timed-out share", 0.01, " %", 1),
         "standing_share": ("standing share past the drop", 0.01, " %", 1)}


def _num(metric: str, v: float, signed: bool = False) -> str:
    _, scale, unit, digits = _UNIT.get(metric, (metric, 1.0, "", 2))
    if not np.isfinite(v):
        return "inf" if v == math.inf else "n/a"
    return f"{v / scale:{'+' if signed else ''}.{digits}f}{unit}"


def _eq(p: float) -> str:
    """``= 0.10`` or ``< 0.001``: a p-value after its relation."""
    text = _p(p)
    return text if text.startswith("<") else f"= {text}"


def _p(p: float) -> str:
    if not np.isfinite(p):
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}" if p < 0.01 else f"{p:.2f}"


def _n(r: pd.Series) -> str:
    return (f"n = {int(r['n_a'])} runs" if r["test"] == stats.TREND_TEST else
            f"n = {int(r['n_a'])} vs {int(r['n_b'])}")


def _power(r: pd.Series) -> str:
    """``; powered (80 %) for +-1.4k at its level 0.0083`` or ``; not powered for any shift
    at this n (smallest possible p 0.10, its level 0.0083)``; empty for a trend."""
    if r["test"] == stats.TREND_TEST or not np.isfinite(r.get("level", math.nan)):
        return ""
    level = f"{r['level']:.2g}"
    if r["power_shift"] == math.inf or (np.isfinite(r["min_p"]) and r["min_p"] >= r["level"]):
        return (f"; not powered for any shift at this n (smallest possible p "
                f"{_p(r['min_p'])}, its level {level})")
    if not np.isfinite(r["power_shift"]):
        return ""
    return f"; powered (80 %) for +-{_num(r['metric'], r['power_shift'])} at its level {level}"


def _pmc(r: pd.Series) -> str:
    """``p = 0.0007 (Monte Carlo se 0.0001)`` for a resampled p, ``p = 0.29`` for an exact."""
    se = r.get("p_mc_se", 0.0)
    if isinstance(se, float) and np.isfinite(se) and se > 0:
        return f"p = {r['p']:.2g} (Monte Carlo se {se:.1g})"
    return f"p {_eq(r['p'])}"


def _censored(r: pd.Series) -> str:
    """`` (4 of 5 runs of b censored at the budget)``; empty where none is."""
    parts = []
    for k, n in (("a", "n_a"), ("b", "n_b")):
        c = r.get(f"censored_{k}", 0)
        if isinstance(c, int | float) and np.isfinite(c) and c > 0 and r[n]:
            parts.append(f"{int(c)} of {int(r[n])} runs of {k}")
    return f" ({' and '.join(parts)} censored at the budget)" if parts else ""


def _sentence(r: pd.Series) -> str:
    """One comparison: label, means, n, the effect with its interval, test, p, Holm p within
    its family, verdict and what the test is powered for."""
    m = r["metric"]
    name = _UNIT.get(m, (m,))[0]
    if r["test"] == stats.TREND_TEST:
        head = (f"{r['comparison']} ({name}, {r['where']}, {_n(r)}): rho {r['effect']:+.2f} "
                f"[95 % CI {r['ci_low']:+.2f}, {r['ci_high']:+.2f}]")
    else:
        head = _pair_head(r)
        if np.isfinite(r.get("poi", math.nan)):
            head += (f", P(a better) {r['poi']:.2f} [{r['poi_ci_low']:.2f}, "
                     f"{r['poi_ci_high']:.2f}]")
    m_fam = int(r["family"])
    return (f"{head}{_censored(r)}, {r['test']} {_pmc(r)}, Holm p {_eq(r['p_holm'])} over "
            f"{m_fam} comparison{'s' if m_fam != 1 else ''}: {r['verdict']}{_power(r)}")


CENTRAL = "Dyna-Q N = 5 against N = 0 (planning against none)"
"""The exploratory set's F4 comparison (seeds 0-9: N = 0 trains exactly as our DQN, so it is
"Dyna-Q against DQN, default reward"), kept once, in the planning family."""


def central_text(source: str | Path | pd.DataFrame, metric: str | None = PRIMARY_METRIC
                 ) -> str | None:
    """The exploratory set's F4 comparison in a line (:data:`CENTRAL`); None without it."""
    t = _table_of(source, metric)
    rows = t[t["comparison"] == CENTRAL] if len(t) else t
    if not len(rows):
        return None
    r = rows.iloc[0]
    return f"{_pair_head(r)}, Holm p {_eq(r['p_holm'])}: {r['verdict']}"


def read_primary(root: str | Path) -> pd.DataFrame:
    """``f4_primary/primary.csv`` under the studies folder ``root`` (empty with the columns
    when it does not exist)."""
    path = Path(root) / PRIMARY_STUDY / "primary.csv"
    if not path.exists() or path.stat().st_size <= 1:
        return pd.DataFrame(columns=PRIMARY_COLUMNS)
    return pd.read_csv(path)


def _k(v: float, signed: bool = False) -> str:
    return _num(PRIMARY_METRIC, v, signed)


def primary_text(source: str | Path | pd.DataFrame, which: str = "confirmatory") -> str | None:
    """The primary result in one sentence (its test, n, power and equivalence bounds), from
    :func:`primary_table`'s row ``which``; None without it."""
    t = read_primary(source) if not isinstance(source, pd.DataFrame) else source
    rows = t[t["set"] == which] if len(t) else t
    if not len(rows):
        return None
    r = rows.iloc[0]
    pr = plan.PRIMARY
    n_a, n_b = int(r["n_a"]), int(r["n_b"])
    planned = int(r["planned_pairs"])
    n = f"n = {n_a} vs {n_b}"
    seeds = f"seeds {r['seeds']}"
    if which == "confirmatory" and min(n_a, n_b) < planned:
        seeds += f", {min(n_a, n_b)} of the {planned} planned pairs (a departure from the plan)"
    label = ("pre-registered primary test on fresh seeds" if which == "confirmatory"
             else "the same analysis on the exploratory seeds, already read")
    cens = "".join(f"; {int(r[f'censored_{k}'])} run(s) of {name} censored at the budget"
                   for k, name in (("a", "Dyna-Q"), ("b", "DQN")) if r[f"censored_{k}"])
    power = ("not powered for any shift at this n" if r["power_shift"] == math.inf else
             f"powered (80 %) for {_k(-r['power_shift'], True)}")
    eqs = []
    for i in (1, 2):
        margin, p_eq = r.get(f"tost_margin_{i}"), r.get(f"tost_p_{i}")
        if margin is None or not np.isfinite(margin):
            continue
        ok = bool(r[f"tost_equivalent_{i}"])
        within = f"+-{_k(margin)}" + (f" (within the {_k(_budget_of(r))} budget, which "
                                       f"bounds every difference)"
                                       if margin > _budget_of(r) else "")
        eqs.append(f"{'equivalent' if ok else 'not shown equivalent'} within {within} "
                   f"(TOST p {_eq(p_eq)})")
    return (f"Dyna-Q N = 5 against DQN, default reward ({label}, {seeds}, {n}): restricted "
            f"mean last timeout {_k(r['mean_a'])} vs {_k(r['mean_b'])}, difference "
            f"{_k(r['effect'], True)} [95 % CI {_k(r['ci_low'], True)}, "
            f"{_k(r['ci_high'], True)}]{cens}; {pr.test}, p {_eq(r['p'])} at one-sided "
            f"{r['alpha']:g}: {r['verdict']}; {power}; {'; '.join(eqs)}; log-rank p "
            f"{_eq(r['logrank_p'])} (one-sided {_p(r['logrank_p_one_sided'])}); Kaplan-Meier "
            f"median {_median(r, 'a')} vs {_median(r, 'b')}; IQM {_k(r['iqm_a'])} "
            f"[{_k(r['iqm_a_low'])}, {_k(r['iqm_a_high'])}] vs {_k(r['iqm_b'])} "
            f"[{_k(r['iqm_b_low'])}, {_k(r['iqm_b_high'])}]; P(Dyna-Q run earlier) "
            f"{r['poi']:.2f} [{r['poi_ci_low']:.2f}, {r['poi_ci_high']:.2f}] (rliable)")


def _budget_of(r: pd.Series) -> float:
    """The budget the primary's runs had (the plan's study's)."""
    return float(STUDIES[PRIMARY_STUDY].budget)


def _median(r: pd.Series, k: str) -> str:
    m = r[f"median_{k}"]
    if m == math.inf:
        return "none within the budget (did not stop timing out within the budget)"
    hi = r[f"median_{k}_high"]
    return (f"{_k(m)} [{_k(r[f'median_{k}_low'])}, "
            f"{'beyond the budget' if hi == math.inf else _k(hi)}]")


def _pair_head(r: pd.Series) -> str:
    """``<comparison> (<measure>): 3.1k vs 3.4k (n = 10 vs 10), difference -0.2k [95 % CI
    -1.0k, +0.6k]``: one pairwise comparison of a verdict table."""
    m = r["metric"]
    return (f"{r['comparison']} ({_UNIT.get(m, (m,))[0]}): {_num(m, r['mean_a'])} vs "
            f"{_num(m, r['mean_b'])} ({_n(r)}), difference {_num(m, r['effect'], True)} "
            f"[95 % CI {_num(m, r['ci_low'], True)}, {_num(m, r['ci_high'], True)}]")


def _grouped(rows: pd.DataFrame) -> list[str]:
    where: dict[str, list[str]] = {}
    for _, r in rows.iterrows():
        w = r["where"] if isinstance(r["where"], str) and r["where"].startswith("N = ") else ""
        where.setdefault(r["claim"], []).extend([w.removeprefix("N = ")] if w else [])
    return [f"{c} (N = {', '.join(ws)})" if ws else c for c, ws in where.items()]


def _table_of(source: str | Path | pd.DataFrame, metric: str | None) -> pd.DataFrame:
    if isinstance(source, pd.DataFrame):
        return source if metric is None else source[source["metric"] == metric]
    return read_verdicts(source, metric)


def _family_headline(name: str, g: pd.DataFrame) -> str:
    """``planning (6, Holm): none`` or ``model against replay (6, Holm): faster with the model
    beyond more updates (N = 20); slower with more replayed updates``."""
    parts = []
    for word in (stats.FASTER, stats.SLOWER):
        hit = g[g["verdict"] == word]
        if len(hit):
            parts.append(f"{word} with " + ", ".join(_grouped(hit)))
    below = g[g["verdict"] == stats.BELOW_THRESHOLD]
    if len(below):
        parts.append(f"{stats.BELOW_THRESHOLD}: " + ", ".join(_grouped(below)))
    undecidable = int(g["verdict"].str.startswith("not decidable").sum())
    rest = len(g) - sum(len(g[g["verdict"] == w]) for w in (stats.FASTER, stats.SLOWER,
                                                            stats.BELOW_THRESHOLD))
    if rest:
        parts.append(f"{rest} not distinguishable" + (f" ({undecidable} not decidable at "
                                                       f"their n)" if undecidable else ""))
    m = int(g["family"].max())
    return f"{name} ({m} comparison{'s' if m != 1 else ''}, Holm): " + "; ".join(parts)


def f4_explained_text(source: str | Path | pd.DataFrame,
                      metric: str = PRIMARY_METRIC) -> ReportText | None:
    """The content of REPORT.md's row "F4 explained": the plan's families, each with its
    Holm correction, from the verdict tables.

    Args:
        source: the studies folder (``data/results/studies/``) or a verdict table.
        metric: the measure the row's verdicts rest on.

    Returns:
        ``headline``: per family, which ingredients make learning faster or slower under
        :func:`replication.studies.stats.verdict`; ``body``: per family its question's name
        and one sentence per comparison (:func:`_sentence`). None without verdicts.
    """
    t = _table_of(source, metric)
    if t.empty:
        return None
    heads, body = [], []
    for name, g in t.groupby("family_name", sort=False):
        heads.append(_family_headline(str(name), g))
        body.append(f"family '{name}': " + "; ".join(_sentence(r) for _, r in g.iterrows()))
    return ReportText(" | ".join(heads), body)


def ablations_text(source: str | Path | pd.DataFrame,
                   metrics: Iterable[str] = VERDICT_METRICS) -> ReportText | None:
    """The verdicts part of REPORT.md's section "Ablations": a headline and a markdown table,
    one row per (metric, comparison).

    Args:
        source: the studies folder or a verdict table (all metrics).
        metrics: the measures shown, in order.

    Returns:
        ``headline``: how many comparisons of each measure have a verdict, the families and
        the rule; ``body``: markdown lines (header, rule, rows: family, comparison, measure,
        n, censored runs, test, p, Holm p, difference with its 95 % interval, probability of
        improvement with its interval, what the test is powered for, verdict). None without
        verdicts.
    """
    t = _table_of(source, None)
    t = t[t["metric"].isin(list(metrics))]
    if t.empty:
        return None
    counts = []
    for metric, g in t.groupby("metric", sort=False):
        hits = int(g["verdict"].isin([stats.FASTER, stats.SLOWER]).sum())
        kind = "primary measure" if metric == PRIMARY_METRIC else "descriptive"
        counts.append(f"{_UNIT.get(metric, (metric,))[0]} ({kind}): {hits} of {len(g)}")
    headline = ("comparisons with a verdict (faster or slower) per measure; each (family, "
                "measure) its own Holm correction, the families those of the pre-registered "
                "plan (docs/studies.md): " + "; ".join(counts) + ". Rule: "
                + stats.VERDICT_RULE)
    body = ["| family | comparison | measure | n | censored | test | p | Holm p (m) | "
            "difference [95 % CI] | P(a better) [95 % CI] | powered (80 %) for | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in t.iterrows():
        m = r["metric"]
        trend = r["test"] == stats.TREND_TEST
        diff = (f"rho {r['effect']:+.2f} [{r['ci_low']:+.2f}, {r['ci_high']:+.2f}]" if trend
                else f"{_num(m, r['effect'], True)} [{_num(m, r['ci_low'], True)}, "
                     f"{_num(m, r['ci_high'], True)}]")
        poi = ("" if trend else
               f"{r['poi']:.2f} [{r['poi_ci_low']:.2f}, {r['poi_ci_high']:.2f}]")
        power = ("" if trend else "no shift at this n" if r["power_shift"] == math.inf
                 else f"+-{_num(m, r['power_shift'])}" if np.isfinite(r["power_shift"])
                 else "")
        cens = (f"{int(r['censored_a'])}, {int(r['censored_b'])}"
                if m == PRIMARY_METRIC and not trend else
                f"{int(r['censored_a'])}" if m == PRIMARY_METRIC else "")
        se = r.get("p_mc_se", 0.0)
        p = (f"{r['p']:.2g} (se {se:.1g})" if isinstance(se, float) and se > 0
             else _p(r["p"]))
        body.append(f"| {r['family_name']} | {r['comparison']} | {_UNIT.get(m, (m,))[0]} | "
                    f"{_n(r)[4:]} | {cens} | {r['test']} | {p} | "
                    f"{_p(r['p_holm'])} ({int(r['family'])}) | {diff} | {poi} | {power} | "
                    f"{r['verdict']} |")
    return ReportText(headline, body)


def replay_breaks_text(runs: pd.DataFrame, x: str = "planning_steps") -> str | None:
    """What the replay study's largest N does, stated as what it is: the share of its runs
    censored (still timing out in the last tenth of the budget) against the next N's, and
    the rank trend over the replayed N without the largest (a permutation test, its Monte
    Carlo error); None unless the largest N is mostly censored and the others are not."""
    if runs is None or runs.empty or x not in runs.columns or "steps" not in runs.columns:
        return None
    t, e = survival.censor(runs[PRIMARY_METRIC].to_numpy(dtype=float),
                           runs["steps"].to_numpy(dtype=float))
    df = runs.assign(_t=t, _c=~e)
    levels = sorted(df[x].unique())
    if len(levels) < 4:
        return None
    top, rest = levels[-1], df[df[x] != levels[-1]]
    share = df.groupby(x)["_c"].mean()
    if share[top] <= plan.MOSTLY_CENSORED or (share.drop(top) > plan.MOSTLY_CENSORED).any():
        return None
    nxt = levels[-2]
    n_top, c_top = int((df[x] == top).sum()), int(df.loc[df[x] == top, "_c"].sum())
    n_nxt, c_nxt = int((df[x] == nxt).sum()), int(df.loc[df[x] == nxt, "_c"].sum())
    c = stats.trend(rest[x], rest["_t"])
    return (f"{int(top)} replayed updates per real step break learning: {c_top} of {n_top} "
            f"runs still time out in the last tenth of the budget (censored), against "
            f"{c_nxt} of {n_nxt} at {int(nxt)}; without N = {int(top)} the rank trend over "
            f"the replayed updates is rho {c.effect:+.2f} (n = {c.n_a} runs, permutation "
            f"p = {c.p:.2g}, Monte Carlo se {c.p_mc_se:.1g}, uncorrected): the trend is "
            f"N = {int(top)}'s, not a slowing with every replayed update")


def f4_text(training_summary: pd.DataFrame, metric: str = "timeout_free_step"
            ) -> ReportText | None:
    """The test behind REPORT.md's row "F4" (the profile's own runs): Dyna-Q against DQN on
    the step from which each run is timeout-free, a family of one (the row's single claim).

    Args:
        training_summary: the profile's ``training_summary.csv`` (columns ``algo`` and
            ``metric``; a run that never gets there, nan, is left out of the test and
            counted in the text).
        metric: the run metric.

    Returns:
        ``headline``: :func:`replication.studies.stats.verdict` of Dyna-Q against DQN;
        ``body``: one sentence with n, the test, the p and the effect with its interval.
        None without runs of both algorithms.
    """
    arms = {}
    for algo in ("dyna", "dqn"):
        v = training_summary.loc[training_summary["algo"] == algo, metric].to_numpy(dtype=float)
        arms[algo] = v
    if not all(np.isfinite(v).any() for v in arms.values()):
        return None
    c = stats.apply_holm([stats.compare(arms["dyna"], arms["dqn"])],
                         samples=[(arms["dyna"], arms["dqn"])])[0]
    never = {a: int((~np.isfinite(v)).sum()) for a, v in arms.items()}
    left = "; ".join(f"{k} runs of {a} never timeout-free, left out" for a, k in never.items()
                     if k)
    row = pd.Series({**c.as_dict(), "comparison": "Dyna-Q against DQN", "metric": metric,
                     "mean_a": float(np.nanmean(arms["dyna"])),
                     "mean_b": float(np.nanmean(arms["dqn"]))})
    body = [_sentence(row) + (f" ({left})" if left else "")]
    return ReportText(f"Dyna-Q against DQN: {c.verdict}", body)


def standing_text(source: str | Path | pd.DataFrame) -> ReportText | None:
    """The content of REPORT.md's row "B-standing in the studies" from the verdict tables.

    Returns:
        ``headline``: the variants that stand more or less than their reference under
        :func:`replication.studies.stats.verdict` (Holm over the standing family, and a
        difference of at least :data:`STANDING_MIN_DIFF`), or that none does; ``body``: one
        sentence per comparison. None without standing verdicts.
    """
    t = _table_of(source, STANDING_METRIC)
    if t.empty:
        return None
    more = t[t["verdict"] == stats.MORE_STANDING]["comparison"].tolist()
    less = t[t["verdict"] == stats.LESS_STANDING]["comparison"].tolist()
    below = t[t["verdict"] == stats.BELOW_THRESHOLD]["comparison"].tolist()
    parts = ([f"stands more: {', '.join(more)}"] if more else []) + (
        [f"stands less: {', '.join(less)}"] if less else []) + (
        [f"{stats.BELOW_THRESHOLD} ({100 * STANDING_MIN_DIFF:g} point): {', '.join(below)}"]
        if below else [])
    m = int(t["family"].max())
    headline = ("; ".join(parts) if parts else
                "no variant is distinguishable from its study's reference") + (
        f" (Holm over {m} comparisons, at least {100 * STANDING_MIN_DIFF:g} percentage point)")
    return ReportText(headline, [_sentence(r) for _, r in t.iterrows()])
