"""The replication report: one row per number of READING.md, paper against this run.

:func:`build_report` only reads the small result tables the notebooks wrote under
``data/results/<profile>/``; every number in the report is computed from them here, and
every verdict follows a rule stated in the row.
"""

from __future__ import annotations

import json
import platform
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.profiles import Profile, get_profile

__all__ = ["build_report", "provenance"]


def _read(folder: Path, name: str) -> pd.DataFrame | None:
    path = folder / name
    return pd.read_csv(path) if path.exists() else None


def provenance(profile: str, wall_time_s: float | None = None) -> dict[str, str]:
    """Commit, date, profile, machine and wall time of this run."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                                capture_output=True, text=True).stdout.strip()
        # the code and notebooks only: the run itself rewrites figures/, data/ and REPORT.md
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                "replication", "notebooks", ":!notebooks/executed",
                                "pyproject.toml"],
                               cwd=root, check=True, capture_output=True, text=True).stdout
        commit += " (with uncommitted changes to the code)" if dirty.strip() else ""
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    import os

    return {"commit": commit, "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "profile": profile,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores reported, "
                       f"Python {platform.python_version()}, {platform.system()}",
            "wall time of the notebooks": "unknown" if wall_time_s is None
            else f"{wall_time_s / 60:.1f} min (their last runs)"}


def _fmt(mean: float, std: float | None = None, digits: int = 2, unit: str = "") -> str:
    if mean is None or (isinstance(mean, float) and np.isnan(mean)):
        return "n/a"
    s = f"{mean:.{digits}f}"
    if std is not None and np.isfinite(std):
        s += f" ± {std:.{digits}f}"
    return s + (f" {unit}" if unit else "")


def _method_row(summary: pd.DataFrame | None, method: str) -> dict[str, Any] | None:
    if summary is None:
        return None
    rows = summary[summary["method"] == method]
    return None if rows.empty else rows.iloc[0].to_dict()


def _ci(row: dict[str, Any], key: str) -> str:
    lo, hi = row.get(f"{key}_ci_low", float("nan")), row.get(f"{key}_ci_high", float("nan"))
    return "" if not np.isfinite(lo) else f" [95 % CI {lo:.1f}, {hi:.1f}]"


def _less(pct: float) -> str:
    """``9.3 % less`` for a saving, ``14.5 % more`` for a loss."""
    if pct is None or not np.isfinite(pct):
        return "n/a"
    return f"{pct:.1f} % less" if pct >= 0 else f"{-pct:.1f} % more"


def _seed_details(ep: pd.DataFrame | None, method: str = "dyna") -> str:
    """Per-seed reduction of the mean fuel and the baseline's timeouts, from the episodes."""
    if ep is None or "fuel_baseline" not in ep:
        return ""
    g = ep[ep["controller"].str.match(rf"{method}-seed\d+$")]
    if g.empty:
        return ""
    per = g.groupby("controller").apply(
        lambda d: 100 * (1 - d["fuel"].mean() / d["fuel_baseline"].mean()), include_groups=False)
    txt = "; per seed " + ", ".join(f"{v:.1f}" for v in per) + " %"
    kr = ep[ep["controller"] == "krauss"]
    if not kr.empty and "timed_out" in kr:
        txt += (f"; Krauss timed out in {int(kr['timed_out'].astype(bool).sum())} of "
                f"{len(kr)} episodes")
    return txt


