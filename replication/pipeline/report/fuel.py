"""The rows of the controllers' outcome on the held-out states: the episode's reward
(R-reward) and fuel (R-fuel, against the references, decomposed into length and rate, by
convention, on the training states) and the fuel rate over the episode (F5).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context, Row, _paper, _value
from replication.pipeline.report.text import (
    _LABELS,
    _change,
    _ci,
    _finite,
    _fmt,
    _less,
    _methods,
    _per_method,
    _words,
)

FUEL_TOLERANCE_PP = 5.0
"""R-fuel agrees if within this many percentage points of the paper's reduction."""


F5_SHARE = 0.9
"""F5 agrees if Dyna-Q's rate is below Krauss's at this share of the common steps."""


F5_RUNNING = 0.5
"""F5 compares the steps at which at least this share of the episodes still run."""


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

    def split(r: dict[str, Any]) -> str:  # the columns are F - F_K: written as the saving
        return (f"{-r['dfuel_mean']:+.1f} L = length {-r['dfuel_length_mean']:+.1f} "
                f"[{-r['dfuel_length_ci_high']:+.1f}, {-r['dfuel_length_ci_low']:+.1f}] + rate "
                f"{-r['dfuel_rate_mean']:+.1f} [{-r['dfuel_rate_ci_high']:+.1f}, "
                f"{-r['dfuel_rate_ci_low']:+.1f}]")

    parts = [f"{_LABELS[m]} {split(r)}" for m, r in _methods(ctx)
             if _finite(r, "dfuel_length_mean") and _finite(r, "dfuel_length_ci_low")]
    length_led = abs(dy["dfuel_length_mean"]) >= abs(dy["dfuel_rate_mean"])
    kr = ctx.method("evaluation_summary", "krauss")
    return Row(id="R-fuel decomposed", paper="(not in the paper)",
               ours="mean episode fuel saved against Krauss (positive = better), F_K - F = "
                    "(S_K - S) r_K + S (r_K - r), with 95 % intervals: " + "; ".join(parts)
                    + f"; Krauss times out in {100 * kr['timed_out_mean']:.0f} % of the states",
               verdict=("mostly the episode's length" if length_led else "mostly the rate"),
               figure=ctx.figure("fuel_decomposition"),
               headline=f"Dyna-Q saves {split(dy)} L",
               rule="the larger in size of the two parts of Dyna-Q's saving",
               rests_on="A3, A16",
               why="the rate k(v) moves little between controllers; the length (and every "
                   "Krauss timeout, a whole time limit of fuel) moves the total")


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
               ours="Dyna-Q's mean fuel against Krauss: "
                    + _change(dy_t, "fuel_reduction_of_means_pct")
                    + " (mean of the per-episode reductions, positive = less fuel: "
                    + _fmt(dy_t["fuel_reduction_pct_mean"], dy_t["fuel_reduction_pct_std"], 1)
                    + f" %); reward {_fmt(dy_t['reward_mean'])} vs "
                      f"{_fmt(kr_t['reward_mean'])}",
               verdict="see A13", short="see A13",
               headline="Dyna-Q " + _change(dy_t, "fuel_reduction_of_means_pct"),
               rule="the same policies on the warm-up states they trained on",
               rests_on="A13")


def _rate_words(dy: dict[str, Any]) -> str:
    """Dyna-Q's paired mean k(v) rate against Krauss's in words: ``0.0090 L/s less [...]``."""
    return _words(dy["fuel_rate_mean_diff"], dy["fuel_rate_mean_diff_ci_low"],
                  dy["fuel_rate_mean_diff_ci_high"], "L/s", 4)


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
                 f"{kr['fuel_rate_mean_mean']:.4f} L/s, paired: "
                 + _rate_words(dy))
    why = ""
    if _finite(dy, "fuel_rate_mean_diff"):
        rel = 100 * dy["fuel_rate_mean_diff"] / kr["fuel_rate_mean_mean"]
        why = (f"k(v) lies between 0.99 and 1.49 L/s, so the rate moves little: Dyna-Q's mean "
               f"rate is {abs(rel):.1f} % {'below' if rel <= 0 else 'above'} Krauss's, and the "
               f"totals differ through the episode's length (R-fuel decomposed)")
    return Row(id="F5", paper=_paper("F5"), why=why,
               ours=f"below at {100 * share:.0f} % of the steps at which at least {half} "
                    f"of the episodes of both still run{extra}",
               verdict="agree" if share >= F5_SHARE else "differ",
               headline=f"Dyna-Q's rate below Krauss's at {100 * share:.0f} % of the steps"
                        + (f"; mean rate {_rate_words(dy)}"
                           if _finite(dy, "fuel_rate_mean_diff") else ""),
               rule=f"agree if below at >= {100 * F5_SHARE:.0f} % of the common steps",
               rests_on="A3", figure=ctx.figure("fuel_rate"))


WHY: dict[str, dict[str, str]] = {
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
}
"""The rows' interpretations by row id and key (``why_key``, else by the verdict),
used where a row gives no measured ``why`` (:func:`replication.pipeline.report.render._why`)."""


WHY_LITERAL: dict[str, dict[str, str]] = {
    "R-fuel": {
        "zero": "on the literal road nothing congests (A11): both controllers drive near the "
                "speed limit and there is no fuel to save",
        "zero_timeout": "on the literal road nothing congests (A11): both controllers drive "
                        "near the speed limit and there is no fuel to save"},
    "R-reward": {
        "differ": "on the literal road nothing congests (A11): the learned policy and SUMO's "
                  "car-following drive alike"},
}
"""Interpretations that replace those of :data:`WHY` on the literal (``paper``) variant."""
