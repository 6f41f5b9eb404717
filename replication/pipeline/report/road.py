"""The road's rows: the congestion (F6), the road's total time spent (N-TTS), its fuel
(N-fuel), the vehicles through the lane drop (N-discharge), other demands (N-sweep) and the
best any controller of the platoon could do for it (N-limit, from the committed search of
:mod:`replication.pipeline.limit_report`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context, Row, _paper
from replication.pipeline.report.text import (
    _LABELS,
    _ORDER,
    _change,
    _finite,
    _methods,
    _per_method,
    _words,
)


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
        ours += (f"; Dyna-Q against Krauss, paired over {int(dy['n'])} policy-episodes: "
                 f"congested share {_share_words(dy)}, peak "
                 + _words(dy["peak_density_diff"], dy["peak_density_diff_ci_low"],
                          dy["peak_density_diff_ci_high"], "veh/cell", 2, ("lower", "higher"),
                          ""))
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
        headline += f"; Dyna-Q's congested share {_share_words(dy)}"
    return Row(id="F6", paper=_paper("F6"), ours=ours, why=why, headline=headline,
               verdict="agree" if ok else "differ", rule=rule,
               rests_on="A2, A11", figure=ctx.figure("density"))


def _share_words(dy: dict[str, Any]) -> str:
    """Dyna-Q's paired congested share against Krauss's in words (``2.4 pp more [...]``)."""
    return _words(100 * dy["share_congested_diff"], 100 * dy["share_congested_diff_ci_low"],
                  100 * dy["share_congested_diff_ci_high"], "pp")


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


def _window_row(ctx: Context, method: str, measure: str, window: float | None = None
                ) -> dict[str, Any] | None:
    """``network_windows.csv``'s row of ``method`` and ``measure`` (at ``window``; default
    the evaluation's), as a dict with the comparison under ``vs_krauss`` (None if absent)."""
    if not ctx.has("network_windows"):
        return None
    t = ctx.read("network_windows")
    w = ctx.profile.evaluation.window if window is None else window
    rows = t[(t["method"] == method) & (t["measure"] == measure) & np.isclose(t["window"], w)]
    if rows.empty:
        return None
    r = rows.iloc[0]
    return {"mean": r["mean"], "krauss_mean": r["krauss_mean"], "vs_krauss": r["vs_krauss"],
            "vs_krauss_ci_low": r["ci_low"], "vs_krauss_ci_high": r["ci_high"],
            "unfinished_mean": r["unfinished_mean"]}


_WINDOW_METHODS = (*_ORDER, "stand_entry")
"""The methods of the window and trip-set rows (the stand-at-the-entry rule too)."""


def headline_sample(ctx: Context) -> str:
    """``600 s window, n = 64 states``: the headline window and state set of the road's
    questions (N-TTS, N-fuel, N-discharge and the forest plot); every other window or subset is
    labelled with its own (issue 32)."""
    return f"{ctx.profile.evaluation.window:g} s window, n = {ctx.profile.eval_states} states"


def _per_method_windows(ctx: Context, measure: str, window: float | None = None) -> list[str]:
    """``Dyna-Q 1.2 % more [...]`` for every method of ``network_windows.csv``."""
    out = []
    for m in _WINDOW_METHODS:
        r = _window_row(ctx, m, measure, window)
        if _finite(r, "vs_krauss"):
            out.append(f"{_LABELS.get(m, m)} {_change(r, 'vs_krauss')}")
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
            if _finite(r, "vs_krauss"):
                cells.append(f"{w:g} s {_change(r, 'vs_krauss')}")
        if cells:
            parts.append(f"{_LABELS.get(m, m)}: " + ", ".join(cells))
    trip = _window_row(ctx, "dyna", "trip_tts_vehh")
    tail = (f"; over the fixed trip set (every vehicle loaded in the {ev.window:g} s window, "
            f"followed until it leaves the road, its wait to enter included) Dyna-Q "
            f"{_change(trip, 'vs_krauss')}" if _finite(trip, "vs_krauss") else "")
    return (f"sensitivity to the window's length (the road's time spent against Krauss, from "
            f"one rollout per controller and state whose first {ev.window:g} s are the "
            f"headline window; n = {ctx.profile.eval_states} states at every window): "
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
                           if _finite(nop, "tts_vehh_reduction_pct") else "")
                        + f" ({headline_sample(ctx)})")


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
                    f"without: {_change(dy, 'fuel_all_L_reduction_pct')}; "
                    f"{headline_sample(ctx)})")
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
    if not (_finite(old, "vs_krauss") and _finite(new, "vs_krauss") and _finite(trip, "vs_krauss")):
        return ""
    return (f"; SUMO burns no fuel for a vehicle waiting to enter, so a platoon that stands "
            f"just past the entry until the time limit moves vehicles off the road and scores, "
            f"over the {headline_sample(ctx)}, "
            f"{_change(old, 'vs_krauss')} fuel without the backlog, but "
            f"{_change(new, 'vs_krauss')} with it and {_change(trip, 'vs_krauss')} over the fixed "
            f"trip set")