def _fuel_row(dy: dict[str, Any], kr: dict[str, Any], dq: dict[str, Any] | None,
              paper: float = 10.11, details: str = "") -> dict[str, str]:
    """Row R-fuel: the paper's 1 - 395.60 / 440.12 against ours under both definitions (A16)."""
    red = dy.get("fuel_reduction_of_means_pct", float("nan"))
    lo = dy.get("fuel_reduction_of_means_pct_ci_low", float("nan"))
    hi = dy.get("fuel_reduction_of_means_pct_ci_high", float("nan"))
    median = _fmt(dy.get("fuel_reduction_pct_median", float("nan")), None, 1)
    txt = (f"Dyna-Q {_fmt(dy['fuel_mean'], dy['fuel_std'], 1)} L vs Krauss "
           f"{_fmt(kr['fuel_mean'], kr['fuel_std'], 1)} L: {_less(red)}"
           f"{_ci(dy, 'fuel_reduction_of_means_pct')}{details}; mean of the per-episode "
           f"reductions {_fmt(dy['fuel_reduction_pct_mean'], dy['fuel_reduction_pct_std'], 1)} %"
           f"{_ci(dy, 'fuel_reduction_pct')}, median {median} %")
    if dq:
        txt += (f"; DQN {_less(dq.get('fuel_reduction_of_means_pct', float('nan')))}"
                f"{_ci(dq, 'fuel_reduction_of_means_pct')}")
    significant = bool(np.isfinite(lo) and lo > 0.0)
    if abs(red - paper) <= 5.0 and significant:
        verdict, key = "agree", "agree"
    elif significant and lo <= paper <= hi:
        verdict, key = "differ in size (the paper's value is inside our 95 % interval)", "size"
    elif not significant and np.isfinite(lo):
        verdict = "differ (no reduction distinguishable from 0)"
        key = "zero_timeout" if kr.get("timed_out_mean", 0.0) > 0 else "zero"
    else:
        verdict, key = "differ", "differ"
    return {"id": "R-fuel", "paper": "395.60 L vs 440.12 L, 10.11 % less", "ours": txt,
            "verdict": verdict, "why_key": key,
            "rule": "reduction of the mean fuel (the paper's arithmetic, A16); agree if within "
                    "±5 percentage points of 10.11 % and its 95 % paired bootstrap interval "
                    "excludes 0",
            "rests on": "A3 (fuel total), A11 (calibration), A16 (definition)", "figure": ""}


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
                       "starts at 1k): our reward is dense (a bonus at every cell boundary and "
                       "a fuel cost every step, A4), which probably makes driving on easy to "
                       "value for DQN too; the paper's constants, network and C, N are "
                       "unknown (A5)",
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


def _why(row: dict[str, str], literal: bool = False) -> str:
    texts = {**_WHY.get(row["id"], {}), **(_WHY_LITERAL.get(row["id"], {}) if literal else {})}
    if row["verdict"].startswith("not "):  # not run, not testable at this budget
        return "this run's budget or tables do not allow the comparison"
    key = row.get("why_key") or ("agree" if row["verdict"] == "agree" else "differ")
    return texts.get(key, texts.get("differ", ""))


def _figure(p: Profile, name: str) -> str:
    """The figure's path as :func:`replication.experiments.figures_dir` places it."""
    return f"figures/{name}" if p.key == "paper" else f"figures/{p.key}/{name}"


