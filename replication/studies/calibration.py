"""Calibration of the lane-drop scenario: does the bottleneck break down as in Fig. 6?

Tools to run the scenario with the platoon left to SUMO's own car-following (Krauss, no
commanded acceleration), measure the lane drop's discharge, and summarise the congestion
the platoon meets on its traverse of the controlled road. ``scripts/calibrate.py`` uses
them to produce the evidence of ``docs/calibration.md``.

Counting vehicles without ids: SUMO's default (Euler) position update is
``x(t + dt) = x(t) + v(t + dt) * dt``, so a vehicle seen at ``x`` with speed ``v`` was at
``x - v * dt`` one step earlier, and it crossed a line ``c`` during the step exactly when
``x - v * dt < c <= x``. Vehicles never move backwards, so every vehicle crosses a line
once. The lines are placed 5 m past a junction (whose 0.1 m internal lanes would blur the
road positions by that much) and 5 m past the insertion point, which makes the counts exact.

libsumo runs one simulation per process, so :func:`inflow_sweep` runs its points one
after the other in this process (the machine has about one CPU core to spare anyway); a
900 s run takes well under a second of wall time at 3600 veh/h.

This module does not import libsumo: it goes through :class:`replication.sim.sumo_sim.Simulation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from replication.config import ScenarioConfig
from replication.core.cells import bin_cells
from replication.sim.scenario import build_scenario
from replication.sim.sumo_sim import Simulation

__all__ = [
    "LINE_OFFSET",
    "count_lines",
    "run_uncontrolled",
    "inflow_sweep",
    "congestion_stats",
    "traverse_window",
    "episode_summary",
    "density_matrix",
    "ACCEPTANCE",
    "acceptance",
]

LINE_OFFSET = 5.0
"""Counting lines sit this far (m) downstream of the point they are named after."""


def count_lines(cfg: ScenarioConfig) -> dict[str, float]:
    """Road positions (m) of the counting lines used by :func:`run_uncontrolled`.

    Returns:
        ``entered``: just past the insertion point (vehicles that got onto the road);
        ``main``: just past the start of the controlled road (``preheat_length``);
        ``discharged``: just past the lane drop (``bottleneck_position``).
    """
    return {
        "entered": cfg.hdv_length + LINE_OFFSET,
        "main": cfg.preheat_length + LINE_OFFSET,
        "discharged": cfg.bottleneck_position + LINE_OFFSET,
    }


def _crossings(pos: NDArray[np.float64], speed: NDArray[np.float64], dt: float,
               line: float) -> int:
    """Vehicles whose front crossed ``line`` during the last step (Euler update)."""
    return int(np.count_nonzero((pos >= line) & (pos - speed * dt < line)))


def run_uncontrolled(cfg: ScenarioConfig, seed: int, duration: float) -> pd.DataFrame:
    """Run the scenario with the platoon driven by SUMO (Krauss) and record every step.

    Args:
        cfg: the scenario (its ``seed`` field is overridden by ``seed`` at start-up, so
            that all seeds share one generated scenario folder).
        seed: SUMO's random seed.
        duration: simulated seconds from t = 0 (the warm-up and the platoon's departure at
            ``cfg.control_start_time`` count within it).

    Returns:
        One row per step (``T = duration / dt`` rows) with columns ``time`` (s, end of the
        step); ``rho_1..rho_n`` (veh/cell) and ``vbar_1..vbar_n`` (m/s, ``speed_limit``
        for an empty cell) of the ``n = cfg.n_cells`` cells, human-driven vehicles only;
        ``platoon_pos`` (m, front; nan before departure, ``road_length`` after arrival),
        ``platoon_speed`` (m/s) and ``platoon_state``; ``n_road`` and ``n_preheat``
        (human-driven vehicles on the whole road and in the preheating section);
        ``entered``, ``main`` and ``discharged``: cumulative counts of human-driven
        vehicles past the lines of :func:`count_lines` (inserted onto the road, into the
        controlled road, past the lane drop).
    """
    files = build_scenario(cfg)
    sim = Simulation(files, cfg)
    lines = count_lines(cfg)
    n = cfg.n_cells
    steps = int(round(duration / cfg.dt))
    rho = np.zeros((steps, n))
    vbar = np.zeros((steps, n))
    time = np.zeros(steps)
    p_pos = np.zeros(steps)
    p_speed = np.zeros(steps)
    p_state: list[str] = []
    n_road = np.zeros(steps, dtype=np.int64)
    n_pre = np.zeros(steps, dtype=np.int64)
    counts = {name: np.zeros(steps, dtype=np.int64) for name in lines}
    totals = dict.fromkeys(lines, 0)
    sim.start(int(seed))
    try:
        for k in range(steps):
            sim.step()
            s = sim.snapshot()
            rho[k], vbar[k] = bin_cells(s.pos, s.speed, cfg.preheat_length, cfg.dx, n,
                                        cfg.speed_limit)
            time[k] = s.time
            p_pos[k], p_speed[k] = s.platoon_pos, s.platoon_speed
            p_state.append(s.platoon_state)
            n_road[k] = s.pos.size
            n_pre[k] = int(np.count_nonzero(s.pos < cfg.preheat_length))
            for name, line in lines.items():
                totals[name] += _crossings(s.pos, s.speed, cfg.dt, line)
                counts[name][k] = totals[name]
    finally:
        sim.close()
    data: dict[str, Any] = {"time": time}
    data.update({f"rho_{i + 1}": rho[:, i] for i in range(n)})
    data.update({f"vbar_{i + 1}": vbar[:, i] for i in range(n)})
    data.update({"platoon_pos": p_pos, "platoon_speed": p_speed, "platoon_state": p_state,
                 "n_road": n_road, "n_preheat": n_pre})
    data.update(counts)
    return pd.DataFrame(data)


def density_matrix(df: pd.DataFrame, prefix: str = "rho") -> NDArray[np.float64]:
    """The ``(T, n_cells)`` array of ``rho_i`` (or ``vbar_i``) columns of a run, cell order."""
    cols = sorted((c for c in df.columns if c.startswith(prefix + "_")),
                  key=lambda c: int(c.rsplit("_", 1)[1]))
    return df[cols].to_numpy(dtype=np.float64)


def _rate(df: pd.DataFrame, column: str, t0: float, t1: float) -> float:
    """Mean rate (veh/h) of a cumulative count column over ``(t0, t1]``."""
    t = df["time"].to_numpy()
    c = df[column].to_numpy()
    i0 = int(np.searchsorted(t, t0, side="right")) - 1
    i1 = int(np.searchsorted(t, t1, side="right")) - 1
    if i0 < 0 or i1 <= i0:
        return float("nan")
    return float((c[i1] - c[i0]) / (t[i1] - t[i0]) * 3600.0)


def inflow_sweep(cfg: ScenarioConfig, inflows: Sequence[float], seeds: Sequence[int],
                 duration: float, measure_window: tuple[float, float],
                 workers: int = 1) -> pd.DataFrame:
    """Outflow past the lane drop against demand: the bottleneck's capacity diagram.

    With ``workers`` 1 the points run one after the other in this process (libsumo allows
    one simulation per process); with more, each demand (all its seeds) runs in a fresh
    process, ``workers`` at a time. A run is a function of its demand and seed alone (SUMO
    started with the seed; the same rows in one process as in fresh ones, measured with SUMO
    1.28, ``tests/test_calibration.py``), so the rows are the same either way, in the same
    order. The platoon departs as configured; its single passage does not change the
    hour-scale rates.

    Args:
        cfg: the scenario; ``inflow`` is replaced by each value of ``inflows``.
        inflows: demands to try, veh/h (the flow's ``vehsPerHour``, all lanes together).
        seeds: SUMO seeds; every (inflow, seed) pair is one run.
        duration: simulated seconds of each run.
        measure_window: ``(t0, t1)`` in s, the window (after the warm-up) over which the
            rates are measured.

    Returns:
        One row per run with ``inflow`` (demand, veh/h), ``seed``, ``entered_rate`` (veh/h
        actually inserted), ``main_rate`` (veh/h into the controlled road),
        ``discharge_rate`` (veh/h past the lane drop), ``backlog`` (vehicles demanded by
        ``t1`` but not yet inserted), ``mean_density_upstream`` and
        ``max_density_upstream`` (veh/cell over the window in the three-lane cells).
    """
    if workers > 1 and len(inflows) > 1:
        import functools
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        rows_of = functools.partial(_demand_rows, cfg, seeds=list(seeds), duration=duration,
                                    measure_window=measure_window)
        from replication.procs import guard_worker

        with ProcessPoolExecutor(max_workers=min(workers, len(inflows)), max_tasks_per_child=1,
                                 mp_context=multiprocessing.get_context("spawn"),
                                 initializer=guard_worker) as pool:
            parts = list(pool.map(rows_of, inflows))
    else:
        parts = [_demand_rows(cfg, q, seeds, duration, measure_window) for q in inflows]
    return pd.DataFrame([row for part in parts for row in part])


def _demand_rows(cfg: ScenarioConfig, q: float, seeds: Sequence[int], duration: float,
                 measure_window: tuple[float, float]) -> list[dict[str, Any]]:
    """The rows of :func:`inflow_sweep` for demand ``q``, one per seed."""
    t0, t1 = measure_window
    n_main = round(cfg.main_length / cfg.dx)
    rows = []
    for seed in seeds:
        df = run_uncontrolled(replace(cfg, inflow=float(q)), seed, duration)
        win = (df["time"] > t0) & (df["time"] <= t1)
        rho_up = density_matrix(df)[win.to_numpy(), :n_main]
        i1 = int(np.searchsorted(df["time"].to_numpy(), t1, side="right")) - 1
        rows.append({
            "inflow": float(q), "seed": int(seed),
            "entered_rate": _rate(df, "entered", t0, t1),
            "main_rate": _rate(df, "main", t0, t1),
            "discharge_rate": _rate(df, "discharged", t0, t1),
            "backlog": float(q) * float(df["time"].iloc[i1]) / 3600.0
            - float(df["entered"].iloc[i1]),
            "mean_density_upstream": float(rho_up.mean()) if rho_up.size else np.nan,
            "max_density_upstream": float(rho_up.max()) if rho_up.size else np.nan,
        })
    return rows


def congestion_stats(rho: ArrayLike, threshold: float = 10.0,
                     min_share: float = 0.4) -> dict[str, Any]:
    """How long and how badly the cells are congested.

    Args:
        rho: densities, veh/cell, shape ``(T, n_cells)``.
        threshold: a cell is congested at a step when its density exceeds this, veh/cell.
        min_share: a cell counts in ``congested_cells`` when it is congested for at least
            this share of the ``T`` steps.

    Returns:
        ``share_above``: share of steps each cell is above ``threshold``, shape
        ``(n_cells,)``; ``peak``: largest density, veh/cell; ``peak_cell``: its 1-based
        cell; ``congested_cells``: 1-based cells with ``share_above >= min_share``;
        ``max_share``: the largest share; ``any_share``: share of steps at which at least
        one cell is above ``threshold``; ``mean``: mean density of each cell, ``(n_cells,)``.

    Raises:
        ValueError: ``rho`` is not two-dimensional or has no rows.
    """
    rho = np.asarray(rho, dtype=np.float64)
    if rho.ndim != 2 or rho.shape[0] == 0:
        raise ValueError(f"rho must have shape (T, n_cells) with T > 0, got {rho.shape}")
    above = rho > threshold
    share = above.mean(axis=0)
    flat = int(np.argmax(rho))
    return {
        "share_above": share,
        "peak": float(rho.max()),
        "peak_cell": int(np.unravel_index(flat, rho.shape)[1]) + 1,
        "congested_cells": [int(i) + 1 for i in np.flatnonzero(share >= min_share)],
        "max_share": float(share.max()),
        "any_share": float(above.any(axis=1).mean()),
        "mean": rho.mean(axis=0),
    }


def traverse_window(df: pd.DataFrame, cfg: ScenarioConfig) -> tuple[int, int] | None:
    """Row range ``[i0, i1)`` of the platoon's traverse of the controlled road.

    ``i0`` is the first row with the platoon's front at or past ``preheat_length``;
    ``i1 - 1`` the first row with it at ``road_length`` (arrived), or the last row if it
    never arrives. ``None`` when the platoon never reaches the controlled road.
    """
    pos = df["platoon_pos"].to_numpy(dtype=np.float64)
    inside = np.flatnonzero(np.nan_to_num(pos, nan=-1.0) >= cfg.preheat_length)
    if inside.size == 0:
        return None
    i0 = int(inside[0])
    done = np.flatnonzero(df["platoon_state"].to_numpy()[i0:] == "arrived")
    i1 = i0 + int(done[0]) + 1 if done.size else len(df)
    return i0, i1


def episode_summary(df: pd.DataFrame, cfg: ScenarioConfig, threshold: float = 10.0,
                    min_share: float = 0.4) -> dict[str, Any]:
    """Congestion the platoon meets during its traverse, the numbers of the acceptance test.

    Args:
        df: a run from :func:`run_uncontrolled`.
        cfg: its scenario.
        threshold: congestion threshold, veh/cell.
        min_share: see :func:`congestion_stats`.

    Returns:
        ``traverse_s`` (s from entering the controlled road to arrival; nan if it never
        arrives), ``arrived`` (bool), ``depart_delay_s`` (s between the scheduled departure
        and the platoon appearing on the road); over the traverse: ``up_max_share`` (largest
        share of time above ``threshold`` among the three-lane cells), ``up_any_share``
        (share of time at least one three-lane cell is above it), ``up_cells``
        (three-lane cells congested for ``>= min_share``), ``peak`` and ``peak_cell``,
        ``down_max_share`` and ``down_peak`` (two-lane cells), ``down_mean_speed`` (m/s,
        vehicle-weighted mean speed in the two-lane cells), ``up_mean_speed``;
        ``jam_at_entry`` (largest three-lane cell density when the platoon enters the
        controlled road); ``discharge_rate`` and ``entered_rate`` (veh/h over the traverse);
        ``preheat_max`` (most vehicles in the preheating section during the traverse).
        Every value is nan (and ``arrived`` False) when the platoon never reaches the road.
    """
    n_main = round(cfg.main_length / cfg.dx)
    win = traverse_window(df, cfg)
    nan = float("nan")
    if win is None:
        return {"traverse_s": nan, "arrived": False, "depart_delay_s": nan,
                "up_max_share": nan, "up_any_share": nan, "up_cells": [], "peak": nan,
                "peak_cell": 0,
                "down_max_share": nan, "down_peak": nan, "down_mean_speed": nan,
                "up_mean_speed": nan, "jam_at_entry": nan, "discharge_rate": nan,
                "entered_rate": nan, "preheat_max": nan}
    i0, i1 = win
    rho = density_matrix(df)[i0:i1]
    vbar = density_matrix(df, "vbar")[i0:i1]
    stats = congestion_stats(rho, threshold, min_share)
    up = congestion_stats(rho[:, :n_main], threshold, min_share)
    down = congestion_stats(rho[:, n_main:], threshold, min_share)
    arrived = bool(df["platoon_state"].iloc[i1 - 1] == "arrived")
    t = df["time"].to_numpy()
    present = np.flatnonzero(~np.isnan(df["platoon_pos"].to_numpy(dtype=np.float64)))
    delay = float(t[present[0]] - cfg.control_start_time) if present.size else nan

    def wmean(r: NDArray[np.float64], v: NDArray[np.float64]) -> float:
        return float((r * v).sum() / r.sum()) if r.sum() > 0 else nan

    return {
        "traverse_s": float(t[i1 - 1] - t[i0]) if arrived else nan,
        "arrived": arrived,
        "depart_delay_s": delay,
        "up_max_share": up["max_share"],
        "up_any_share": up["any_share"],
        "up_cells": up["congested_cells"],
        "peak": stats["peak"],
        "peak_cell": stats["peak_cell"],
        "down_max_share": down["max_share"],
        "down_peak": down["peak"],
        "down_mean_speed": wmean(rho[:, n_main:], vbar[:, n_main:]),
        "up_mean_speed": wmean(rho[:, :n_main], vbar[:, :n_main]),
        "jam_at_entry": float(rho[0, :n_main].max()),
        "discharge_rate": _rate(df, "discharged", float(t[i0]), float(t[i1 - 1])),
        "entered_rate": _rate(df, "entered", float(t[i0]), float(t[i1 - 1])),
        "preheat_max": float(df["n_preheat"].iloc[i0:i1].max()),
    }


ACCEPTANCE: dict[str, float] = {
    "up_share_min": 0.4,
    "peak_min": 14.0,
    "peak_max": 20.0,
    "down_peak_max": 10.0,
    "down_speed_min": 8.0,
    "jam_at_entry_min": 10.0,
    "traverse_min": 100.0,
    "traverse_max": 400.0,
    "depart_delay_max": 30.0,
}
"""Thresholds of :func:`acceptance`: the Fig. 6 congestion pattern, in numbers."""


def acceptance(summary: dict[str, Any],
               limits: dict[str, float] | None = None) -> dict[str, bool]:
    """Which acceptance criteria an :func:`episode_summary` meets.

    Args:
        summary: the output of :func:`episode_summary`.
        limits: thresholds, default :data:`ACCEPTANCE`.

    Returns:
        ``up_share`` (a three-lane cell above 10 veh/cell for at least ``up_share_min`` of
        the traverse), ``peak`` (peak density in ``[peak_min, peak_max]``), ``downstream``
        (two-lane cells below ``down_peak_max`` and moving faster than ``down_speed_min``),
        ``jam_at_entry`` (a three-lane cell at or above ``jam_at_entry_min`` when the platoon
        enters), ``traverse`` (in ``[traverse_min, traverse_max]`` s), ``insertion`` (the
        platoon's departure delayed by at most ``depart_delay_max`` s) and ``all``.
    """
    lim = {**ACCEPTANCE, **(limits or {})}
    s = summary

    def ge(key: str, lo: float) -> bool:
        return bool(np.isfinite(s[key]) and s[key] >= lo)

    def within(key: str, lo: float, hi: float) -> bool:
        return bool(np.isfinite(s[key]) and lo <= s[key] <= hi)

    out = {
        "up_share": ge("up_max_share", lim["up_share_min"]),
        "peak": within("peak", lim["peak_min"], lim["peak_max"]),
        "downstream": bool(np.isfinite(s["down_peak"]) and s["down_peak"] < lim["down_peak_max"]
                           and ge("down_mean_speed", lim["down_speed_min"])),
        "jam_at_entry": ge("jam_at_entry", lim["jam_at_entry_min"]),
        "traverse": within("traverse_s", lim["traverse_min"], lim["traverse_max"]),
        "insertion": bool(np.isfinite(s["depart_delay_s"])
                          and s["depart_delay_s"] <= lim["depart_delay_max"]),
    }
    out["all"] = all(out.values())
    return out
