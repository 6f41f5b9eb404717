"""The capacity drop of a lane drop: how much less a queue discharges than free flow carried.

A lane drop "drops" capacity when the flow it discharges once a queue stands before it,
``q_d``, is below the largest flow it carried before breaking down, ``C`` (Cassidy and
Bertini 1999 measure 5-15 % on real roads). A controller that lowers the road's total time
spent must make vehicles leave sooner, and through a lane drop they leave at its discharge
rate, so only a road with ``C > q_d`` leaves a controller something to save by preventing or
delaying the breakdown (docs/calibration.md, "The capacity drop"; issue 35).

Each (road, demand, seed) is one run from an empty road with the platoon left to SUMO
(:func:`replication.studies.calibration.run_uncontrolled`); minute ``m`` (after
``DropConfig.start``) has the flow past the drop ``q[m]`` (veh/h, exact line counts) and the
largest minute-mean density ``r[m]`` of the three-lane cells before the drop; the minute is
*queued* when ``r[m] > queue_density``. A queue that has moved back into SUMO's insertion
backlog (demand far above what the road takes) is the entry's, not the drop's: those minutes
are not queued. Then, per run:

* **onset** ``m_b``: the first minute that begins ``breakdown_minutes`` consecutive queued
  minutes (none: the run did not break down);
* **flow before breakdown**: the mean of ``q`` over the ``pre_minutes`` before the onset;
  without a breakdown, over every measured minute (the flow the drop sustained);
* **queue discharge**: the mean of ``q`` over the queued minutes from ``m_b +
  settle_minutes`` on.

Per road (:func:`drop_summary`): ``C`` is the largest mean, over the seeds of one demand, of
the flow of runs that did not break down (the highest flow the drop carried for the whole
run without breaking down, at least half of that demand's seeds); ``q_d`` the mean queue
discharge over every run that broke down; the drop ``(C - q_d) / C`` with a 95 % bootstrap
interval resampling the runs. :func:`breakdown_curve` gives the probability of breakdown
against demand.

This module does not import libsumo: it runs SUMO through
:func:`replication.studies.calibration.run_uncontrolled`.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd

from replication.config import DropConfig, ScenarioConfig
from replication.studies.calibration import run_uncontrolled

__all__ = ["minute_series", "onset", "run_measures", "drop_runs", "drop_summary",
           "breakdown_curve", "describe", "road_name", "ROAD_NAMES", "N_BOOT"]

N_BOOT = 10_000
"""Bootstrap resamples of the drop's interval."""

UPSTREAM_CELLS = 2
"""Cells just before the lane drop whose mean speed tells a queue (100 m)."""