def _rows(folder: Path, profile: Profile | str) -> list[dict[str, str]]:
    p = get_profile(profile) if isinstance(profile, str) else profile
    rows: list[dict[str, str]] = []
    t1 = _read(folder, "table1_policy.csv")
    t1_src = "the Dyna-Q policies' evaluation episodes"
    if t1 is None:
        t1, t1_src = _read(folder, "table1_krauss.csv"), "the Krauss-driven platoon"
    for qid, quantity, paper, unit, paper_rel in (("T1-density", "Density", 0.12, "veh/cell",
                                                    "0.6 %"),
                                                   ("T1-speed", "Speed", 1.5, "m/s", "10 %")):
        if t1 is None:
            rows.append({"id": qid, "paper": f"{paper} {unit} ({paper_rel})", "ours": "not run",
                         "verdict": "not run", "rule": "", "rests on": "A7, M5", "figure": ""})
            continue
        r = t1[t1["quantity"] == quantity].iloc[0]
        ours = r["kalman_abs"]
        verdict = "agree" if abs(ours - paper) <= 0.5 * paper else "differ"
        rows.append({
            "id": qid, "paper": f"{paper} {unit} ({paper_rel})",
            "ours": f"{ours:.3f} {unit} ({100 * r['kalman_rel_max']:.1f} % of R0/V0; "
                    f"untrained {r['untrained_abs']:.3f}), on {t1_src}",
            "verdict": verdict, "rule": "agree if within ±50 % of the paper's value",
            "why_key": "" if verdict == "agree" or qid != "T1-speed"
            else ("lower" if ours < paper else "higher"),
            "rests on": "A7, M4-M7, docs/validation.md", "figure": ""})
    err = _read(folder, "errors_policy.csv")
    if err is None:
        err = _read(folder, "errors_krauss.csv")
    if err is not None:
        per_step = err.groupby(["params", "step"])["speed_abs"].mean().unstack(0)
        kal_max = float(per_step["kalman"].max())
        unt_min = float(per_step["untrained"].min())
        unt_max = float(per_step["untrained"].max())
        ok = kal_max < 1.5 and unt_min > 2.0
        rows.append({"id": "F3", "paper": "Kalman < 1.5 m/s throughout; untrained > 2 m/s, "
                                          "peaks > 4 m/s",
                     "ours": f"Kalman max {kal_max:.2f} m/s; untrained {unt_min:.2f}-"
                             f"{unt_max:.2f} m/s",
                     "verdict": "agree" if ok else "differ",
                     "rule": "agree if Kalman max < 1.5 and untrained min > 2 m/s",
                     "rests on": "M5", "figure": _figure(p, "fig3_speed_error.png")})
    summ = _read(folder, "evaluation_summary.csv")
    ep = _read(folder, "evaluation_episodes.csv")
    tr = _read(folder, "training_summary.csv")
    if tr is not None:
        parts, free = [], {}
        for algo in ("dyna", "dqn"):
            g = tr[tr["algo"] == algo]
            if g.empty:
                continue
            steps = g["timeout_free_step"].to_numpy(dtype=float)
            free[algo] = steps
            txt = ", ".join("never" if np.isnan(s) else f"{s / 1000:.1f}k" for s in steps)
            early = ""
            if "early_timeout_share" in g:
                early = (f", {100 * g['early_timeout_share'].mean():.0f} % of its episodes in "
                         f"the first 20k steps timed out (mean reward "
                         f"{g['early_reward'].mean():.0f})")
            parts.append(f"{algo}: timeout-free from {txt}{early}")
        budget = f"budget {p.train_steps / 1000:.0f}k steps x {len(p.seeds)} seeds"
        dyna_ok = "dyna" in free and bool(np.all(free["dyna"] <= 30_000))
        dqn = free.get("dqn", np.array([]))
        dqn_fails = bool(np.any(np.isnan(dqn) | (dqn > 100_000))) if dqn.size else False
        dqn_fast = bool(dqn.size and np.all(dqn <= 30_000))
        if p.train_steps < 20_000:
            verdict = "not testable at this budget"
        elif dyna_ok and dqn_fails and p.train_steps >= 100_000:
            verdict = "agree"
        elif dyna_ok and dqn_fast:
            verdict = "differ (Dyna-Q as claimed, but DQN learns as fast)"
        else:
            verdict = "differ"
        rnd = _method_row(summ, "random")
        why_key = ""
        if rnd and "timed_out_mean" in rnd and verdict.startswith("differ"):
            why_key = "differ_hard" if rnd["timed_out_mean"] >= 0.5 else "differ_easy"
        if rnd and "timed_out_mean" in rnd:
            parts.append(f"a uniformly random policy times out in "
                         f"{100 * rnd['timed_out_mean']:.0f} % of the {int(rnd['n'])} held-out "
                         f"episodes (mean reward {rnd['reward_mean']:.0f})")
        rows.append({"id": "F4", "paper": "Dyna-Q stops timing out by ~20k steps; DQN not "
                                          "stable within 100k (200k x 3 seeds)",
                     "ours": "; ".join(parts) + f" ({budget})", "verdict": verdict,
                     "why_key": why_key,
                     "rule": "agree if every Dyna-Q seed is timeout-free by 30k and some DQN "
                             "seed is not by 100k (needs a budget >= 100k)",
                     "rests on": "A4, A5, docs/assumptions.md (agents)",
                     "figure": _figure(p, "fig4_learning_curves.png")})
    kr, dy = _method_row(summ, "krauss"), _method_row(summ, "dyna")
    dq = _method_row(summ, "dqn")
    if kr and dy:
        better = dy["reward_mean"] > kr["reward_mean"]
        mean_only = better and dy.get("reward_median", 0.0) < kr.get("reward_median", 0.0)
        dqn_txt = (f"; DQN {_fmt(dq['reward_mean'], dq['reward_std'])}" if dq else "")
        rows.append({"id": "R-reward", "paper": "Dyna-Q -496.07 vs Krauss -1052.04",
                     "ours": f"Dyna-Q {_fmt(dy['reward_mean'], dy['reward_std'])} vs Krauss "
                             f"{_fmt(kr['reward_mean'], kr['reward_std'])}{dqn_txt} "
                             f"(mean ± std over {int(dy['n'])} policy-episodes and "
                             f"{int(kr['n'])} Krauss episodes; medians "
                             f"{_fmt(dy.get('reward_median', float('nan')))} vs "
                             f"{_fmt(kr.get('reward_median', float('nan')))})",
                     "verdict": ("differ" if not better else
                                 "agree by the mean, not by the median" if mean_only
                                 else "agree"),
                     "why_key": "mean_only" if mean_only else "",
                     "rule": "agree if Dyna-Q's mean reward is above Krauss's (the constants "
                             "of the reward are not the paper's, so magnitudes differ)",
                     "rests on": "A3, A4", "figure": ""})
        rows.append(_fuel_row(dy, kr, dq,
                              details=_seed_details(ep)))
        modes = [c[len("reduction_pct_"):-len("_mean")] for c in summ.columns
                 if c.startswith("reduction_pct_") and c.endswith("_mean")]
        if modes:
            rows.append({"id": "R-fuel by convention", "paper": "10.11 % (convention unstated)",
                         "ours": "; ".join(
                             f"{m}: " + _fmt(100 * (1 - dy[f"fuel_{m}_mean"]
                                                    / kr[f"fuel_{m}_mean"]), None, 1)
                             + " % (per-episode mean " + _fmt(dy[f"reduction_pct_{m}_mean"],
                                                               dy[f"reduction_pct_{m}_std"], 1)
                             + " %)" for m in modes if f"fuel_{m}_mean" in dy),
                         "verdict": "see A3", "rule": "the same episodes, fuel summed under "
                                                      "each fuel_mode; reduction of the mean "
                                                      "fuel (A16)",
                         "rests on": "A3", "figure": ""})
    tst = _read(folder, "evaluation_summary_trainstates.csv")
    kr_t, dy_t = _method_row(tst, "krauss"), _method_row(tst, "dyna")
    if kr_t and dy_t:
        rows.append({"id": "R-fuel on training states", "paper": "10.11 % (states unstated)",
                     "ours": "Dyna-Q's reduction of the mean fuel against Krauss "
                             + _fmt(dy_t.get("fuel_reduction_of_means_pct", float("nan")),
                                    None, 1) + " %"
                             + _ci(dy_t, "fuel_reduction_of_means_pct")
                             + " (negative: more fuel; mean of the per-episode reductions "
                             + _fmt(dy_t["fuel_reduction_pct_mean"],
                                    dy_t["fuel_reduction_pct_std"], 1)
                             + f" %); reward {_fmt(dy_t['reward_mean'])} vs "
                               f"{_fmt(kr_t['reward_mean'])}",
                     "verdict": "see A13", "rule": "the same policies on the warm-up states "
                                                   "they trained on",
                     "rests on": "A13", "figure": ""})
    fr = _read(folder, "fuel_rate.csv")
    if fr is not None and {"krauss", "dyna"} <= set(fr["method"]):
        def running(method: str) -> pd.Series:  # steps where >= half of the episodes run
            g = fr[fr["method"] == method].set_index("step")
            return g.loc[g["count"] >= 0.5 * g["count"].max(), "mean"]

        a, b = running("krauss"), running("dyna")
        common = a.index.intersection(b.index)
        share = float((b[common] < a[common]).mean()) if len(common) else float("nan")
        rows.append({"id": "F5", "paper": "Dyna-Q's fuel rate below Krauss's throughout",
                     "ours": f"below at {100 * share:.0f} % of the steps at which at least half "
                             f"of the episodes of both still run",
                     "verdict": "agree" if share >= 0.9 else "differ",
                     "rule": "agree if below at >= 90 % of the common steps",
                     "rests on": "A3", "figure": _figure(p, "fig5_fuel_rate.png")})
    if ep is not None:
        ep = ep.assign(method=ep["controller"].str.replace(r"-seed\d+$", "", regex=True))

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
        rows.append({"id": "F6", "paper": "Krauss: cells 4-7 > 10 veh/cell for 65 % of the time,"
                                          " peak ~17; Dyna-Q: cells 6-7 for 30 %, peak ~14",
                     "ours": cong("krauss") + "; " + cong("dyna"),
                     "verdict": "agree" if ok else "differ",
                     "rule": "agree if Dyna-Q's congestion is shorter and its peak not higher",
                     "rests on": "A2, A11", "figure": _figure(p, "fig6_density.png")})
    return rows


