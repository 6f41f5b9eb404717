"""The map of the road's limit over demand and roads (issue 35 item 3), resumable.

A **point** is a road (a scenario variant: the literal road ``paper``, ``calibrated``,
``capacity_drop``) at a constant demand, or at a demand peak (``peak_inflow`` from the start
until :attr:`MapConfig.peak_hold` seconds after the platoon departs, then ``inflow``: the jam
forms during the warm-up, the platoon enters it, and it clears within the window, as in the
paper's Fig. 6). Each point is measured on the same held-out warm-up seeds as the paper
profile's evaluation (the first :attr:`MapConfig.states`), every controller on the same states:
Krauss, no platoon, full speed, holding 8 m/s (the references of
:data:`replication.pipeline.limit_search.LIMIT_REFERENCES`) and the five fixed rules the
limit's searches start with (:data:`replication.studies.limit.SEED_PLAN_NAMES`), over the
limit's 1200 s window. Then per point the bound (:func:`replication.pipeline.limit_bound.
write_bound`): at most this much less time than Krauss is possible under the exit's measured
envelope. The points of :attr:`MapConfig.searched` are also searched with CMA-ES over the
plan family (their own folder, ``<point>-cmaes``), whose best joins the found side.

Every point is a folder of the limit's kind under ``data/results/limit-map/`` (one JSON per
state, written atomically, with a manifest; :mod:`replication.pipeline.limit_search`): a rerun
reuses every finished state. :func:`write_map` then writes ``map.csv``, one row per point,
controller and measure, and the map's manifest. Nothing here trains; the trained policies are
not measured here (they were trained on the paper profile's road and demand).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import VARIANTS, ConfigError, EnvConfig, _check, _check_int

__all__ = ["MapPoint", "MapConfig", "map_dir", "point_env", "run_map", "write_map",
           "committed_searches",
           "read_map", "map_capacities", "map_figure", "limit_map_figure", "headroom",
           "MAP_PLANS", "MAP_FIX"]

MAP_FIX = ("PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_map.py (resumable; "
           "docs/benchmarks.md has its cost)")
"""The command that rebuilds the map's folders."""

MAP_PLANS = ("no_platoon", "rule_full_speed", "rule_hold_8", "rule_crawl_4",
             "rule_stand_entry", "rule_stand_before_drop", "limit", "limit_perturbed")
"""The controllers of ``map.csv`` against Krauss: no platoon, the five fixed rules and the
best found (``limit``: the best of the fixed rules and, at a searched point, of the search;
``limit_perturbed``: its perturbed replays, at searched points)."""


def map_dir() -> Path:
    """Where the committed map lives: ``data/results/limit-map/``."""
    from replication.sim.scenario import data_dir

    return data_dir() / "results" / "limit-map"


@dataclass(frozen=True)
class MapPoint:
    """One road and demand of the map."""

    road: str
    """Scenario variant (a name of :data:`replication.config.VARIANTS`)."""
    inflow: float
    """Demand, veh/h: throughout, or before and after the peak."""
    peak_inflow: float = 0.0
    """Demand of the peak, veh/h (0: no peak)."""

    @property
    def name(self) -> str:
        """The point's folder name: ``<road>-<inflow>`` or ``<road>-peak<peak>-<inflow>``."""
        if self.peak_inflow > 0:
            return f"{self.road}-peak{self.peak_inflow:g}-{self.inflow:g}"
        return f"{self.road}-{self.inflow:g}"

    @property
    def demand(self) -> float:
        """The demand the point is placed at on the map's axis: the peak's, or the constant
        one, veh/h."""
        return self.peak_inflow if self.peak_inflow > 0 else self.inflow


_ROADS = ("paper", "calibrated", "capacity_drop")


