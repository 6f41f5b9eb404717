"""Evidence for the calibrated lane-drop scenario (docs/calibration.md).

Runs the scenario with the platoon left to SUMO (Krauss, no control) and prints markdown:

1. the capacity diagram (discharge past the lane drop against demand) of the paper's
   literal variant, of the literal drivers entering on all lanes, and of the calibrated
   variant;
2. the exploration: one change at a time from the literal setting, capacity knobs on the
   calibrated base, and the calibrated variant with each override undone or varied;
3. the evidence per seed for both variants (the acceptance criteria of
   :data:`replication.studies.calibration.ACCEPTANCE`);
4. the stationarity of the calibrated jam over a long run.

Usage::

    .venv/bin/python scripts/calibrate.py                 # everything, seeds 0-4 (~5 min)
    .venv/bin/python scripts/calibrate.py --sections evidence --seeds 0 1
    .venv/bin/python scripts/calibrate.py --out /tmp/calibration.md

libsumo runs one simulation per process, so every run is sequential in this process.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from replication.config import VARIANTS, ScenarioConfig, scenario_variant
from replication.studies.calibration import (
    acceptance,
    density_matrix,
    episode_summary,
    inflow_sweep,
    run_uncontrolled,
)

EPISODE_S = 900.0
"""Seconds simulated after the platoon's departure (the traverse must end within them)."""

SWEEP_INFLOWS = (2800.0, 3200.0, 3600.0, 4000.0, 4800.0)
SWEEP_DURATION = 900.0
SWEEP_WINDOW = (300.0, 900.0)

# (label, variant, overrides): the exploration, each row run for every seed
BASE = {"depart_lane": "free", "platoon_depart_lane": "first", "warmup": 300.0}
EXPLORATION: list[tuple[str, str, dict[str, Any]]] = [
    ("literal (paper variant)", "paper", {}),
    ("literal, Poisson arrivals", "paper", {"inflow_process": "poisson"}),
    ("literal, 3600 veh/h per lane (10800 total)", "paper", {"inflow": 10800.0}),
    ("literal, departLane=free", "paper", {"depart_lane": "free"}),
    ("literal, departLane=random", "paper", {"depart_lane": "random"}),
    ("literal, departLane=first", "paper", {"depart_lane": "first"}),
    ("literal, SUMO 1.28 defaults (departLane best_prob, departSpeed avg)", "paper",
     {"depart_lane": "best_prob", "depart_speed": "avg"}),
    ("literal, departSpeed=desired", "paper", {"depart_speed": "desired"}),
    ("literal, platoon on lane 0", "paper", {"platoon_depart_lane": "first"}),
    ("literal, warmup 300 s", "paper", {"warmup": 300.0}),
    ("B = free + platoon lane 0 + warmup 300 (tau 1)", "paper", BASE),
    ("B + Poisson arrivals", "paper", {**BASE, "inflow_process": "poisson"}),
    ("B + tau 1.2", "paper", {**BASE, "hdv_tau": 1.2}),
    ("B + tau 1.3", "paper", {**BASE, "hdv_tau": 1.3}),
    ("B + tau 1.4", "paper", {**BASE, "hdv_tau": 1.4}),
    ("B + tau 1.5 (= calibrated)", "paper", {**BASE, "hdv_tau": 1.5}),
    ("B + tau 1.6", "paper", {**BASE, "hdv_tau": 1.6}),
    ("B + tau 1.8", "paper", {**BASE, "hdv_tau": 1.8}),
    ("B + tau 2.0", "paper", {**BASE, "hdv_tau": 2.0}),
    ("B + sigma 1.0", "paper", {**BASE, "hdv_sigma": 1.0}),
    ("B + minGap 4 m", "paper", {**BASE, "hdv_min_gap": 4.0}),
    ("B + accel 1.5", "paper", {**BASE, "hdv_accel": 1.5}),
    ("B + speedDev 0.2", "paper", {**BASE, "hdv_speed_dev": 0.2}),
    ("B + lcAssertive 0.3", "paper", {**BASE, "hdv_lc_assertive": 0.3}),
    ("B + lcAssertive 0.15", "paper", {**BASE, "hdv_lc_assertive": 0.15}),
    ("B + lcCooperative 0", "paper", {**BASE, "hdv_lc_cooperative": 0.0}),
    ("B + lcStrategic 0.2", "paper", {**BASE, "hdv_lc_strategic": 0.2}),
    ("B + lcPushy 0.5", "paper", {**BASE, "hdv_lc_pushy": 0.5}),
    ("B + lcSpeedGain 10", "paper", {**BASE, "hdv_lc_speed_gain": 10.0}),
    ("calibrated", "calibrated", {}),
    ("calibrated, platoon departLane=best", "calibrated", {"platoon_depart_lane": "best"}),
    ("calibrated, platoon departLane=free", "calibrated", {"platoon_depart_lane": "free"}),
    ("calibrated, HDV departLane=best", "calibrated", {"depart_lane": "best"}),
    ("calibrated, HDV departLane=random", "calibrated", {"depart_lane": "random"}),
    ("calibrated, Poisson arrivals", "calibrated", {"inflow_process": "poisson"}),
    ("calibrated, warmup 0 s", "calibrated", {"warmup": 0.0}),
    ("calibrated, warmup 100 s", "calibrated", {"warmup": 100.0}),
    ("calibrated, warmup 200 s", "calibrated", {"warmup": 200.0}),
    ("calibrated, warmup 400 s", "calibrated", {"warmup": 400.0}),
    ("calibrated, warmup 600 s", "calibrated", {"warmup": 600.0}),
]


