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
from replication.studies import stats

__all__ = ["VERDICT_METRICS", "PRIMARY_METRIC", "VERDICT_COLUMNS", "Pair", "Trend",
           "ReportText", "f4_family", "verdict_table", "write_verdicts", "read_verdicts",
           "f4_explained_text", "ablations_text", "f4_text", "standing_text",
           "standing_family", "standing_per_run", "STANDING_METRIC", "STANDING_MIN_DIFF",
           "STANDING_REFERENCE", "MODEL_VS_REPLAY",
           "PERSISTENCE_VS_REPLAY", "KALMAN_VS_PERSISTENCE"]

PRIMARY_METRIC = "last_timeout_step"
"""The run metric of the report's verdicts: the real step at which the last timed-out
training episode ended (lower: learns sooner)."""
VERDICT_METRICS = (PRIMARY_METRIC, "timeouts", "timeout_auc")
"""Run metrics tested, each its own Holm family: the primary one, then the number of
timed-out episodes and the area under the timed-out share (mean share over the budget).
All lower is better."""

MODEL_VS_REPLAY = "the model beyond more updates"
PERSISTENCE_VS_REPLAY = "persistence beyond more updates"
KALMAN_VS_PERSISTENCE = "a model at all"
"""Claims of F4 explained that the report reads back (the names of REPORT.md's row)."""

VERDICT_COLUMNS = ["comparison", "claim", "where", "metric", "a", "b", "mean_a", "mean_b",
                   "n_a", "n_b", "test", "p", "p_holm", "family", "effect", "ci_low",
                   "ci_high", "poi", "poi_ci_low", "poi_ci_high", "min_p", "mde", "mde_family",
                   "verdict"]
"""Columns of ``verdicts.csv``: the comparison's label, claim and where (``N = 5``), the
metric, the arms (``study variant``) with their means and runs, the test, raw and
Holm-corrected p (over ``family`` comparisons), the effect (difference of means; a trend's
rho) with its 95 % stratified bootstrap interval, the probability that a run of a is better
than one of b with its interval, the smallest p the exact test can reach at this n, the
smallest detectable shift at 0.05 (``mde``; inf: none) and at Holm's first step 0.05 / m
(``mde_family``), and the verdict (:func:`replication.studies.stats.verdict`)."""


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


def f4_family() -> tuple[Pair | Trend, ...]:
    """The comparisons of F4 explained, in the report's order (one Holm family per metric)."""
    ns = [int(v.name[2:]) for v in STUDIES["planning_steps"].variants if v.name != "N=0"]
    fam: list[Pair | Trend] = []
    for n in ns:
        fam += [Pair(f"Dyna-Q N = {n} against N = 0 (planning against none)", "planning",
                     f"N = {n}", "planning_steps", ("planning_steps", f"N={n}"),
                     ("planning_steps", "N=0")),
                Pair(f"Dyna-Q N = {n} with the model against {n} extra updates on replayed "
                     f"real transitions", MODEL_VS_REPLAY, f"N = {n}", "replay_control",
                     ("planning_steps", f"N={n}"), ("replay_control", f"replay N={n}"))]
    pm = "planning_model"
    fam += [Pair("Kalman-updated model against the untrained one", "the Kalman-updated model",
                 "", pm, (pm, "kalman"), (pm, "untrained")),
            Pair("Kalman-updated model against persistence, N = 5", KALMAN_VS_PERSISTENCE,
                 "N = 5", pm, (pm, "kalman"), (pm, "persistence")),
            Pair("Kalman-updated model against persistence, N = 20", KALMAN_VS_PERSISTENCE,
                 "N = 20", pm, (pm, "kalman N=20"), (pm, "persistence N=20")),
            Pair("Dyna-Q N = 20 planning with persistence against 20 extra updates on "
                 "replayed real transitions", PERSISTENCE_VS_REPLAY, "N = 20", pm,
                 (pm, "persistence N=20"), ("replay_control", "replay N=20")),
            Pair(CENTRAL, "Dyna-Q under the default reward", "",
                 "reward_density", ("reward_density", "dyna default"),
                 ("reward_density", "dqn default")),
            Pair("our DQN against Stable-Baselines3's DQN with the same hyperparameters and "
                 "warm-up states (A25)", "our DQN's code (against Stable-Baselines3's)", "",
                 "peer_dqn", ("peer_dqn", "dqn"), ("peer_dqn", "sb3 dqn"))]
    sparse = (("no_cell_bonus", "without the per-cell bonus"),
              ("no_cell_bonus_small_timeout", "without the bonus, timeout -300"),
              ("no_cell_bonus_short_limit", "without the bonus, 200-step limit"))
    rd = "reward_density"
    fam += [Pair(f"Dyna-Q against DQN {label}", f"Dyna-Q {label}", "", rd, (rd, f"dyna {v}"),
                 (rd, f"dqn {v}")) for v, label in sparse]
    fam += [Trend("rank correlation with N over the planning_steps runs", "more planning steps",
                  "planning_steps"),
            Trend("rank correlation with N over the replay_control runs",
                  "more replayed updates", "replay_control")]
    fam += [Pair(f"DQN {v} against DQN default", f"DQN {label}", "", rd, (rd, f"dqn {v}"),
                 (rd, "dqn default")) for v, label in sparse]
    return tuple(fam)


