"""Where the paper's claim could hold (issue 35 item 5): the map of the road's limit over
demand and roads (:mod:`replication.pipeline.limit_map`), as the report's row "N-map" and its
first-screen section: per road, whether one platoon has room to lower the road's time at some
demand (the best found, a lower bound on what is achievable, against a threshold fixed before
the map was read), the bound beside it, and what the paper's agents were trained on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context, Row

__all__ = ["MAP_ROW_ID", "MAP_FINDING", "ROOM_PCT", "road_verdicts", "row_map",
           "where_lines"]

MAP_ROW_ID = "N-map"
MAP_FINDING = "where one platoon can help: the bracket over demand, per road"
ROOM_PCT = 2.0
"""A road has room for one platoon where, at some demand, the best found plan (a fixed rule
or a searched plan, the same on every controller's paired states) lowers the total time
spent by more than this many per cent with its 95 % interval above it (fixed before the map
was read, issue 35: twice what the committed limit found on the paper profile's road); the
paper's claim ("alleviates congestion upstream of the bottleneck") is testable only there."""


def _fmt(r: pd.Series) -> str:
    return f"{r['gain_pct']:.1f} % [{r['ci_low']:.1f}, {r['ci_high']:.1f}]"


def road_verdicts(table: pd.DataFrame) -> pd.DataFrame:
    """One row per road of the map: the point where the best found gain's interval is
    highest, its bracket (found, bound), no platoon there, the best fixed rule there and the
    verdict ("room to gain" or "no room", :data:`ROOM_PCT`).

    Args:
        table: ``map.csv`` (:func:`replication.pipeline.limit_map.write_map`).

    Returns:
        Columns ``road, point, d_over_c, peak, found, found_low, found_high, bound,
        bound_low, bound_high, no_platoon, no_platoon_low, no_platoon_high, best_rule,
        rule_gain, room, points``.
    """
    t = table[table["measure"] == "tts_vehh"]
    rows = []
    for road, g in t.groupby("road", sort=False):
        found = g[g["controller"] == "limit"].sort_values("ci_low", ascending=False)
        best = found.iloc[0]
        at = g[g["point"] == best["point"]].set_index("controller")
        rules = at[at.index.str.startswith("rule_")].sort_values("gain_pct", ascending=False)
        rows.append({
            "road": road, "point": best["point"], "d_over_c": float(best["d_over_c"]),
            "peak": bool(best["peak_inflow"] > 0),
            "found": float(best["gain_pct"]), "found_low": float(best["ci_low"]),
            "found_high": float(best["ci_high"]),
            "bound": float(at.loc["bound", "gain_pct"]),
            "bound_low": float(at.loc["bound", "ci_low"]),
            "bound_high": float(at.loc["bound", "ci_high"]),
            "no_platoon": float(at.loc["no_platoon", "gain_pct"]),
            "no_platoon_low": float(at.loc["no_platoon", "ci_low"]),
            "no_platoon_high": float(at.loc["no_platoon", "ci_high"]),
            "best_rule": str(rules.index[0]).removeprefix("rule_"),
            "rule_gain": float(rules["gain_pct"].iloc[0]),
            "room": bool(best["ci_low"] > ROOM_PCT),
            "points": int(found["point"].nunique())})
    return pd.DataFrame(rows)


def _where(r: dict[str, Any]) -> str:
    kind = "the demand peak" if r["peak"] else "demand"
    return f"{kind} {r['d_over_c']:.2f} C"


def _road_sentence(r: dict[str, Any]) -> str:
    from replication.studies.capacity import road_name

    name = road_name(r["road"])
    head = (f"{name}: at most {r['found']:.1f} % [{r['found_low']:.1f}, {r['found_high']:.1f}] "
            f"achieved (at {_where(r)}; best fixed rule there: {r['best_rule']} "
            f"{r['rule_gain']:+.1f} %), no platoon {r['no_platoon']:+.1f} %, bound "
            f"{r['bound']:.1f} %")
    return head + ("; room to gain" if r["room"] else "; no room")


def row_map(ctx: Context, folder: Path | None = None) -> Row | None:
    """The report's row "N-map" for the ``paper`` profile, from the committed map (read
    through its manifest); None elsewhere or without the map."""
    from replication.pipeline.limit_map import read_map

    if getattr(ctx.profile, "key", None) != "paper":
        return None
    table = read_map(folder)
    if table is None:
        return None
    v = road_verdicts(table)
    room = [r for r in v.to_dict("records") if r["room"]]
    from replication.studies.capacity import road_name

    verdict = ("room to gain on " + ", ".join(road_name(r["road"]) for r in room) if room
               else f"no road with more than {ROOM_PCT:g} % to gain")
    n = int(table["n"].min())
    ours = "; ".join(_road_sentence(r) for r in v.to_dict("records"))
    ours += (f" ({int(v['points'].sum())} points, {n} paired held-out states each, 1200 s; "
             f"gains are % less total time spent than Krauss)")
    headline = "; ".join(f"{road_name(r['road'])} {r['found']:.1f} % [{r['found_low']:.1f}, "
                         f"{r['found_high']:.1f}] at {_where(r)}" for r in v.to_dict("records"))
    fig = ctx.art.figures / "fig_limit_map.png"
    return Row(id=MAP_ROW_ID, paper="(not in the paper)", ours=ours, verdict=verdict,
               short=verdict, headline=f"best found: {headline}",
               rule=(f"per road and demand (0.8-1.4 C and a peak), every controller on the "
                     f"same paired held-out states; the best found is the least total time "
                     f"spent of the five fixed rules (and, where searched, CMA-ES's plans), a "
                     f"lower bound on what one platoon can achieve; a road has room where its "
                     f"95 % interval lies above {ROOM_PCT:g} % at some demand"),
               rests_on="docs/assumptions.md, Issue 35 (A-35-M, A-35-B1)",
               why=_why(v), figure=ctx.figure("limit_map") if fig.exists() else "")


def _why(v: pd.DataFrame) -> str:
    room = v[v["room"]]
    if room.empty:
        return ("no road and demand measured gives one platoon room to lower the road's time "
                "reliably: the paper's congestion claim has nothing to show on any of them")
    parts = []
    for r in room.to_dict("records"):
        from replication.studies.capacity import road_name

        parts.append(f"the {road_name(r['road'])} at {_where(r)}")
    return ("one platoon can lower the road's time where the lane drop's queue discharges "
            "below the flow it carried before breaking down, by holding traffic back so the "
            "drop does not break down: " + ", ".join(parts) + "; the paper's agents were "
            "trained on the calibrated road only (issue 35 item 4: not yet trained where the "
            "room is)")


def where_lines(ctx: Context, rows: list[Row], base: Path) -> list[str]:
    """The section "Where the paper's claim could hold": the map's figure, a table with one
    row per road (C, its capacity drop, the bracket where the room is largest, the verdict)
    and what it means for the paper's claim; empty without row N-map."""
    row = next((r for r in rows if r.id == MAP_ROW_ID), None)
    if row is None:
        return []
    from replication.pipeline.limit_map import read_map
    from replication.studies.capacity import road_name

    table = read_map()
    v = road_verdicts(table)
    drop = ctx.read("capacity_drop").set_index("variant") if ctx.has("capacity_drop") else None
    lines = ["", "## Where the paper's claim could hold", "",
             "The paper's congestion claim needs a road on which one platoon can lower the "
             "road's total time spent at all. Per road (the capacity drop measured in "
             "[N-capacity-drop](#n-capacity-drop)) and demand (0.8 to 1.4 times the road's C, "
             "and a demand peak of about 1.2 C that clears to 0.8 C within the window), every "
             "controller ran on the same paired held-out states. Positive is better: % less "
             "total time spent than Krauss over 1200 s. The best found is a lower bound on "
             "what one platoon can achieve; the bound is an upper one (A-35-B1), loose by the "
             "drivers' own free-flow speed below the speed limit (about 13 % at 0.8 C, where "
             "no controller moves the road by more than a few tenths of a per cent).", ""]
    if row.figure:
        lines += [f"![{MAP_FINDING}]({row.figure})", ""]
    lines += ["| road | C (veh/h) | capacity drop | where the most is found | best found | "
              "best fixed rule there | no platoon there | bound there | verdict |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in v.to_dict("records"):
        d = drop.loc[r["road"]] if drop is not None and r["road"] in drop.index else None
        c = f"{d['capacity']:.0f}" if d is not None else "?"
        dp = (f"{d['drop_pct']:.1f} %" if d is not None and np.isfinite(d["drop_pct"])
              else "no breakdown")
        lines.append(f"| {road_name(r['road'])} | {c} | {dp} | {_where(r)} | "
                     f"{r['found']:.1f} % [{r['found_low']:.1f}, {r['found_high']:.1f}] | "
                     f"{r['best_rule']} {r['rule_gain']:+.1f} % | "
                     f"{r['no_platoon']:+.1f} % [{r['no_platoon_low']:+.1f}, "
                     f"{r['no_platoon_high']:+.1f}] | {r['bound']:.1f} % | "
                     f"**{'room to gain' if r['room'] else 'no room'}** |")
    lines += ["", f"Verdict rule: {row.rule}. {row.why[0].upper() + row.why[1:]}. "
              f"Row [N-map](#n-map) has every number.", ""]
    return lines