def build_report(profile: Profile | str, results: Path, out: Path | None = None,
                 wall_time_s: float | None = None) -> str:
    """Render the report as markdown from ``results`` (``data/results/<profile>``).

    Args:
        profile: the profile the results come from.
        results: folder of the result tables.
        out: file to write the markdown to (atomically), if given.
        wall_time_s: total wall time of the run, for the provenance.

    Returns:
        The markdown text.
    """
    from replication.io import atomic_write_json, atomic_write_text

    p = get_profile(profile) if isinstance(profile, str) else profile
    prov = provenance(p.key, wall_time_s)
    if p.custom:
        prov["overrides"] = ", ".join(f"{k}={v}" for k, v in (*p.env, *p.agent))
    tr = _read(Path(results), "training_summary.csv")
    if tr is not None and "wall_time_s" in tr:
        prov["training compute"] = (f"{tr['wall_time_s'].sum() / 60:.1f} min over "
                                    f"{len(tr)} runs (from each run's done.json; finished runs "
                                    f"are reused, not recomputed)")
    rows = _rows(Path(results), p)
    literal = dict(p.env).get("variant", p.variant) == "paper"
    lines = ["# Replication report", "",
             "Zou, Jin, Xiong, *Dyna-Style Learning with A Macroscopic Model for Vehicle "
             "Platooning in Mixed-Autonomy Traffic*: each number of the paper against this "
             "run. Regenerated by `notebooks/05_report.ipynb`; every value below was computed "
             "in the run described here. Assumptions: [docs/assumptions.md](docs/assumptions.md).",
             ""]
    if p.name != "paper":
        paper = get_profile("paper")
        lines += [f"**This run used the `{p.name}` profile**: {p.train_steps:,} training steps x "
                  f"{len(p.seeds)} seeds per algorithm, {len(p.eval_episodes)} evaluation "
                  f"episodes, against the paper's {paper.train_steps:,} x {len(paper.seeds)}. "
                  "`make reproduce` runs the `paper` profile and rewrites this file.", ""]
    lines += ["## Provenance", ""]
    lines += [f"- **{k}**: {v}" for k, v in prov.items()]
    lines += ["", "## Results", "",
              "| id | paper | this run | verdict | rule | why (interpretation) | rests on | "
              "figure |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['id']} | {r['paper']} | {r['ours']} | **{r['verdict']}** | "
                     f"{r['rule']} | {_why(r, literal)} | {r['rests on']} | "
                     f"{r['figure']} |")
    lines += _studies_section(Path(results))
    notes = Path(results) / "notes.json"
    if notes.exists():
        lines += ["", "## Notes", ""] + [f"- {n}" for n in json.loads(notes.read_text())]
    text = "\n".join(lines) + "\n"
    if out is not None:
        atomic_write_text(Path(out), text)
        atomic_write_json(Path(results) / "provenance.json", prov)
    return text