def _arm(runs: Mapping[str, pd.DataFrame], arm: tuple[str, str], metric: str) -> np.ndarray:
    study, variant = arm
    df = runs.get(study)
    if df is None or metric not in df.columns:
        return np.array([])
    v = df.loc[df["variant"] == variant, metric].to_numpy(dtype=np.float64)
    return v[np.isfinite(v)]


def _family_rows(runs: Mapping[str, pd.DataFrame], metric: str,
                 family: Iterable[Pair | Trend], words: tuple[str, str] = stats.WORDS,
                 min_effect: float = 0.0) -> list[dict[str, object]]:
    """The comparisons of ``family`` whose arms have runs, tested and Holm-corrected."""
    done, samples, meta = [], [], []
    for spec in family:
        if isinstance(spec, Trend):
            df = runs.get(spec.home)
            if df is None or metric not in df.columns or spec.x not in df.columns:
                continue
            c = stats.trend(df[spec.x], df[metric])
            if not np.isfinite(c.p):
                continue
            levels = df.loc[np.isfinite(df[metric].to_numpy(dtype=float)), spec.x].nunique()
            done.append(c)
            samples.append(None)
            meta.append({"comparison": spec.label, "claim": spec.claim,
                         "where": f"{levels} values of N", "a": f"{spec.home} {spec.x}",
                         "b": "", "mean_a": math.nan, "mean_b": math.nan})
            continue
        a, b = _arm(runs, spec.a, metric), _arm(runs, spec.b, metric)
        if a.size == 0 or b.size == 0:
            continue
        done.append(stats.compare(a, b))
        samples.append((a, b))
        meta.append({"comparison": spec.label, "claim": spec.claim, "where": spec.where,
                     "a": " ".join(spec.a), "b": " ".join(spec.b), "mean_a": float(a.mean()),
                     "mean_b": float(b.mean())})
    stats.apply_holm(done, samples=samples, words=words, min_effect=min_effect)
    return [{**m, "metric": metric, **c.as_dict()} for m, c in zip(meta, done, strict=True)]


def verdict_table(runs: Mapping[str, pd.DataFrame],
                  metrics: Iterable[str] = VERDICT_METRICS,
                  family: Iterable[Pair | Trend] | None = None,
                  evaluations: Mapping[str, pd.DataFrame] | None = None) -> pd.DataFrame:
    """Every comparison of the family, per metric, tested, Holm-corrected and judged.

    Args:
        runs: each study's ``runs.csv``, by study name (a missing study or variant drops the
            comparisons that need it from the family).
        metrics: run metrics, one Holm family each.
        family: the comparisons (default :func:`f4_family`).
        evaluations: each study's ``evaluation.csv``, by study name: adds the standing
            family (:func:`standing_family`, metric :data:`STANDING_METRIC`).

    Returns:
        One row per (metric, comparison), columns :data:`VERDICT_COLUMNS` plus ``home``.
    """
    fam = tuple(family) if family is not None else f4_family()
    homes = {s.label: s.home for s in fam}
    rows = [r for m in metrics for r in _family_rows(runs, m, fam)]
    if evaluations:
        per_run = standing_per_run(evaluations)
        sfam = standing_family(per_run)
        homes.update({s.label: s.home for s in sfam})
        rows += _family_rows(per_run, STANDING_METRIC, sfam,
                             (stats.LESS_STANDING, stats.MORE_STANDING), STANDING_MIN_DIFF)
    out = pd.DataFrame(rows, columns=VERDICT_COLUMNS)
    out["home"] = out["comparison"].map(homes)
    return out


