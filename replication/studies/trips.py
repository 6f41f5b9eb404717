"""The road over longer windows and over a fixed set of trips.

The network measures of :mod:`replication.studies.evaluation` count what happens on the road
during a fixed window. Two things can game them: SUMO burns no fuel for a vehicle waiting to
be inserted, so a controller that holds the platoon at the entry moves vehicles off the road
into the insertion backlog and "saves" their fuel (charged here at SUMO's idling rate,
:func:`replication.studies.evaluation.idle_rate`); and whatever the platoon causes after the
window ends is not counted. So every controller of the held-out states is also rolled out
once for longer (:func:`replication.studies.evaluation.record_controller` with ``trips``):

- the road's measures at the windows ``(ev.window, *ev.long_windows)``, all from that one
  rollout, whose first ``ev.window`` seconds are exactly the window's;
- the fixed trip set: every human-driven vehicle SUMO loads during ``ev.window`` (its desired
  departure in the window; SUMO loads at a fixed rate whatever the platoon does, so every
  controller has the same set), followed until it leaves the road (or ``ev.trip_cap``):
  its time spent from the desired departure (the insertion wait included) and its fuel (on
  the road from SUMO, waiting at the idling rate), plus the platoon's fuel.

The identity behind the window's total time spent: with the same vehicles loaded, the time
spent by controller A minus that of B over a window is ``dt`` times the sum over its steps of
B's minus A's cumulative arrivals (the vehicles already off the road), tested against SUMO's
own ``--summary-output`` in ``tests/test_trips.py``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from replication.config import EnvConfig, EvalConfig
from replication.sim.rollout import read_recording
from replication.studies.evaluation import (
    BASELINE,
    Controller,
    _backlog_measures,
    _bootstrap,
    _check_episodes,
    _mean_difference,
    _reduction_of_means,
    backlog_fuel_L,
    record_controller,
    record_windows,
    reference_controllers,
    road_totals,
    trips_recording_key,
    trips_recording_path,
)

__all__ = ["trip_controllers", "trip_metrics", "evaluate_trips", "window_summary",
           "WINDOW_MEASURES", "TRIP_MEASURES", "load_trips", "windows"]

WINDOW_MEASURES = ("tts_vehh", "fuel_all_L", "fuel_all_backlog_L", "discharged")
"""The road's measures at every window: ``<measure>_w<seconds>`` in :func:`trip_metrics`."""
TRIP_MEASURES = ("trip_tts_vehh", "trip_fuel_all_L")
"""The fixed trip set's measures compared with Krauss (:func:`trip_metrics`)."""


def windows(ev: EvalConfig) -> tuple[float, ...]:
    """The windows measured, s: ``ev.window`` and ``ev.long_windows``, each once, in order."""
    return tuple(sorted({float(ev.window), *map(float, ev.long_windows)}))


def trip_controllers(controllers: Iterable[Controller], ev: EvalConfig) -> list[Controller]:
    """``controllers`` and the references of ``ev.trip_references`` not among them."""
    out = list(controllers)
    names = {c.name for c in out}
    extra = EvalConfig(references=("krauss", *ev.trip_references))
    out += [c for c in reference_controllers(extra) if c.name not in names]
    return out


def load_trips(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig,
               root: Path | None = None) -> pd.DataFrame:
    """The verified trip-set recording of one controller and state (simulated now if
    missing or damaged)."""
    path = trips_recording_path(cfg, ctrl, episode, ev, root)
    key = trips_recording_key(cfg, ctrl, episode, ev)
    record_controller(cfg, ctrl, [episode], ev, root, trips=True)  # reuses an intact one
    return read_recording(path, key)