def _studies_section(results: Path) -> list[str]:
    """Headline numbers of the studies with overrides found beside ``results``.

    A study is a ``data/results/<profile>-<hash>/`` folder that a run with ``--set`` or
    ``--agent`` wrote (``profile.json`` with ``custom`` true) and whose evaluation finished;
    its numbers are recomputed here from its own tables, and its provenance is the one its
    own notebook 05 recorded.
    """
    studies = []
    for folder in sorted(results.parent.iterdir()) if results.parent.exists() else []:
        prof, summ = folder / "profile.json", _read(folder, "evaluation_summary.csv")
        if folder == results or not prof.exists() or summ is None:
            continue
        desc = json.loads(prof.read_text())
        if not desc.get("custom"):
            continue
        studies.append((folder, desc, summ))
    if not studies:
        return []
    lines = ["", "## Under other choices", "",
             "Studies of this repository run with overrides (`python -m replication reproduce "
             "--set ...`), each from its own run (its commit and date below). They give the "
             "headline numbers under another choice of an assumption; their full reports are "
             "`data/results/<study>/report.md`.", "",
             "| study | changes | budget | Dyna-Q fuel vs Krauss (A16) | DQN fuel vs Krauss | "
             "reward Dyna-Q / Krauss | congested share Krauss / Dyna-Q | run |",
             "|---|---|---|---|---|---|---|---|"]
    for folder, desc, summ in studies:
        changes = ", ".join(f"{k}={v}" for k, v in (*desc.get("env", []), *desc.get("agent", [])))
        budget = (f"{desc['train_steps'] / 1000:.0f}k x {len(desc['seeds'])} seeds, "
                  f"{len(desc['eval_episodes'])} episodes")
        kr, dy, dq = (_method_row(summ, m) for m in ("krauss", "dyna", "dqn"))

        def red(row: dict[str, Any] | None) -> str:
            if not row or "fuel_reduction_of_means_pct" not in row:
                return "n/a"
            return (_less(row["fuel_reduction_of_means_pct"])
                    + _ci(row, "fuel_reduction_of_means_pct"))

        reward = (f"{_fmt(dy['reward_mean'])} / {_fmt(kr['reward_mean'])}" if dy and kr
                  else "n/a")
        cong = (f"{100 * kr['share_congested_mean']:.0f} % / "
                f"{100 * dy['share_congested_mean']:.0f} %"
                if dy and kr and "share_congested_mean" in dy else "n/a")
        prov_path = folder / "provenance.json"
        prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
        run = f"{prov.get('commit', '?')}, {prov.get('date', '?')}"
        lines.append(f"| {folder.name} | {changes} | {budget} | {red(dy)} | {red(dq)} | "
                     f"{reward} | {cong} | {run} |")
    return lines