@dataclass(frozen=True)
class MapConfig:
    """Which points the map measures, and how (saved as the map's ``config.json``)."""

    demands: tuple[tuple[str, tuple[float, ...]], ...] = (
        ("paper", (2800.0, 3200.0, 3550.0, 3900.0, 4250.0, 5000.0)),
        ("calibrated", (2400.0, 2700.0, 3000.0, 3300.0, 3600.0, 4200.0)),
        ("capacity_drop", (2400.0, 2700.0, 3000.0, 3300.0, 3600.0, 4200.0)),
    )  # issue 35 item 3: at least six demands per road, from well below C to well above
    """Per road, the constant demands, veh/h. C (``capacity_drop.csv``, notebook 01) is about
    3000 veh/h on the calibrated and capacity-drop roads and 3540 (insertion's limit: the
    literal road never queues) on the literal one: each grid runs from 0.8 C to 1.4 C, and
    the calibrated road's 3600 is the paper profile's own demand (Sec. 4.1)."""
    peaks: tuple[tuple[str, float, float], ...] = (
        ("paper", 4250.0, 2800.0),
        ("calibrated", 3600.0, 2400.0),
        ("capacity_drop", 3600.0, 2400.0),
    )
    """Per road, a demand peak: (road, the peak's demand, the demand after it), veh/h; about
    1.2 C, then 0.8 C."""
    peak_hold: float = 300.0
    """Seconds of the window (after the platoon departs) that the peak still lasts."""
    states: int = 16  # issue 35 item 3: at least 16 paired held-out states per point
    """Held-out states per point (the first of the paper profile's held-out seeds)."""
    window: float = 1200.0
    """Seconds of the window measured (the limit's, A-35-B1); 600 and 900 s are its first
    steps."""
    searched: tuple[str, ...] = ()
    """Names of the points (:attr:`MapPoint.name`) also searched with CMA-ES."""
    search_trials: int = 23
    """Plans per state of a searched point: the five fixed rules, then two CMA-ES
    generations of nine."""
    search_perturbations: int = 2
    """Perturbed replays of a searched point's best plans (the perturbation check)."""
    idle_rate_ml_s: float = 0.6646
    """Fuel of an idling vehicle, ml/s, charged per vehicle-second waiting to be inserted
    (SUMO's, measured on the calibrated road: the committed limit's ``--idle-rate``; the
    emission class is the same on every road)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "demands", tuple((str(r), tuple(float(d) for d in ds))
                                                  for r, ds in self.demands))
        object.__setattr__(self, "peaks", tuple((str(r), float(p), float(a))
                                                for r, p, a in self.peaks))
        object.__setattr__(self, "searched", tuple(self.searched))
        for road, ds in self.demands:
            if road not in VARIANTS:
                raise ConfigError(f"demands: road must be one of {', '.join(VARIANTS)}, got "
                                  f"{road!r}")
            for d in ds:
                _check(f"demands of {road}", d, 0.0, 20_000.0, lo_open=True, unit="veh/h")
        for road, peak, after in self.peaks:
            if road not in VARIANTS:
                raise ConfigError(f"peaks: road must be one of {', '.join(VARIANTS)}, got "
                                  f"{road!r}")
            _check(f"peak demand of {road}", peak, 0.0, 20_000.0, lo_open=True, unit="veh/h")
            _check(f"demand after the peak of {road}", after, 0.0, peak, unit="veh/h")
        _check("peak_hold", self.peak_hold, 0.0, self.window, lo_open=True, unit="s")
        _check_int("states", self.states, 1, 64)
        _check("window", self.window, 400.0, 3600.0, unit="s")
        _check_int("search_trials", self.search_trials, 5)
        _check_int("search_perturbations", self.search_perturbations, 0)
        _check("idle_rate_ml_s", self.idle_rate_ml_s, 0.0, 10.0)
        names = [p.name for p in self.points()]
        unknown = sorted(set(self.searched) - set(names))
        if unknown:
            raise ConfigError(f"searched: no such point {unknown}; points: {', '.join(names)}")

    def points(self) -> list[MapPoint]:
        """Every point: each road's demands, then its peak."""
        out = [MapPoint(r, d) for r, ds in self.demands for d in ds]
        return out + [MapPoint(r, after, peak) for r, peak, after in self.peaks]

    def search(self, searched: bool) -> Any:
        """The :class:`replication.studies.limit.SearchConfig` of a point: the five fixed
        rules alone, or (``searched``) followed by CMA-ES."""
        from replication.studies.limit import SEED_PLAN_NAMES, SearchConfig

        return SearchConfig(trials=self.search_trials if searched else len(SEED_PLAN_NAMES),
                            perturbations=self.search_perturbations if searched else 0,
                            window=self.window, report_windows=(600.0, 900.0),
                            method="cmaes", idle_rate_ml_s=self.idle_rate_ml_s)