def _fmt(x: float, nd: int = 0) -> str:
    return "nan" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _rng(values: Sequence[float], nd: int = 0) -> str:
    v = np.asarray(values, dtype=float)
    fin = v[np.isfinite(v)]
    if fin.size == 0:
        return "nan"
    lo, hi = fin.min(), fin.max()
    miss = f" ({v.size - fin.size} nan)" if fin.size < v.size else ""
    return (f"{lo:.{nd}f}" if lo == hi else f"{lo:.{nd}f}-{hi:.{nd}f}") + miss


def _episode(cfg: ScenarioConfig, seed: int) -> tuple[pd.DataFrame, dict[str, Any]]:
    df = run_uncontrolled(cfg, seed, cfg.control_start_time + EPISODE_S)
    return df, episode_summary(df, cfg)


def _window_rate(df: pd.DataFrame, column: str, t0: float, t1: float) -> float:
    t = df["time"].to_numpy()
    c = df[column].to_numpy()
    i0 = int(np.searchsorted(t, t0, side="right")) - 1
    i1 = int(np.searchsorted(t, t1, side="right")) - 1
    return float((c[i1] - c[i0]) / (t[i1] - t[i0]) * 3600.0)


def section_capacity(seeds: Sequence[int], out: list[str]) -> None:
    """Capacity diagram: discharge past the lane drop against demand."""
    configs = [("literal (paper)", scenario_variant("paper")),
               ("literal drivers, departLane=free", scenario_variant("paper", depart_lane="free")),
               ("calibrated", scenario_variant("calibrated"))]
    out.append("## 1. Capacity diagram\n")
    out.append(f"Rates in veh/h over t = {SWEEP_WINDOW[0]:g}-{SWEEP_WINDOW[1]:g} s, mean of "
               f"seeds {list(seeds)}; *inserted* = vehicles that got onto the road, "
               "*discharge* = vehicles past the lane drop (+5 m), *rho_max* = largest "
               "three-lane cell density in the window (veh/cell).\n")
    tables = {}
    for name, cfg in configs:
        df = inflow_sweep(cfg, list(SWEEP_INFLOWS), seeds, SWEEP_DURATION, SWEEP_WINDOW)
        tables[name] = df.groupby("inflow").mean(numeric_only=True)
    header = "| demand |" + "".join(f" {n}: inserted / discharge / rho_max |" for n, _ in configs)
    out.append(header)
    out.append("|---:|" + "---:|" * len(configs))
    for q in SWEEP_INFLOWS:
        row = f"| {q:.0f} |"
        for name, _ in configs:
            r = tables[name].loc[q]
            row += (f" {r['entered_rate']:.0f} / {r['discharge_rate']:.0f} / "
                    f"{r['max_density_upstream']:.0f} |")
        out.append(row)
    out.append("")