def trip_metrics(df: pd.DataFrame, cfg: EnvConfig, ev: EvalConfig) -> dict[str, Any]:
    """The measures of one trip-set recording.

    Args:
        df: one recording of ``record_controller(..., trips=True)``.
        cfg: the environment.
        ev: the evaluation (window, longer windows, cap).

    Returns:
        The identity columns and ``episode``; for each window ``W`` of
        ``(ev.window, *ev.long_windows)``: ``tts_vehh_w<W>`` (human-driven vehicles on the road
        and waiting, veh h), ``fuel_all_L_w<W>`` (SUMO's fuel of every vehicle on the road, L),
        ``fuel_all_backlog_L_w<W>`` (plus the backlog at the idling rate) and
        ``discharged_w<W>``; the trip set's ``trip_n`` (vehicles loaded during the window),
        ``trip_tts_vehh`` (their time from desired departure until they leave, veh h),
        ``trip_wait_vehh`` (the part spent waiting to be inserted), ``trip_fuel_hdv_L`` (their
        fuel on the road), ``trip_fuel_backlog_L`` (their wait at the idling rate),
        ``trip_fuel_all_L`` (both plus the platoon's fuel over the rollout),
        ``trip_unfinished`` (still waiting or on the road at the cap) and ``rollout_s`` (the
        rollout's length, s).
    """
    dt, hours = cfg.scenario.dt, cfg.scenario.dt / 3600.0
    first = df.iloc[0]
    out: dict[str, Any] = {k: first[k] for k in ("controller", "method", "algo", "seed",
                                                 "run_dir", "episode")}
    out["episode"], out["seed"] = int(out["episode"]), int(out["seed"])
    for w in windows(ev):
        part = df[df["step"] <= round(w / dt)]  # the first w seconds: that window's recording
        m = road_totals(part, cfg)
        m.update(_backlog_measures(part, cfg, m["fuel_all_L"]))
        out.update({f"{key}_w{w:g}": m[key] for key in WINDOW_MEASURES})
    body = df[df["step"] > 0]
    wait = body["trip_pending"].to_numpy()
    fuel_hdv = float(body["trip_fuel"].sum()) / 1000.0
    backlog = backlog_fuel_L(wait, cfg)
    out.update({"trip_n": int(body["trip_loaded"].sum()),
                "trip_tts_vehh": float((body["trip_pending"] + body["trip_road"]).sum()) * hours,
                "trip_wait_vehh": float(wait.sum()) * hours,
                "trip_fuel_hdv_L": fuel_hdv, "trip_fuel_backlog_L": backlog,
                "trip_fuel_all_L": fuel_hdv + backlog
                + float(body["fuel_platoon"].sum()) / 1000.0,
                "trip_unfinished": int(body["trip_pending"].iloc[-1] + body["trip_road"].iloc[-1]),
                "rollout_s": float(len(body)) * dt})
    return out


def evaluate_trips(cfg: EnvConfig, controllers: Iterable[Controller], episodes: Sequence[int],
                   ev: EvalConfig, root: Path | None = None, workers: int | None = None
                   ) -> pd.DataFrame:
    """Record (or reuse) the trip-set rollout of every controller on ``episodes`` and return
    one :func:`trip_metrics` row per controller and state (with ``inflow``).

    Raises:
        ConfigError: for a window, longer window or cap the environment cannot run (before
            any simulation).
    """
    ev.check_env(cfg, len(episodes))
    ev.check_trips(cfg)
    controllers = list(controllers)
    _check_episodes(cfg, episodes)
    record_windows([(cfg, c, i) for c in controllers for i in episodes], ev, root, workers,
                   label="trip set", trips=True)
    rows = []
    for ctrl in controllers:
        for i in episodes:
            row = trip_metrics(load_trips(cfg, ctrl, i, ev, root), cfg, ev)
            rows.append({**row, **ctrl.identity(), "inflow": cfg.scenario.inflow})
    return pd.DataFrame(rows)


def window_summary(metrics: pd.DataFrame, ev: EvalConfig) -> pd.DataFrame:
    """Every method against Krauss on the same states, per window and for the trip set.

    Returns:
        One row per method and measure: ``method``, ``measure`` (``tts_vehh``, ``fuel_all_L``,
        ``fuel_all_backlog_L``, ``discharged``, ``trip_tts_vehh``, ``trip_fuel_all_L``),
        ``window`` (s; for the trip set, the window its vehicles were loaded in), ``n``,
        ``mean``, ``krauss_mean``, ``vs_krauss`` (positive = better: the reduction in %
        against Krauss; for ``discharged`` the mean paired gain in vehicles) with ``ci_low`` /
        ``ci_high`` (paired bootstrap, ``ev.confidence``), and ``unfinished_mean`` (trip-set
        vehicles still on the road at the cap, mean per state).
    """
    base = metrics[metrics["controller"] == BASELINE].set_index("episode")
    specs = [(f"{m}_w{w:g}", m, w) for w in windows(ev)
             for m in WINDOW_MEASURES] + [(m, m, ev.window) for m in TRIP_MEASURES]
    rows = []
    for method, g in metrics.groupby("method", sort=False):
        for col, measure, w in specs:
            x = g[col].to_numpy(dtype=float)
            b = base[col].reindex(g["episode"]).to_numpy(dtype=float)
            stat = _mean_difference if measure == "discharged" else _reduction_of_means
            value, lo, hi = _bootstrap(stat, x, b, ev.confidence, 0)
            rows.append({"method": method, "measure": measure, "window": w, "n": len(g),
                         "mean": float(x.mean()), "krauss_mean": float(b.mean()),
                         "vs_krauss": value, "ci_low": lo, "ci_high": hi,
                         "unfinished_mean": float(g["trip_unfinished"].mean())})
    return pd.DataFrame(rows)