def point_env(point: MapPoint, config: MapConfig | None = None) -> EnvConfig:
    """The held-out environment of ``point``: the paper profile's evaluation environment
    (its held-out seeds, pool and episode) on ``point.road`` at its demand; the calibrated
    road at 3600 veh/h is exactly the profile's own (so its recordings are the evaluation's).
    """
    from replication.pipeline.experiments import EVAL_SEED_OFFSET, env_config, evaluation_env_config

    config = config if config is not None else MapConfig()
    base = evaluation_env_config("paper")
    fields: dict[str, Any] = {"variant": point.road, "inflow": point.inflow}
    cfg = env_config("paper", **fields)
    if point.peak_inflow > 0:
        end = cfg.scenario.control_start_time + config.peak_hold
        cfg = dataclasses.replace(cfg, scenario=dataclasses.replace(
            cfg.scenario, peak_inflow=point.peak_inflow, peak_begin=0.0, peak_end=end))
    return dataclasses.replace(cfg, n_warmup_states=base.n_warmup_states,
                               scenario=dataclasses.replace(
                                   cfg.scenario, seed=cfg.scenario.seed + EVAL_SEED_OFFSET))


def _point_folders(out: Path, point: MapPoint) -> tuple[Path, Path]:
    return out / point.name, out / f"{point.name}-cmaes"