def row_n_discharge(ctx: Context) -> Row | None:
    """N-discharge: vehicles discharged past the lane drop over the window."""
    dy = ctx.method("evaluation_summary", "dyna")
    if not _finite(dy, "discharged_diff"):
        return None
    kr = ctx.method("evaluation_summary", "krauss")

    def diff(r: dict[str, Any]) -> str:
        return _words(r["discharged_diff"], r["discharged_diff_ci_low"],
                      r["discharged_diff_ci_high"], "", 1, ("fewer", "more"))

    parts = [f"{_LABELS[m]} {diff(r)}" for m, r in _methods(ctx) if _finite(r, "discharged_diff")]
    lo, hi = dy["discharged_diff_ci_low"], dy["discharged_diff_ci_high"]
    verdict = ("agree" if lo > 0 else "differ (fewer vehicles discharged)" if hi < 0
               else "differ (no change distinguishable from 0)")
    return Row(id="N-discharge", paper=_paper("N-road") + " (throughput)",
               ours=f"vehicles past the lane drop {_window_text(ctx)}: Krauss "
                    f"{kr['discharged_mean']:.1f}; against Krauss: " + "; ".join(parts),
               verdict=verdict,
               rule="mean paired gain vs Krauss (vehicles); agree if Dyna-Q's 95 % interval is "
                    "above 0 (more vehicles through the bottleneck)",
               rests_on="A18", figure=ctx.figure("forest"),
               headline=f"Dyna-Q {diff(dy)} vehicles than Krauss's "
                        f"{kr['discharged_mean']:.1f} ({headline_sample(ctx)})",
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


LIMIT_ROW_ID = "N-limit"
LIMIT_FINDING = "the best any controller of the platoon could do for the road"
"""The row's id and its words in the findings table
(:data:`replication.pipeline.report.render.FINDINGS`)."""


def row_limit(ctx: Context, folder: Path | None = None) -> Row | None:
    """The report's row "N-limit" for the ``paper`` profile, from the committed search
    (:func:`replication.pipeline.limit_report.row_text`, read through the folder's
    manifest); None elsewhere.

    Raises:
        replication.io.ArtifactError: the search's folder, its manifest or a file of it is
            missing, damaged or edited (the row never silently disappears).
    """
    from replication.pipeline.limit_report import road_reward_text, row_text
    from replication.pipeline.limit_search import limit_dir

    if getattr(ctx.profile, "key", None) != "paper":
        return None
    folder = Path(folder) if folder is not None else limit_dir()
    from replication.pipeline.limit_bound import bracket_text
    from replication.pipeline.limit_report import read_states

    conf, states = read_states(folder)
    text = row_text(folder, bracket=bracket_text(folder, float(conf["search"]["window"])))
    if text is None:
        return None
    fig = ctx.art.figures / "fig_limit_bracket.png"
    fig_name = "limit_bracket"
    if not fig.exists():
        fig, fig_name = ctx.art.figures / "fig_limit.png", "limit"
    from replication.pipeline.benchmark import controllers_dir

    road = road_reward_text(folder, controllers_dir(ctx.profile))
    if road:
        text["ours"] += "; " + road
        text["verdict"] += "; learning with a reward of the road: " + road.split(": ", 1)[1]
    own = f"{float(conf['search']['window']):g} s window, n = {len(states)} searched states"
    sample = (f" (its own sample: {own}; the road's headline window, N-TTS's: "
              f"{headline_sample(ctx)})")
    return Row(id=LIMIT_ROW_ID, paper="(not in the paper)", ours=text["ours"] + sample,
               verdict=text["verdict"], short=text["short"],
               headline=f"{own}: {text['headline']}",
               rule=text["rule"],
               rests_on="docs/assumptions.md, Issue 21: the limit; Issue 35 (A-35-B1, A-35-B2)",
               why=text["why"], figure=ctx.figure(fig_name) if fig.exists() else "")


CAPACITY_ROW_ID = "N-capacity-drop"
CAPACITY_FINDING = "how much less the lane drop discharges once it queues, per road"
CAPACITY_HEADROOM_PCT = 5.0
"""A road whose capacity drop's interval lies above this many per cent leaves a controller
room to gain by preventing the breakdown (real lane drops: 5-15 %, Cassidy and Bertini
1999); one whose interval lies below it leaves at most a few vehicles per hour (issue 35)."""


def row_capacity_drop(ctx: Context) -> Row | None:
    """The report's row "N-capacity-drop": each road's flow before breakdown C, queue
    discharge q_d and drop (C - q_d) / C (``capacity_drop.csv``, notebook 01); None without
    the table."""
    from replication.studies.capacity import describe, road_name

    if not ctx.has("capacity_drop"):
        return None
    t = ctx.read("capacity_drop")
    roads = {r["variant"]: r for r in t.to_dict("records")}
    runs = int(t["runs"].max())

    def word(r: dict[str, Any]) -> str:
        name = road_name(r["variant"])
        if not np.isfinite(r["drop_pct"]):
            return f"{name}: no breakdown"
        if r["drop_ci_low"] > CAPACITY_HEADROOM_PCT:
            return f"{name}: a drop of {r['drop_pct']:.1f} % (room to gain)"
        if r["drop_ci_high"] < CAPACITY_HEADROOM_PCT:
            return f"{name}: {r['drop_pct']:.1f} %, no drop (below {CAPACITY_HEADROOM_PCT:g} %)"
        return f"{name}: {r['drop_pct']:.1f} %, not decided against {CAPACITY_HEADROOM_PCT:g} %"

    main = roads.get(ctx.profile.variant)
    verdict = "; ".join(word(r) for r in roads.values())
    headline = "; ".join(
        f"{road_name(r['variant'])} {r['drop_pct']:.1f} % [{r['drop_ci_low']:.1f}, "
        f"{r['drop_ci_high']:.1f}]" if np.isfinite(r["drop_pct"])
        else f"{road_name(r['variant'])}: no breakdown" for r in roads.values())
    why = ("a controller of the platoon lowers the road's time only by making vehicles leave "
           "sooner, and through a lane drop they leave at its discharge rate: only a drop "
           "that discharges less once it queues (C > q_d) leaves anything to save by "
           "preventing or delaying the breakdown")
    if main is not None and np.isfinite(main["drop_pct"]) and \
            main["drop_ci_high"] < CAPACITY_HEADROOM_PCT:
        why += (f"; the road trained and evaluated on (the {road_name(main['variant'])}) "
                f"discharges at its "
                f"capacity whatever anyone does, which bounds every controller's gain there "
                f"(N-limit)")
    fig = ctx.art.figures / "capacity_drop.png"
    return Row(id=CAPACITY_ROW_ID, paper="(not in the paper)",
               ours=describe(t) + f" Up to {runs} runs per road over the demand grid.",
               verdict=verdict, short=verdict, headline=f"drop (C - q_d) / C: {headline}",
               rule=("per road, runs from an empty road over a demand grid and several seeds "
                     "with the platoon left to SUMO; C is the highest mean flow carried for a "
                     "whole run without a queue forming, at a demand where at most half the "
                     "seeds broke down; q_d the mean flow past the drop in queued minutes "
                     "after a breakdown; 95 % bootstrap over the runs; a drop whose interval "
                     f"lies above {CAPACITY_HEADROOM_PCT:g} % leaves room to gain"),
               rests_on="docs/calibration.md, The capacity drop; docs/assumptions.md, Issue 35",
               why=why, figure=ctx.figure("capacity_drop") if fig.exists() else "")


WHY: dict[str, dict[str, str]] = {
    "F6": {
        "differ": "our jam is the queue of a demand (3600 veh/h) above the drop's discharge "
                  "(about 3000 veh/h); one platoon cannot dissolve it, whatever it does",
        "agree": "the policy shortens and lightens the jam"},
}
"""The rows' interpretations by row id and key (``why_key``, else by the verdict),
used where a row gives no measured ``why`` (:func:`replication.pipeline.report.render._why`)."""


WHY_LITERAL: dict[str, dict[str, str]] = {
    "F6": {
        "differ": "the literal road never congests (A11): no cell reaches 10 veh/cell under "
                  "either controller"},
}
"""Interpretations that replace those of :data:`WHY` on the literal (``paper``) variant."""
