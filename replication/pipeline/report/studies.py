"""The rows of the studies (``data/results/studies/``): which ingredient makes an agent stop
timing out sooner (F4 explained, from the studies' exact tests), and how much the studies'
policies stand past the lane drop (B-standing in the studies).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context, Row, _paper
from replication.pipeline.report.text import (
    _finite,
    clip,
)
from replication.pipeline.verdicts import (
    KALMAN_VS_PERSISTENCE,
    MODEL_VS_REPLAY,
    PERSISTENCE_VS_REPLAY,
    STANDING_MIN_DIFF,
)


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


def primary_sentence(ctx: Context) -> str | None:
    """The pre-registered primary result in one sentence (its test, n, power and equivalence
    bounds, ``f4_primary/primary.csv``), or, before its fresh seeds are trained, the same
    analysis on the exploratory seeds said to be that; None without either."""
    from replication.pipeline import verdicts as vd

    t = vd.read_primary(ctx.art.studies)
    text = vd.primary_text(t, "confirmatory")
    if text is not None:
        return "Primary (pre-registered, docs/studies.md): " + text
    text = vd.primary_text(t, "exploratory")
    if text is not None:
        return ("Primary (pre-registered, docs/studies.md): its fresh seeds are not trained "
                "yet; " + text)
    return None


def row_f4_studies(ctx: Context) -> Row | None:
    """F4 explained, from the pre-registered plan (issue 36): the primary result first (its
    test, n, power, equivalence bounds), then each study's family of secondary questions
    with its own Holm correction, the implementation check apart.

    Every verdict is :func:`replication.studies.stats.verdict` of an exact permutation test
    on the last timeout censored at the budget (the studies' ``verdicts.csv``, written by
    :mod:`replication.pipeline.verdicts`).
    """
    from replication.pipeline import verdicts as vd
    from replication.studies.stats import FASTER, SLOWER, VERDICT_RULE

    found = {n: _study(ctx, n) for n in ("planning_steps", "replay_control", "planning_model",
                                          "reward_density", "peer_dqn")}
    table = vd.read_verdicts(ctx.art.studies, vd.PRIMARY_METRIC)
    text = vd.f4_explained_text(table)
    primary = primary_sentence(ctx)
    if text is None and primary is None:
        return None
    claims = ([] if text is None else
              [(str(r["claim"]), r["where"] if isinstance(r["where"], str)
                and r["where"].startswith("N = ") else "", r["verdict"])
               for _, r in table.iterrows()])
    holds = [(c, w) for c, w, v in claims if v == FASTER]
    fails = [(c, w) for c, w, v in claims if v not in (FASTER, SLOWER)]
    budget, steps = "", float("inf")
    specs = sorted(ctx.art.studies.glob("*/study.json"))
    if specs:
        steps = float(json.loads(specs[0].read_text())["budget"])
        budget = f" (studies of {steps / 1000:.0f}k real steps)"
    n_f = sum(v == FASTER for *_, v in claims)
    n_s = sum(v == SLOWER for *_, v in claims)
    pr = vd.read_primary(ctx.art.studies)
    conf = pr[pr["set"] == "confirmatory"] if len(pr) else pr
    lead = (f"primary test: {conf.iloc[0]['verdict']} (n = {int(conf.iloc[0]['n_a'])} vs "
            f"{int(conf.iloc[0]['n_b'])}, pre-registered)" if len(conf) else
            "primary test: fresh seeds not trained yet")
    body = ([primary] if primary else []) + (
        ["secondary questions, one Holm family per study (the plan's), on the exploratory "
         "seeds: " + " || ".join(text.body)] if text else [])
    figure = (ctx.figure("study_f4_primary_survival")
              if (ctx.art.figures / "study_f4_primary_survival.png").exists()
              else ctx.figure("study_planning_steps"))
    return Row(id="F4 explained", paper=_paper("F4"),
               ours="real steps until the last timed-out episode, a time-to-event censored "
                    "at the budget" + budget + ": " + "; ".join(body),
               verdict=lead + ("; " + text.headline if text else ""),
               headline=lead + f"; of {len(claims)} secondary comparisons{budget}: {n_f} "
                               f"faster with the ingredient, {n_s} slower, "
                               f"{len(claims) - n_f - n_s} without a verdict (exact tests, "
                               f"Holm per family)",
               short=clip(lead, 200),
               rule="the primary hypothesis (Dyna-Q N = 5 stops timing out earlier than DQN) "
                    "by its pre-registered one-sided exact permutation test at 0.05 on fresh "
                    "seeds; the secondary questions by: " + VERDICT_RULE,
               rests_on="A4, A5, A21, A24, A25, A26, A27, A-36, docs/studies.md",
               figure=figure,
               why=_f4_why(ctx, found, bool(holds), steps) + _content_why(holds, fails)
               + _replay_why(ctx) + _policy_why(ctx, found.get("reward_density")))


def _replay_why(ctx: Context) -> str:
    """``; 20 replayed updates per real step break learning: ...`` (measured), or empty."""
    from replication.pipeline import verdicts as vd

    path = ctx.art.studies / "replay_control" / "runs.csv"
    if not path.exists():
        return ""
    text = vd.replay_breaks_text(pd.read_csv(path))
    return f"; {text}" if text else ""


def _runs(ctx: Context, name: str) -> pd.DataFrame | None:
    """A study's ``runs.csv``, if it ran."""
    path = ctx.art.studies / name / "runs.csv"
    return pd.read_csv(path) if path.exists() and path.stat().st_size > 1 else None