STANDING_METRIC = "standing_share"
"""The standing family's measure: each run's mean share of held-out evaluation steps with the
platoon below 0.5 m/s past the lane drop (``evaluation.csv``; higher: more standing)."""
STANDING_MIN_DIFF = 0.01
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
    """Test the family on the studies' ``runs.csv`` (and the standing family on their
    ``evaluation.csv``) and write each study's ``verdicts.csv``.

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

    table = verdict_table(tables("runs.csv"), evaluations=tables("evaluation.csv"))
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


def _detectable(r: pd.Series) -> str:
    if r["test"] == stats.TREND_TEST or not r["verdict"].startswith("not distinguishable"):
        return ""
    if r["mde"] == math.inf or not np.isfinite(r["mde"]):
        return (f"; no difference of any size is detectable at {int(r['n_a'])} vs "
                f"{int(r['n_b'])} (smallest possible p {_p(r['min_p'])})")
    fam = (f", {_num(r['metric'], r['mde_family'])} whatever the rest of the family"
           if np.isfinite(r["mde_family"]) else "")
    return (f"; the smallest difference this design could call: "
            f"{_num(r['metric'], r['mde'])}{fam}")


def _sentence(r: pd.Series) -> str:
    """One comparison: label, means, n, the effect with its interval, test, p, Holm p,
    verdict and what the design could have detected."""
    m = r["metric"]
    name = _UNIT.get(m, (m,))[0]
    if r["test"] == stats.TREND_TEST:
        head = (f"{r['comparison']} ({name}, {r['where']}, {_n(r)}): rho {r['effect']:+.2f} "
                f"[95 % CI {r['ci_low']:+.2f}, {r['ci_high']:+.2f}]")
    else:
        head = _pair_head(r)
    m_fam = int(r["family"])
    return (f"{head}, {r['test']} p {_eq(r['p'])}, Holm p {_eq(r['p_holm'])} over "
            f"{m_fam} comparison{'s' if m_fam != 1 else ''}: {r['verdict']}{_detectable(r)}")


CENTRAL = "Dyna-Q against DQN, default reward"
"""The comparison F4 is about, which row F4 explained and the summary lead with."""


def central_text(source: str | Path | pd.DataFrame, metric: str | None = PRIMARY_METRIC
                 ) -> str | None:
    """F4's own comparison in a line: ``Dyna-Q against DQN, default reward: 3.1k vs 3.4k
    (n = 10 vs 10), difference -0.2k [95 % CI -1.0k, +0.6k], Holm p = 1.00: not
    distinguishable at n = 10``; None without it."""
    t = _table_of(source, metric)
    rows = t[t["comparison"] == CENTRAL] if len(t) else t
    if not len(rows):
        return None
    r = rows.iloc[0]
    return f"{_pair_head(r)}, Holm p {_eq(r['p_holm'])}: {r['verdict']}"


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


def f4_explained_text(source: str | Path | pd.DataFrame,
                      metric: str = PRIMARY_METRIC) -> ReportText | None:
    """The content of REPORT.md's row "F4 explained" from the verdict tables.

    Args:
        source: the studies folder (``data/results/studies/``) or a verdict table.
        metric: the family the row's verdicts rest on.

    Returns:
        ``headline``: which ingredients make learning faster or slower under
        :func:`replication.studies.stats.verdict`, or that none is distinguishable at the
        design's n; ``body``: one sentence per comparison (:func:`_sentence`). None without
        verdicts.
    """
    t = _table_of(source, metric)
    if t.empty:
        return None
    faster, slower = t[t["verdict"] == stats.FASTER], t[t["verdict"] == stats.SLOWER]
    rest = t[~t["verdict"].isin([stats.FASTER, stats.SLOWER])]
    m = int(t["family"].max())
    ns = sorted({int(n) for n in pd.concat([t["n_a"][t["n_b"] > 0], t["n_b"][t["n_b"] > 0]])})
    seeds = f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
    parts = []
    if len(faster):
        parts.append("faster with " + ", ".join(_grouped(faster)))
    if len(slower):
        parts.append("slower with " + ", ".join(_grouped(slower)))
    if parts:
        if len(rest):
            parts.append(f"the other {len(rest)} comparisons not distinguishable")
        headline = "; ".join(parts) + f" (Holm over {m} comparisons)"
    else:
        headline = (f"no ingredient is distinguishable from its control at n = {seeds} seeds "
                    f"(Holm over {m} comparisons)")
    small = sorted({float(p) for p in t["min_p"] if np.isfinite(p)})
    if small and small[0] >= stats.ALPHA:
        headline += (f"; at n = {seeds} an exact test cannot reach p < {stats.ALPHA:g} "
                     f"(smallest possible p {_p(small[0])})")
    return ReportText(headline, [_sentence(r) for _, r in t.iterrows()])


def ablations_text(source: str | Path | pd.DataFrame,
                   metrics: Iterable[str] = VERDICT_METRICS) -> ReportText | None:
    """The verdicts part of REPORT.md's section "Ablations": a headline and a markdown table,
    one row per (metric, comparison).

    Args:
        source: the studies folder or a verdict table (all metrics).
        metrics: the families shown, in order.

    Returns:
        ``headline``: how many comparisons of each family are faster or slower and the rule;
        ``body``: markdown lines (header, rule, rows: comparison, metric, n, test, p, Holm p,
        difference with its 95 % interval, probability of improvement with its interval,
        smallest detectable difference, verdict). None without verdicts.
    """
    t = _table_of(source, None)
    t = t[t["metric"].isin(list(metrics))]
    if t.empty:
        return None
    counts = []
    for metric, g in t.groupby("metric", sort=False):
        hits = int(g["verdict"].isin([stats.FASTER, stats.SLOWER]).sum())
        counts.append(f"{_UNIT.get(metric, (metric,))[0]}: {hits} of {len(g)}")
    headline = ("comparisons with a verdict (faster or slower) per measure, each measure its "
                "own Holm family: " + "; ".join(counts) + ". Rule: " + stats.VERDICT_RULE)
    body = ["| comparison | measure | n | test | p | Holm p (family) | difference [95 % CI] "
            "| P(a better) [95 % CI] | smallest detectable | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in t.iterrows():
        m = r["metric"]
        trend = r["test"] == stats.TREND_TEST
        diff = (f"rho {r['effect']:+.2f} [{r['ci_low']:+.2f}, {r['ci_high']:+.2f}]" if trend
                else f"{_num(m, r['effect'], True)} [{_num(m, r['ci_low'], True)}, "
                     f"{_num(m, r['ci_high'], True)}]")
        poi = ("" if trend else
               f"{r['poi']:.2f} [{r['poi_ci_low']:.2f}, {r['poi_ci_high']:.2f}]")
        mde = ("" if trend else "none" if r["mde"] == math.inf else _num(m, r["mde"]))
        body.append(f"| {r['comparison']} | {_UNIT.get(m, (m,))[0]} | {_n(r)[4:]} | "
                    f"{r['test']} | {_p(r['p'])} | {_p(r['p_holm'])} ({int(r['family'])}) | "
                    f"{diff} | {poi} | {mde} | {r['verdict']} |")
    return ReportText(headline, body)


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
    parts = ([f"stands more: {', '.join(more)}"] if more else []) + (
        [f"stands less: {', '.join(less)}"] if less else [])
    m = int(t["family"].max())
    headline = ("; ".join(parts) if parts else
                "no variant is distinguishable from its study's reference") + (
        f" (Holm over {m} comparisons, at least {100 * STANDING_MIN_DIFF:g} percentage point)")
    return ReportText(headline, [_sentence(r) for _, r in t.iterrows()])
