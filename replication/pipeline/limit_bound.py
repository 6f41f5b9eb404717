"""The limit from both sides: the best plans found and a bound no plan can beat (issue 35).

:func:`write_bound` measures, on every state of the committed search, the exit's envelope
from the recorded windows of every controller the search measured (Krauss, no platoon, full
speed, holding 8 m/s, the trained policies; :func:`replication.studies.bound.envelope`) and
writes ``bound.csv`` (per state and window: Krauss's total time spent, the least any
controller can reach under the measured envelope and under Krauss's headway alone, the best
found by every search and how many searched plans fall below the bound: none may) and
``envelope.csv`` beside the search's files. :func:`convergence_table` reads the searches'
trials into best-so-far curves. Nothing here searches; :func:`write_bound` simulates only the
reference windows that are not recorded yet (``scripts/run_limit_search.py --bound``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.io import atomic_to_csv

__all__ = ["write_bound", "searched_env", "searched_tts", "convergence_table", "bracket_summary",
           "bracket_text", "limit_figures", "SEARCHES"]

SEARCHES = (("tpe", "limit"), ("cmaes", "limit-cmaes"), ("tpe 600 s", "limit-600"))
"""The searches of the limit (method label, folder under ``data/results/``): TPE over the
1200 s window (the committed one of issue 21), CMA-ES over the same family and window, and
TPE minimising the 600 s window."""


def _states(folder: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    from replication.pipeline.limit_report import read_states

    return read_states(folder)


def searched_tts(folders: Sequence[Path], window: float) -> pd.DataFrame:
    """Every plan measured by the searches in ``folders`` over ``window``: one row per state,
    search and plan (the trials, then the perturbed replays of the best plans), with
    ``tts_vehh``; searches that did not measure ``window`` are left out."""
    rows = []
    key = f"{window:g}"
    for folder in folders:
        if not (Path(folder) / "manifest.json").is_file():  # a search under way: not adopted
            continue
        conf, states = _states(folder)
        method = conf["search"].get("method", "tpe")
        own = float(conf["search"]["window"])
        for doc in states:
            plans = [(t["number"], t["measures"]) for t in doc["trials"]]
            for name in ("best", "best_fuel"):
                plans += [(-1, r["measures"]) for r in doc[name]["perturbed"]]
            for number, m in plans:
                if key in m:
                    rows.append({"state": int(doc["state"]), "folder": Path(folder).name,
                                 "method": method, "search_window": own,
                                 "trial": int(number), "tts_vehh": float(m[key]["tts_vehh"])})
    return pd.DataFrame(rows)


def searched_env(conf: dict[str, Any]) -> Any:
    """The environment a search ran on, rebuilt from its ``config.json`` (``env``) and
    checked against the hash it was saved with.

    Raises:
        ArtifactError: the rebuilt environment hashes otherwise (another version's fields).
    """
    from replication.config import EnvConfig, config_hash, from_dict
    from replication.io import ArtifactError

    cfg = from_dict(EnvConfig, conf["env"])
    if config_hash(cfg) != conf["env_hash"]:
        raise ArtifactError(f"the search's environment rebuilds with hash {config_hash(cfg)}, "
                            f"saved as {conf['env_hash']}")
    return cfg


def write_bound(profile: str, folder: Path, others: Sequence[Path] = ()) -> pd.DataFrame:
    """Write ``bound.csv`` and ``envelope.csv`` into the committed search's ``folder``.

    Args:
        profile: the named profile the search ran on.
        folder: the search whose states, window and reference controllers are used.
        others: further searches (folders) whose plans join the "best found" and the check.

    Returns:
        The rows of ``bound.csv``: ``state, window, tts_krauss, bound_tts, bound_pct``
        (the measured envelope's: of every reference's recording and every plan the
        searches replayed), ``headway_tts, headway_pct, headway_violations`` (Krauss's
        headway alone; violations: steps at which Krauss's own recording beats it),
        ``found_tts, found_pct`` (the least of every searched plan), ``below_bound`` (the
        searched plans under the measured bound: 0 for a bound that holds), and
        ``refs_bound_tts, refs_bound_pct, below_refs_bound``: the same bound from the
        references' recordings alone, and the plans under it (a plan that discharges faster
        than every reference: on a road with a capacity drop, the drop prevented).
    """
    from replication.config import EvalConfig
    from replication.pipeline.limit_search import _controllers
    from replication.studies import bound
    from replication.studies.evaluation import load_window

    folder = Path(folder)
    conf, states = _states(folder)
    cfg = searched_env(conf)
    sc = cfg.scenario
    window = float(conf["search"]["window"])
    windows = sorted({*map(float, conf["search"]["report_windows"]), window})
    steps = round(window / sc.dt)
    ev = EvalConfig(window=window, long_windows=())
    ctrls = _controllers(profile, bool(conf.get("trained", True)))
    recs: dict[tuple[int, str], np.ndarray] = {}
    for doc in states:
        for c in ctrls:
            df = load_window(cfg, c, int(doc["state"]), ev)
            recs[(int(doc["state"]), c.name)] = df[["n_hdv", "n_pending",
                                                    "arrived_hdv"]].to_numpy(dtype=float)
    Er = bound.envelope([bound.departures(r[:, 2]) for r in recs.values()], steps)
    from replication.pipeline.limit_report import read_table

    E = Er.copy()  # with every plan any search replayed on these states (issue 35)
    adopted = [Path(o) for o in others if (Path(o) / "manifest.json").is_file()]
    for doc in [*states, *(d for o in adopted for d in _states(o)[1])]:
        if "plan_envelope" in doc:
            E = np.maximum(E, np.asarray(doc["plan_envelope"], dtype=float)[:steps + 1])
    for o in adopted:  # another search's measured envelope on the same states (its references)
        other = read_table(o, "envelope.csv")
        if other is not None and len(other) >= steps + 1:
            E = np.maximum(E, other["measured"].to_numpy(dtype=float)[:steps + 1])
    Eh = bound.headway_envelope(steps, sc.bottleneck_lanes, sc.hdv_tau, sc.hdv_length,
                                sc.hdv_min_gap, sc.speed_limit, sc.dt)
    travel = int(np.ceil(sc.road_length / sc.speed_limit / sc.dt))
    found = {w: searched_tts([folder, *others], w) for w in windows}
    rows = []
    for doc in states:
        s = int(doc["state"])
        r = recs[(s, "krauss")]
        ws = [round(w / sc.dt) for w in windows]
        b = bound.tts_lower_bound(r[:, 0], r[:, 1], r[:, 2], E, travel, sc.dt, ws)
        br = bound.tts_lower_bound(r[:, 0], r[:, 1], r[:, 2], Er, travel, sc.dt, ws)
        bh = bound.tts_lower_bound(r[:, 0], r[:, 1], r[:, 2], Eh, travel, sc.dt, ws)
        for w, k in zip(windows, ws, strict=True):
            f = found[w]
            f = f[f["state"] == s]["tts_vehh"] if len(f) else pd.Series(dtype=float)
            tts = b[k]["tts_vehh"]
            best = float(f.min()) if len(f) else np.nan
            rows.append({"state": s, "window": w, "tts_krauss": tts,
                         "bound_tts": b[k]["tts_bound_vehh"], "bound_pct": b[k]["gain_bound_pct"],
                         "headway_tts": bh[k]["tts_bound_vehh"],
                         "headway_pct": bh[k]["gain_bound_pct"],
                         "headway_violations": bh[k]["violations"],
                         "found_tts": best, "found_pct": 100.0 * (1.0 - best / tts),
                         "plans": len(f),
                         "below_bound": int((f < b[k]["tts_bound_vehh"] - 1e-9).sum()),
                         "refs_bound_tts": br[k]["tts_bound_vehh"],
                         "refs_bound_pct": br[k]["gain_bound_pct"],
                         "below_refs_bound": int((f < br[k]["tts_bound_vehh"] - 1e-9).sum())})
    table = pd.DataFrame(rows)
    # written last: the reads above go through the folder's manifest, which lists both
    atomic_to_csv(pd.DataFrame({"lag_s": np.arange(steps + 1) * sc.dt, "measured": E,
                                "references": Er, "headway": Eh, "curves": len(recs)}),
                  folder / "envelope.csv")
    atomic_to_csv(table, folder / "bound.csv")
    from replication.pipeline.limit_report import write_summary

    write_summary(folder)  # the same tables again, and the manifest now lists the bound's
    return table


def bracket_summary(bound_csv: pd.DataFrame | Path, confidence: float = 0.95
                    ) -> pd.DataFrame:
    """Per window, the bracket over the states: ``found_pct`` (the best found, % less time
    than Krauss), ``bound_pct`` (at most possible under the measured envelope) and
    ``headway_pct``, each as the reduction of the means with a paired bootstrap interval,
    and ``below_bound`` summed."""
    from replication.studies.evaluation import reduction_intervals

    t = pd.read_csv(bound_csv) if isinstance(bound_csv, (str, Path)) else bound_csv
    rows = []
    for w, g in t.groupby("window"):
        k = g["tts_krauss"].to_numpy(dtype=float)
        row: dict[str, Any] = {"window": float(w), "n": len(g),
                               "below_bound": int(g["below_bound"].sum()),
                               "plans": int(g["plans"].sum())}
        if "below_refs_bound" in g:
            row["below_refs_bound"] = int(g["below_refs_bound"].sum())
        for col, name in (("found_tts", "found"), ("bound_tts", "bound"),
                          ("headway_tts", "headway"), ("refs_bound_tts", "refs_bound")):
            if col not in g:
                continue
            iv = reduction_intervals(g[col].to_numpy(dtype=float), k, confidence)
            row.update({f"{name}_pct": iv["of_means"], f"{name}_ci_low": iv["of_means_ci_low"],
                        f"{name}_ci_high": iv["of_means_ci_high"]})
        rows.append(row)
    return pd.DataFrame(rows)


def convergence_table(folders: Sequence[Path]) -> pd.DataFrame:
    """Best-so-far against trials, per search: the reduction of the states' summed total time
    spent against Krauss (over the search's own window) of the best plan among the first
    ``n`` trials of every state.

    Returns:
        One row per (search folder, trial count ``n``): ``folder, method, window, n,
        states, found_pct``; searches without finished states are left out.
    """
    rows = []
    for folder in folders:
        folder = Path(folder)
        if not (folder / "manifest.json").is_file():  # a search under way is not adopted
            continue
        conf, states = _states(folder)
        if not states:
            continue
        w = float(conf["search"]["window"])
        key = f"{w:g}"
        method = conf["search"].get("method", "tpe")
        n = min(len(d["trials"]) for d in states)
        tts = np.array([[t["measures"][key]["tts_vehh"] for t in d["trials"][:n]]
                        for d in states])
        krauss = np.array([d["references"]["krauss"][key]["tts_vehh"] for d in states])
        best = np.minimum.accumulate(tts, axis=1).sum(axis=0)
        for i in range(n):
            rows.append({"folder": folder.name, "method": method, "window": w, "n": i + 1,
                         "states": len(states),
                         "found_pct": 100.0 * (1.0 - best[i] / krauss.sum())})
    return pd.DataFrame(rows)


def bracket_text(folder: Path, window: float) -> dict[str, Any] | None:
    """The bracket of row N-limit over ``window``: the best found by every search and the
    bound (``bound.csv``, :func:`replication.pipeline.limit_bound.write_bound`), with the
    searches' convergence; None without ``bound.csv``."""
    from replication.pipeline.limit_report import read_table

    table = read_table(Path(folder), "bound.csv")
    if table is None:
        return None
    b = bracket_summary(table)
    row = b[b["window"] == window]
    if row.empty:
        return None
    r = row.iloc[0]
    searches = [Path(folder).parent / name for _, name in SEARCHES]
    conv = convergence_table([p for p in searches if p.is_dir()])
    tails = []
    for _name, g in conv.groupby("folder", sort=False):
        g = g.sort_values("n")
        n = int(g["n"].max())
        half = g[g["n"] == max(1, n // 2)]["found_pct"].iloc[0]
        last = g["found_pct"].iloc[-1]
        tails.append(f"{g['method'].iloc[0]} over {g['window'].iloc[0]:g} s, {n} trials on "
                     f"{int(g['states'].iloc[0])} states: {last:+.2f} %, {last - half:+.2f} "
                     f"points in its last {n - n // 2}")
    others = ", ".join(f"{w:g} s: {x.found_pct:.1f} % to {x.bound_pct:.1f} %"
                       for w, x in zip(b["window"], b.itertuples(), strict=True) if w != window)
    ours = (f"the bracket over {window:g} s, {int(r['n'])} states: at least "
            f"{r['found_pct']:.1f} % [{r['found_ci_low']:.1f}, {r['found_ci_high']:.1f}] less "
            f"time than Krauss achievable (the best of {int(r['plans'])} searched plans), at "
            f"most {r['bound_pct']:.1f} % [{r['bound_ci_low']:.1f}, {r['bound_ci_high']:.1f}] "
            f"possible under the exit's measured envelope, at most {r['headway_pct']:.0f} % "
            f"by Krauss's headway alone; {int(r['below_bound'])} searched plans below the "
            f"bound; other windows: {others}; best so far: " + "; ".join(tails))
    return {"ours": ours, "found": float(r["found_pct"]), "bound": float(r["bound_pct"]),
            "headline": f"at least {r['found_pct']:.1f} % [{r['found_ci_low']:.1f}, "
                        f"{r['found_ci_high']:.1f}] achievable, at most {r['bound_pct']:.1f} % "
                        f"[{r['bound_ci_low']:.1f}, {r['bound_ci_high']:.1f}] possible"}


def limit_figures(profile: Any, path: Path, folder: Path | None = None) -> Path | None:
    """Row N-limit's figures for the ``paper`` profile: ``fig_limit.png`` at ``path``
    (:func:`replication.pipeline.limit_report.limit_figure`) and, with ``bound.csv``,
    ``fig_limit_bracket.png`` beside it (:func:`replication.pipeline.plots.plot_limit_bracket`);
    None elsewhere or without the search."""
    from replication.pipeline.limit_report import limit_figure, read_table
    from replication.pipeline.limit_search import limit_dir
    from replication.pipeline.plots import plot_limit_bracket

    folder = Path(folder) if folder is not None else limit_dir()
    out = limit_figure(profile, path, folder)
    table = read_table(folder, "bound.csv") if out is not None else None
    if table is None:
        return out
    conv = convergence_table([p for _, name in SEARCHES if (p := folder.parent / name).is_dir()])
    conf, _ = _states(folder)
    plot_limit_bracket(bracket_summary(table), conv,
                       Path(path).with_name("fig_limit_bracket.png"),
                       float(conf["search"]["window"]))
    return out