def minute_series(df: pd.DataFrame, cfg: ScenarioConfig, start: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-minute flow past the drop, densities and speed before it, from ``start`` on.

    Args:
        df: one run of :func:`run_uncontrolled` (1 s steps, ``start`` >= 1 s).
        cfg: its scenario (the cells before the drop).
        start: seconds left out at the beginning.

    Returns:
        ``q`` (veh/h past the lane drop in each minute), ``r`` (veh/cell: the largest
        minute-mean density among the three-lane cells) and ``u`` (m/s: the minute-mean
        speed of the :data:`UPSTREAM_CELLS` cells before the drop, an empty cell counting
        at the speed limit), each of shape (M,), ``M`` whole minutes after ``start``.
    """
    steps = round(60.0 / cfg.dt)
    time = df["time"].to_numpy()
    first = max(1, int(np.searchsorted(time, start, side="right")))
    n_main = round(cfg.main_length / cfg.dx)
    rho = df[[f"rho_{i}" for i in range(1, n_main + 1)]].to_numpy()[first:]
    vcols = [f"vbar_{i}" for i in range(n_main - UPSTREAM_CELLS + 1, n_main + 1)]
    u_step = df[vcols].to_numpy().mean(axis=1)[first:]
    m = len(u_step) // steps
    count = df["discharged"].to_numpy()
    ends = count[first - 1 + steps * np.arange(m + 1)]  # the count before each minute
    q = np.diff(ends).astype(float) * (3600.0 / (steps * cfg.dt))
    r = rho[: m * steps].reshape(m, steps, n_main).mean(axis=1).max(axis=1)
    u = u_step[: m * steps].reshape(m, steps).mean(axis=1)
    return q, r, u


def onset(queued: np.ndarray, minutes: int) -> int | None:
    """The first minute that starts ``minutes`` consecutive queued minutes.

    Args:
        queued: whether each minute is queued, shape (M,).
        minutes: consecutive queued minutes that make a breakdown.

    Returns:
        The minute's index, or None when the run never breaks down.
    """
    queued = np.asarray(queued, dtype=bool)
    for m in range(len(queued) - minutes + 1):
        if queued[m:m + minutes].all():
            return m
    return None


def run_measures(q: np.ndarray, r: np.ndarray, u: np.ndarray, dc: DropConfig
                 ) -> dict[str, Any]:
    """The measures of one run from its minute series (module docstring).

    Args:
        q, r, u: the series of :func:`minute_series`, each of shape (M,).
        dc: the measurement rules.

    Returns:
        ``broke_down``, ``onset_min`` (minutes after ``dc.start``; NaN without a breakdown),
        ``pre_flow`` (veh/h: before the onset, or over the run without one; NaN when the
        onset comes before ``pre_minutes`` have been measured), ``discharge`` (veh/h, the
        queue discharge; NaN without a breakdown or without queued minutes after
        settling), ``queued_minutes``, ``flow`` (veh/h over every measured minute),
        ``peak_density`` (veh/cell) and ``upstream_speed`` (m/s, mean over the run).
    """
    queued_all = r > dc.queue_density
    mb = onset(queued_all, dc.breakdown_minutes)
    out: dict[str, Any] = {"broke_down": mb is not None, "flow": float(q.mean()),
                           "peak_density": float(r.max()), "upstream_speed": float(u.mean())}
    if mb is None:
        out.update(onset_min=np.nan, pre_flow=float(q.mean()), discharge=np.nan,
                   queued_minutes=0)
        return out
    pre = q[mb - dc.pre_minutes:mb] if mb >= dc.pre_minutes else np.empty(0)
    after = slice(mb + dc.settle_minutes, None)
    queued = queued_all[after]
    out.update(onset_min=float(mb), pre_flow=float(pre.mean()) if pre.size else np.nan,
               discharge=float(q[after][queued].mean()) if queued.any() else np.nan,
               queued_minutes=int(queued.sum()))
    return out


def _demand_rows(cfg: ScenarioConfig, q: float, dc: DropConfig) -> list[dict[str, Any]]:
    """The runs of one demand, one row per seed."""
    rows = []
    for seed in dc.seeds:
        df = run_uncontrolled(replace(cfg, inflow=float(q)), seed, dc.duration)
        qm, rm, um = minute_series(df, cfg, dc.start)
        rows.append({"variant": cfg.variant, "demand": float(q), "seed": int(seed),
                     **run_measures(qm, rm, um, dc)})
    return rows


def drop_runs(cfg: ScenarioConfig, dc: DropConfig, workers: int = 1) -> pd.DataFrame:
    """Every (demand, seed) run of one road.

    Each demand's seeds run in one process (libsumo: one simulation per process); with
    ``workers`` > 1 the demands run in fresh processes, ``workers`` at a time. A run depends
    on its demand and seed alone, so the rows are the same either way.

    Args:
        cfg: the road; ``inflow`` is replaced by each demand of ``dc``.
        dc: the demands, seeds and measurement rules.
        workers: processes.

    Returns:
        One row per run: ``variant, demand, seed`` and :func:`run_measures`.
    """
    rows_of = functools.partial(_demand_rows, cfg, dc=dc)
    if workers > 1 and len(dc.demands) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from replication.procs import guard_worker

        with ProcessPoolExecutor(max_workers=min(workers, len(dc.demands)),
                                 max_tasks_per_child=1, initializer=guard_worker,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            parts = list(pool.map(rows_of, dc.demands))
    else:
        parts = [rows_of(q) for q in dc.demands]
    return pd.DataFrame([row for part in parts for row in part])


def breakdown_curve(runs: pd.DataFrame) -> pd.DataFrame:
    """Probability of breakdown against demand, per road.

    Returns:
        One row per (variant, demand): ``runs``, ``breakdowns``, ``p_breakdown``,
        ``flow_mean`` (veh/h over the run, mean over seeds) and ``pre_flow_unbroken`` (mean
        flow of the runs that did not break down; NaN if all did).
    """
    def per_demand(g: pd.DataFrame) -> pd.Series:
        ok = g.loc[~g["broke_down"].astype(bool), "pre_flow"]
        return pd.Series({"runs": len(g), "breakdowns": int(g["broke_down"].sum()),
                          "p_breakdown": float(g["broke_down"].mean()),
                          "flow_mean": float(g["flow"].mean()),
                          "pre_flow_unbroken": float(ok.mean()) if len(ok) else np.nan})

    return (runs.groupby(["variant", "demand"], sort=False)[list(runs.columns)]
            .apply(per_demand).reset_index())


def _capacity(curve: pd.DataFrame) -> tuple[float, float]:
    """``C`` (module docstring) from one road's :func:`breakdown_curve`, and the demand it
    was carried at; NaN if every demand broke down in most of its seeds."""
    ok = curve[(curve["p_breakdown"] <= 0.5) & curve["pre_flow_unbroken"].notna()]
    if ok.empty:
        return np.nan, np.nan
    best = ok.loc[ok["pre_flow_unbroken"].idxmax()]
    return float(best["pre_flow_unbroken"]), float(best["demand"])


def drop_summary(runs: pd.DataFrame, n_boot: int = N_BOOT, seed: int = 0) -> pd.DataFrame:
    """The capacity drop of each road in ``runs`` (module docstring).

    Returns:
        One row per variant: ``runs``, ``breakdowns``, ``capacity`` (C, veh/h),
        ``capacity_demand`` (veh/h), ``discharge`` (q_d, veh/h), ``discharge_ci_low/high``,
        ``drop_pct`` (100 (C - q_d) / C) with ``drop_ci_low/high`` (95 % bootstrap over the
        runs, seeded), ``breakdown_demand`` (the lowest demand with a breakdown; NaN: none)
        and ``first_certain`` (the lowest demand at which every seed broke down).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for variant, g in runs.groupby("variant", sort=False):
        curve = breakdown_curve(g)
        C, at = _capacity(curve)
        broke = g[g["broke_down"].astype(bool) & g["discharge"].notna()]
        qd = broke["discharge"].to_numpy(dtype=float)
        row: dict[str, Any] = {"variant": variant, "runs": len(g),
                               "breakdowns": int(g["broke_down"].sum()),
                               "capacity": C, "capacity_demand": at,
                               "discharge": float(qd.mean()) if qd.size else np.nan}
        if qd.size and np.isfinite(C):
            # resample the unbroken runs of C's demand and the broken runs together
            base = g[(g["demand"] == at) & ~g["broke_down"].astype(bool)]["pre_flow"]
            c_runs = base.to_numpy(dtype=float)
            qd_b = qd[rng.integers(0, qd.size, (n_boot, qd.size))].mean(axis=1)
            c_b = c_runs[rng.integers(0, c_runs.size, (n_boot, c_runs.size))].mean(axis=1)
            drop_b = 100.0 * (c_b - qd_b) / c_b
            row.update(discharge_ci_low=float(np.percentile(qd_b, 2.5)),
                       discharge_ci_high=float(np.percentile(qd_b, 97.5)),
                       drop_pct=100.0 * (C - row["discharge"]) / C,
                       drop_ci_low=float(np.percentile(drop_b, 2.5)),
                       drop_ci_high=float(np.percentile(drop_b, 97.5)))
        else:
            row.update(discharge_ci_low=np.nan, discharge_ci_high=np.nan, drop_pct=np.nan,
                       drop_ci_low=np.nan, drop_ci_high=np.nan)
        hit = curve[curve["breakdowns"] > 0]["demand"]
        sure = curve[curve["p_breakdown"] >= 1.0]["demand"]
        row["breakdown_demand"] = float(hit.min()) if len(hit) else np.nan
        row["first_certain"] = float(sure.min()) if len(sure) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


ROAD_NAMES = {"paper": "literal road", "calibrated": "calibrated road",
              "capacity_drop": "capacity-drop road"}
"""How the report names each variant's road."""


def road_name(variant: str) -> str:
    """The road of ``variant`` in words (:data:`ROAD_NAMES`, else the variant's name)."""
    return ROAD_NAMES.get(variant, str(variant))


def describe(summary: pd.DataFrame) -> str:
    """One sentence per road of :func:`drop_summary`: its capacity drop with the interval, or
    that it never broke down (and the flow it carried at most)."""
    parts = []
    for r in summary.itertuples():
        if np.isfinite(r.drop_pct):
            parts.append(
                f"{road_name(r.variant)}: C {r.capacity:.0f} veh/h before breakdown, queue "
                f"discharge q_d {r.discharge:.0f} veh/h, a drop of {r.drop_pct:.1f} % "
                f"[{r.drop_ci_low:.1f}, {r.drop_ci_high:.1f}] (first breakdown at "
                f"{r.breakdown_demand:.0f} veh/h, {r.breakdowns} of {r.runs} runs broke down)")
        elif r.breakdowns == 0:
            parts.append(f"{road_name(r.variant)}: no queue formed before the lane drop at any "
                         f"demand tried ({r.runs} runs), at most {r.capacity:.0f} veh/h carried")
        else:
            parts.append(f"{road_name(r.variant)}: {r.breakdowns} of {r.runs} runs broke down, "
                         f"too few measured minutes for a drop")
    return "; ".join(parts) + "."