def _censored_share(runs: pd.DataFrame | None, variant: str) -> tuple[int, int]:
    """(censored runs, runs) of a variant (the last timeout in the last tenth of the budget)."""
    from replication.studies.survival import censor

    if runs is None or "steps" not in runs.columns:
        return (0, 0)
    sub = runs[runs["variant"] == variant]
    if sub.empty:
        return (0, 0)
    _, event = censor(sub[STUDY_METRIC].to_numpy(dtype=float),
                      sub["steps"].to_numpy(dtype=float))
    return (int((~event).sum()), len(sub))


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


def _f4_why(ctx: Context, found: dict[str, pd.DataFrame | None], holds: bool,
            budget: float) -> str:
    """Which variants stop timing out within the budget, and how soon (measured); where more
    than half a variant's runs are censored it "did not stop timing out within the budget"
    (no mean is given for it)."""
    from replication.studies.plan import MOSTLY_CENSORED

    rows, never = [], []
    for name, df in found.items():
        if df is None:
            continue
        runs = _runs(ctx, name)
        for v, r in df.iterrows():
            if not np.isfinite(r[f"{STUDY_METRIC}_mean"]):
                continue
            c, n = _censored_share(runs, str(v))
            if n and c / n > MOSTLY_CENSORED:
                never.append((f"{name} {v}", r, c, n))
            else:
                rows.append((f"{name} {v}", r))
    if not rows and not never:
        return ""
    parts = []
    if rows:
        parts.append(f"every {'other ' if never else ''}variant has its last timeout by "
                     f"{max(r[f'{STUDY_METRIC}_mean'] for _, r in rows) / 1000:.1f}k real "
                     f"steps (mean over seeds)")
    if never:
        parts.append("did not stop timing out within the budget (runs censored; timed-out "
                     "share of the episodes in the first 20k steps, then in the last tenth): "
                     + ", ".join(f"{n} ({c} of {k} runs{_timeout_shares(r, ', ')})"
                                 for n, r, c, k in never))
    txt = "; ".join(parts)
    peer = found.get("peer_dqn")
    if peer is not None and "sb3 dqn" in peer.index:
        r = peer.loc["sb3 dqn"]
        m = r[f"{STUDY_METRIC}_mean"]
        if np.isfinite(m) and m < STUDY_NEVER * budget:
            txt += (f"; Stable-Baselines3's DQN with the same hyperparameters has its last "
                    f"timeout at {_speed(r)}: a DQN still unstable at 100k is a property of "
                    f"neither implementation on this road")
    gap = _largest_gap(found.get("reward_density"), _runs(ctx, "reward_density"))
    if gap:
        txt += (f"; the largest lead of Dyna-Q over DQN under any reward where both arms stop "
                f"timing out within the budget: {gap}, against the paper's ~20k for Dyna-Q "
                f"and > 100k for DQN")
    if not holds:
        txt += ("; so the paper's gap between Dyna-Q (~20k) and DQN (> 100k) does not appear "
                "under any of these choices")
    return txt


def _timeout_shares(r: pd.Series, sep: str = " (") -> str:
    """`` (5 %, then 12 %)``: a variant's timed-out shares early and at the end of training
    (a variant that learns and then relapses has the second above the first); empty if the
    summary lacks them. ``sep`` ", " gives ``, 5 %, then 12 %`` (inside other brackets)."""
    early, final = r.get("early_timeout_share_mean"), r.get("final_timeout_share_mean")
    if early is None or final is None or not (np.isfinite(early) and np.isfinite(final)):
        return ""
    body = f"{100 * early:.0f} %, then {100 * final:.0f} %"
    return f"{sep}{body})" if sep == " (" else f"{sep}{body}"


def _largest_gap(rd: pd.DataFrame | None, runs: pd.DataFrame | None = None) -> str:
    """``2.6k vs 3.7k (default)``: the reward under which DQN's mean last timeout exceeds
    Dyna-Q's the most, among those where neither arm is mostly censored (two arms at the
    budget measure the budget, not a lead); empty if it does under none."""
    from replication.studies.plan import MOSTLY_CENSORED

    if rd is None:
        return ""
    best, where = 0.0, ""
    for v in rd.index:
        if not v.startswith("dyna ") or f"dqn {v[5:]}" not in rd.index:
            continue
        if any(n and c / n > MOSTLY_CENSORED for c, n in
               (_censored_share(runs, v), _censored_share(runs, f"dqn {v[5:]}"))):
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
    from replication.studies.stats import BELOW_THRESHOLD, LESS_STANDING, MORE_STANDING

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
    below = int((table["verdict"] == BELOW_THRESHOLD).sum()) if text else 0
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
                    f"{100 * STANDING_MIN_DIFF:g} percentage point(s); a Holm-significant "
                    f"difference smaller than that is '{BELOW_THRESHOLD}', one with Holm p "
                    f">= 0.05 'not distinguishable'",
               rests_on="A19, A27, docs/studies.md",
               headline=f"most: {top[0]} {_share(top[1])} of the steps past the drop",
               short=(f"{more} variant(s) stand more, {less} less than their "
                      f"study's reference, {below} {BELOW_THRESHOLD} (exact tests, Holm)"),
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