def _summarise(rows: list[dict[str, Any]]) -> dict[str, str]:
    acc = [acceptance(s) for s in rows]
    return {
        "traverse s": _rng([s["traverse_s"] for s in rows]),
        "up share": _rng([s["up_max_share"] for s in rows], 2),
        "peak": _rng([s["peak"] for s in rows]),
        "down peak": _rng([s["down_peak"] for s in rows]),
        "jam at entry": _rng([s["jam_at_entry"] for s in rows]),
        "discharge": _rng([s["discharge_rate"] for s in rows]),
        "inserted": _rng([s["entered_rate"] for s in rows]),
        "delay s": _rng([s["depart_delay_s"] for s in rows]),
        "pass": f"{sum(a['all'] for a in acc)}/{len(acc)}",
    }


def section_exploration(seeds: Sequence[int], out: list[str]) -> None:
    """Every exploration row, summarised over the seeds (ranges min-max)."""
    out.append("## 2. Exploration\n")
    out.append(f"Platoon left to SUMO; every row runs seeds {list(seeds)}; ranges are min-max "
               "over the seeds, taken over the platoon's traverse from 200 m to 1000 m. "
               "*up share*: largest share of the traverse that a three-lane cell spends above "
               "10 veh/cell; *down peak*: largest two-lane cell density; *jam at entry*: "
               "largest three-lane density when the platoon enters; *discharge* / *inserted*: "
               "veh/h past the lane drop / onto the road during the traverse; *delay*: "
               "platoon's insertion delay; *pass*: seeds meeting every acceptance criterion. "
               "B = departLane free + platoon on lane 0 + warm-up 300 s, default Krauss.\n")
    cols = ["traverse s", "up share", "peak", "down peak", "jam at entry", "discharge",
            "inserted", "delay s", "pass"]
    out.append("| setting | " + " | ".join(cols) + " |")
    out.append("|---|" + "---:|" * len(cols))
    for label, variant, kw in EXPLORATION:
        cfg = scenario_variant(variant, **kw)
        rows = [_episode(cfg, s)[1] for s in seeds]
        summ = _summarise(rows)
        out.append(f"| {label} | " + " | ".join(summ[c] for c in cols) + " |")
        print(out[-1], file=sys.stderr, flush=True)
    out.append("")


def section_evidence(seeds: Sequence[int], out: list[str]) -> None:
    """Per-seed evidence table, both variants."""
    out.append("## 3. Evidence per seed\n")
    out.append("Platoon left to SUMO. *capacity*: discharge past the lane drop (veh/h) over "
               "the 600 s after the platoon's departure; *cells >10 (>=40 %)*: three-lane "
               "cells above 10 veh/cell for at least 40 % of the traverse; *any >10*: share of the "
               "traverse with at least one three-lane cell above 10; *v down*: "
               "vehicle-weighted mean speed in the two-lane cells (m/s).\n")
    cols = ["variant", "seed", "capacity", "traverse s", "peak (cell)", "up share",
            "any >10", "cells >10 (>=40 %)", "down peak", "v down", "jam at entry", "inserted",
            "delay s", "accepted"]
    out.append("| " + " | ".join(cols) + " |")
    out.append("|---|---:|" + "---:|" * (len(cols) - 3) + "---|")
    for variant in ("paper", "calibrated"):
        cfg = scenario_variant(variant)
        for seed in seeds:
            df, s = _episode(cfg, seed)
            t0 = cfg.control_start_time
            cap = _window_rate(df, "discharged", t0, t0 + 600.0)
            acc = acceptance(s)
            failed = [k for k, v in acc.items() if k != "all" and not v]
            out.append(
                f"| {variant} | {seed} | {cap:.0f} | {_fmt(s['traverse_s'])} | "
                f"{_fmt(s['peak'])} ({s['peak_cell']}) | {_fmt(s['up_max_share'], 3)} | "
                f"{_fmt(s['up_any_share'], 2)} | "
                f"{s['up_cells'] or '-'} | {_fmt(s['down_peak'])} | "
                f"{_fmt(s['down_mean_speed'], 1)} | {_fmt(s['jam_at_entry'])} | "
                f"{_fmt(s['entered_rate'])} | {_fmt(s['depart_delay_s'])} | "
                f"{'yes' if acc['all'] else 'no: ' + ', '.join(failed)} |")
    out.append("")