def run_map(config: MapConfig | None = None, out: Path | None = None, workers: int = 1,
            only: Sequence[str] | None = None, bound: bool = True) -> list[dict[str, Any]]:
    """Measure every point not finished under ``out`` (resumable), then its bound.

    Args:
        config: the map (default :class:`MapConfig`).
        out: the map's folder (default :func:`map_dir`).
        workers: processes per point, one state each at a time.
        only: names of the points to measure now (default all).
        bound: write each point's ``bound.csv`` once its states are measured.

    Returns:
        One dict per point measured now: ``point``, ``searched`` and ``reused`` state counts,
        and the wall seconds.

    Raises:
        ConfigError: a bad setting or an unknown point (before any simulation).
    """
    import time

    from replication.pipeline.limit_bound import write_bound
    from replication.pipeline.limit_report import write_summary
    from replication.pipeline.limit_search import run_limit_search

    config = config if config is not None else MapConfig()
    out = Path(out) if out is not None else map_dir()
    names = [p.name for p in config.points()]
    unknown = sorted(set(only or ()) - set(names))
    if unknown:
        raise ConfigError(f"only: no such point {unknown}; points: {', '.join(names)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    out.mkdir(parents=True, exist_ok=True)
    from replication.config import to_dict
    from replication.io import atomic_write_json

    atomic_write_json(out / "config.json", to_dict(config))
    done = []
    for point in config.points():
        if only and point.name not in only:
            continue
        env = point_env(point, config)
        t0 = time.perf_counter()
        home, searched = _point_folders(out, point)
        res = run_limit_search("paper", list(range(config.states)), config.search(False),
                               home, workers=workers, with_trained=False, env=env)
        write_summary(home)
        if point.name in config.searched:
            more = run_limit_search("paper", list(range(config.states)), config.search(True),
                                    searched, workers=workers, with_trained=False, env=env)
            write_summary(searched)
            res["searched"] += more["searched"]
        if bound:
            others = [searched] if searched.is_dir() else []
            write_bound("paper", home, others + committed_searches(env))
        done.append({"point": point.name, "searched": len(res["searched"]),
                     "reused": len(res["reused"]), "wall_s": time.perf_counter() - t0})
        print(f"map: {point.name}: {len(res['searched'])} states measured, "
              f"{len(res['reused'])} reused, {done[-1]['wall_s']:.0f} s", flush=True)
    return done


def committed_searches(env: EnvConfig) -> list[Path]:
    """The committed searches of the limit (:data:`replication.pipeline.limit_bound.
    SEARCHES`) that ran on ``env`` itself: the calibrated road at 3600 veh/h is the paper
    profile's held-out evaluation, whose 2784 searched plans join that point's best found."""
    from replication.config import config_hash
    from replication.pipeline.limit_bound import SEARCHES
    from replication.sim.scenario import data_dir

    out = []
    for _, name in SEARCHES:
        folder = data_dir() / "results" / name
        conf = folder / "config.json"
        if (folder / "manifest.json").is_file() and conf.is_file():
            if json.loads(conf.read_text()).get("env_hash") == config_hash(env):
                out.append(folder)
    return out


def map_capacities(profile: str = "paper") -> dict[str, float]:
    """Each road's C, veh/h: the highest flow carried without a breakdown
    (``capacity_drop.csv`` of notebook 01, read through the profile's manifest)."""
    from replication.pipeline.artifacts import Artifacts

    t = Artifacts.of(profile).read("capacity_drop")
    return {str(r.variant): float(r.capacity) for r in t.itertuples()}


def _point_rows(point: MapPoint, folder: Path, searched: Path | None, window: float
                ) -> list[dict[str, Any]]:
    from replication.pipeline.limit_bound import bracket_summary
    from replication.pipeline.limit_report import read_table

    s = read_table(folder, "summary.csv")
    b = read_table(folder, "bound.csv")
    if s is None or b is None:
        raise FileNotFoundError(f"{folder} has no summary.csv or bound.csv in its manifest; "
                                f"run {MAP_FIX}")
    if searched is not None:  # the searched best replaces the fixed rules'
        s2 = read_table(searched, "summary.csv")
        s = pd.concat([s[~s["plan"].isin(["limit", "limit_perturbed", "limit_fuel",
                                          "limit_fuel_perturbed"])],
                       s2[s2["plan"].isin(["limit", "limit_perturbed", "limit_fuel",
                                           "limit_fuel_perturbed"])]])
    s = s[(s["window"] == window) & (s["against"] == "krauss")]
    br = bracket_summary(b)
    br = br[br["window"] == window].iloc[0]
    rows = []
    for measure, plans in (("tts_vehh", MAP_PLANS), ("fuel_corrected_L", MAP_PLANS)):
        for plan in plans:
            if measure == "fuel_corrected_L" and plan.startswith("limit"):
                plan = plan.replace("limit", "limit_fuel")
            if measure == "tts_vehh" and plan == "limit":  # every search's plans (bound.csv)
                rows.append({"measure": measure, "controller": plan, "n": int(br["n"]),
                             "gain_pct": float(br["found_pct"]),
                             "ci_low": float(br["found_ci_low"]),
                             "ci_high": float(br["found_ci_high"]), "plans": int(br["plans"])})
                continue
            r = s[(s["measure"] == measure) & (s["plan"] == plan)]
            if r.empty:
                continue
            r = r.iloc[0]
            rows.append({"measure": measure, "controller": plan, "n": int(r["n"]),
                         "krauss": float(r["mean_against"]), "mean": float(r["mean"]),
                         "gain_pct": float(r["reduction_pct"]), "ci_low": float(r["ci_low"]),
                         "ci_high": float(r["ci_high"])})
        if measure == "tts_vehh":
            rows.append({"measure": measure, "controller": "bound", "n": int(br["n"]),
                         "gain_pct": float(br["bound_pct"]), "ci_low": float(br["bound_ci_low"]),
                         "ci_high": float(br["bound_ci_high"]),
                         "below_bound": int(br["below_bound"]), "plans": int(br["plans"])})
    return [{"point": point.name, "road": point.road, "inflow": point.inflow,
             "peak_inflow": point.peak_inflow, "demand": point.demand,
             "searched": searched is not None, "window": window, **r} for r in rows]


def write_map(config: MapConfig | None = None, out: Path | None = None,
              profile: str = "paper", capacities: dict[str, float] | None = None
              ) -> pd.DataFrame:
    """Write ``map.csv`` (one row per point, controller and measure: the gain against
    Krauss in % with its paired interval, ``d_over_c`` the point's demand over its road's C)
    and the map's manifest, from the points' verified folders.

    Args:
        config: the map.
        out: the map's folder.
        profile: whose ``capacity_drop.csv`` gives each road's C.
        capacities: each road's C, veh/h, instead (a test's).

    Raises:
        FileNotFoundError: a point not measured yet (names the command).
    """
    from replication.config import to_dict
    from replication.io import atomic_to_csv, atomic_write_json, write_manifest

    config = config if config is not None else MapConfig()
    out = Path(out) if out is not None else map_dir()
    caps = capacities if capacities is not None else map_capacities(profile)
    rows = []
    for point in config.points():
        home, searched = _point_folders(out, point)
        adopted = searched if (searched / "manifest.json").is_file() else None
        for r in _point_rows(point, home, adopted, config.window):
            rows.append({**r, "capacity": caps[point.road],
                         "d_over_c": point.demand / caps[point.road]})
    table = pd.DataFrame(rows)
    atomic_write_json(out / "config.json", to_dict(config))
    atomic_to_csv(table, out / "map.csv")
    write_manifest(out, ["config.json", "map.csv"],
                   extra={"rebuild": MAP_FIX, "points": [p.name for p in config.points()]})
    return table


def read_map(out: Path | None = None) -> pd.DataFrame | None:
    """``map.csv`` through the map's manifest; None when the map was not built."""
    from replication.io import read_verified, verify_manifest

    out = Path(out) if out is not None else map_dir()
    if not (out / "manifest.json").is_file():
        return None
    files = verify_manifest(out, f"run {MAP_FIX}", required=("map.csv",))
    import io

    return pd.read_csv(io.BytesIO(read_verified(out / "map.csv", files["map.csv"],
                                                f"run {MAP_FIX}")))


def headroom(table: pd.DataFrame) -> pd.DataFrame:
    """Per point: the bracket of total time spent (``found``: the best found, ``bound``: at
    most possible) and no platoon's gain, % less than Krauss, sorted by the bound."""
    t = table[table["measure"] == "tts_vehh"]
    wide = t.pivot_table(index=["point", "road", "demand", "d_over_c", "peak_inflow"],
                         columns="controller", values="gain_pct").reset_index()
    wide = wide.rename(columns={"limit": "found"})
    rules = [c for c in wide.columns if str(c).startswith("rule_")]
    wide["best_rule"] = wide[rules].max(axis=1) if rules else np.nan
    return wide.sort_values("bound", ascending=False).reset_index(drop=True)


def map_figure(table: pd.DataFrame, path: Path) -> Path:
    """The map: gain against d / C, one column per road, total time spent above and
    corrected fuel below (positive: less than Krauss): the bound and the best found as the
    bracket, no platoon and the best fixed rule; the peak drawn at its peak's d / C."""
    from replication.pipeline.plots.canvas import _new_figure, _save

    roads = [r for r in _ROADS if r in set(table["road"])]
    fig = _new_figure(4.2 * len(roads), 6.4)
    axes = fig.subplots(2, len(roads), squeeze=False, sharex="col")
    from replication.studies.capacity import road_name

    for j, road in enumerate(roads):
        t = table[table["road"] == road]
        for i, measure in enumerate(("tts_vehh", "fuel_corrected_L")):
            ax = axes[i][j]
            m = t[t["measure"] == measure]
            const = m[m["peak_inflow"] == 0]
            peak = m[m["peak_inflow"] > 0]
            styles = (("bound", "at most possible (bound)", "C3", "v"),
                      ("limit" if measure == "tts_vehh" else "limit_fuel",
                       "best found", "C0", "o"),
                      ("no_platoon", "no platoon", "C2", "s"))
            for ctrl, label, colour, marker in styles:
                c = const[const["controller"] == ctrl].sort_values("d_over_c")
                if c.empty:
                    continue
                ax.plot(c["d_over_c"], c["gain_pct"], marker=marker, color=colour, label=label)
                ax.fill_between(c["d_over_c"], c["ci_low"], c["ci_high"], color=colour,
                                alpha=0.15, linewidth=0)
                p = peak[peak["controller"] == ctrl]
                ax.errorbar(p["d_over_c"], p["gain_pct"],
                            yerr=[p["gain_pct"] - p["ci_low"], p["ci_high"] - p["gain_pct"]],
                            fmt=marker, color=colour, mfc="white", ms=8, capsize=3)
            ax.axhline(0.0, color="0.5", linewidth=0.8)
            ax.axvline(1.0, color="0.7", linewidth=0.8, linestyle=":")
            if i == 0:
                ax.set_title(road_name(road))
            if j == 0:
                from replication.pipeline.style import reduction_label

                ax.set_ylabel(reduction_label("time spent" if i == 0 else "fuel + backlog"))
            if i == 1:
                ax.set_xlabel("demand / C")
    axes[0][0].legend(fontsize=8, loc="best")
    fig.suptitle("Where one platoon can help: the bracket over demand (positive = better; "
                 "open markers: the demand peak, at its peak demand)", fontsize=11)
    return _save(fig, path)





def limit_map_figure(profile: Any, path: Path, out: Path | None = None) -> Path | None:
    """The map's figure (:func:`map_figure`) for the ``paper`` profile from the committed
    map, read through its manifest; None elsewhere or without the map."""
    if getattr(profile, "key", profile) != "paper":
        return None
    table = read_map(out)
    return None if table is None else map_figure(table, path)