def section_stationarity(seeds: Sequence[int], out: list[str]) -> None:
    """Is the calibrated jam stationary once it has reached the road's entry?"""
    cfg = scenario_variant("calibrated")
    windows = [(100, 200), (200, 300), (300, 400), (400, 800), (800, 1200), (1200, 1600)]
    out.append("## 4. Stationarity of the calibrated jam\n")
    out.append(f"Calibrated variant, 1600 s runs, mean of seeds {list(seeds)} (the platoon "
               f"departs at {cfg.control_start_time:g} s). *mean rho 1-10*: mean density "
               "of the three-lane cells; *share >10*: share of (step, three-lane cell) pairs "
               "above 10 veh/cell; *preheat*: mean vehicles in the 200 m preheating section "
               "(jam: ~80); *backlog*: vehicles demanded but not yet inserted at the end of "
               "the window.\n")
    out.append("| window s | mean rho 1-10 | share >10 | max rho | discharge veh/h | "
               "inserted veh/h | preheat veh | backlog veh |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    runs = [run_uncontrolled(cfg, s, 1600.0) for s in seeds]
    n_main = round(cfg.main_length / cfg.dx)
    for t0, t1 in windows:
        vals = []
        for df in runs:
            win = ((df["time"] > t0) & (df["time"] <= t1)).to_numpy()
            rho = density_matrix(df)[win, :n_main]
            i1 = int(np.flatnonzero(win)[-1])
            vals.append((rho.mean(), (rho > 10).mean(), rho.max(),
                         _window_rate(df, "discharged", t0, t1),
                         _window_rate(df, "entered", t0, t1),
                         df["n_preheat"].to_numpy()[win].mean(),
                         cfg.inflow * df["time"].iloc[i1] / 3600.0 - df["entered"].iloc[i1]))
        m = np.mean(np.array(vals), axis=0)
        out.append(f"| {t0}-{t1} | {m[0]:.1f} | {m[1]:.2f} | {m[2]:.0f} | {m[3]:.0f} | "
                   f"{m[4]:.0f} | {m[5]:.0f} | {m[6]:.0f} |")
    out.append("")
    onset_any, onset_c1 = [], []
    for df in runs:
        rho = density_matrix(df)[:, :n_main]
        t = df["time"].to_numpy()
        hit = np.flatnonzero((rho > 10).any(axis=1))
        hit1 = np.flatnonzero(rho[:, 0] > 10)
        onset_any.append(float(t[hit[0]]) if hit.size else np.nan)
        onset_c1.append(float(t[hit1[0]]) if hit1.size else np.nan)
    out.append(f"Onset, per seed: first three-lane cell above 10 veh/cell at t = "
               f"{[_fmt(x) for x in onset_any]} s; cell 1 (200-250 m, the tail of the "
               f"queue at the road's entry) first above 10 at t = "
               f"{[_fmt(x) for x in onset_c1]} s.\n")


SECTIONS = {"capacity": section_capacity, "exploration": section_exploration,
            "evidence": section_evidence, "stationarity": section_stationarity}


def main(argv: Sequence[str] | None = None) -> int:
    from replication.__main__ import at_least, script_parser

    p = script_parser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=at_least(0), nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--sweep-seeds", type=at_least(0), nargs="+", default=[0, 1, 2],
                   help="seeds of the capacity diagram and the stationarity runs")
    p.add_argument("--sections", nargs="+", choices=list(SECTIONS), default=list(SECTIONS))
    p.add_argument("--out", help="also write the markdown to this file")
    args = p.parse_args(argv)
    t_start = time.time()
    out: list[str] = ["# Calibration evidence (scripts/calibrate.py)\n",
                      f"Calibrated overrides: `{VARIANTS['calibrated']}`\n"]
    for name in args.sections:
        seeds = args.sweep_seeds if name in ("capacity", "stationarity") else args.seeds
        SECTIONS[name](seeds, out)
        print(f"[{name} done, {time.time() - t_start:.0f} s]", file=sys.stderr, flush=True)
    text = "\n".join(out)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
