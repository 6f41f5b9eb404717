"""The limit's tables and the text of its report row, from the committed search alone.

:func:`state_table` reads the per-state files of :mod:`replication.pipeline.limit_search`
(``data/results/limit/state-*.json``) into one row per state, window and measure;
:func:`summary_table` pairs them against Krauss, no platoon and the trained policies with
paired bootstrap intervals; :func:`row_text` words the report's row "N-limit"
(:func:`replication.pipeline.report.road.row_limit`). Nothing here
simulates: the README's main command regenerates the row without searching again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.io import (
    ArtifactError,
    atomic_to_csv,
    read_verified,
    shown_path,
    verify_manifest,
)
from replication.studies.limit import SEED_PLAN_NAMES, Plan, corrected_fuel

__all__ = ["read_states", "state_table", "summary_table", "write_summary", "row_text",
           "plan_kinds", "verify_limit", "LIMIT_TABLES", "BOUND_TABLES", "limit_fix",
           "read_table"]

LIMIT_TABLES = ("config.json", "summary.csv", "states.csv", "plans.csv")
"""The files of a finished search its ``manifest.json`` always lists (beside its
``state-*.json``): written by :func:`write_summary`, checked by every read here."""


BOUND_TABLES = ("bound.csv", "envelope.csv")
"""The bound's tables (:func:`replication.pipeline.limit_bound.write_bound`), listed in the
manifest when the folder has them."""


def limit_fix(folder: Path) -> str:
    """What restores or rebuilds the limit's folder (the end of every error about it)."""
    shown = shown_path(folder)
    restore = (f"git checkout -- {shown}" if not Path(shown).is_absolute() else
               f"copy the repository's data/results/limit to {shown}")
    return (f"restore it ({restore}) or rebuild it from its states: "
            f"PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_search.py --out {shown} "
            f"with the search's settings (docs/benchmarks.md, \"The limit's search\"; finished "
            f"states are reused, the tables and the manifest rewritten)")


def verify_limit(folder: Path) -> dict[str, str]:
    """Check the limit's folder against its ``manifest.json`` (every file it lists, and that
    it lists the tables and at least one state); return its ``files``.

    Raises:
        ArtifactError: the folder, its manifest or a file it lists is missing, damaged or
            edited (naming the file and the command that rebuilds it).
    """
    folder = Path(folder)
    fix = limit_fix(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder} is missing: the report's row N-limit is built from the "
                            f"committed search there; {fix}")
    files = verify_manifest(folder, fix, required=LIMIT_TABLES)
    if not any(n.startswith("state-") for n in files):
        raise ArtifactError(f"{folder / 'manifest.json'} lists no state-*.json (a search "
                            f"without states is never adopted); {fix}")
    return files


def _read_json(path: Path, digest: str | None, fix: str) -> Any:
    data = path.read_bytes() if digest is None else read_verified(path, digest, fix)
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path} is damaged (not valid JSON: {exc}); {fix}") from None


def read_states(folder: Path, verified: bool = True
                ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The search's ``config.json`` and its finished states, in state order.

    Args:
        folder: the search's folder.
        verified: read through the folder's manifest (:func:`verify_limit`): exactly the
            states it lists, each checked against its hash. ``False`` is for the writer of
            the manifest alone (:func:`write_summary`): every ``state-*.json`` of the
            config's ``search_hash``.

    Raises:
        ArtifactError: (verified) see :func:`verify_limit`; a listed state of another search.
        FileNotFoundError: (not verified) no ``config.json`` in ``folder``.
    """
    folder = Path(folder)
    fix = limit_fix(folder)
    if not verified:
        conf = json.loads((folder / "config.json").read_text())
        states = []
        for path in sorted(folder.glob("state-*.json")):
            doc = json.loads(path.read_text())
            if doc.get("search_hash") == conf["search_hash"]:
                states.append(doc)
        return conf, states
    files = verify_limit(folder)
    conf = _read_json(folder / "config.json", files["config.json"], fix)
    states = []
    for name in sorted(n for n in files if n.startswith("state-")):
        doc = _read_json(folder / name, files[name], fix)
        if not isinstance(doc, dict) or doc.get("search_hash") != conf.get("search_hash"):
            raise ArtifactError(f"{folder / name} is not of the search of "
                                f"{folder / 'config.json'} (search_hash); {fix}")
        states.append(doc)
    return conf, states


def read_table(folder: Path, name: str) -> pd.DataFrame | None:
    """Table ``name`` of the limit's folder through its manifest (None when the manifest
    does not list it; an edited or missing listed file is an :class:`ArtifactError`)."""
    files = verify_limit(folder)
    return _read_csv(Path(folder) / name, files[name]) if name in files else None


def _read_csv(path: Path, digest: str) -> pd.DataFrame:
    """A table of the limit's folder, read once through its manifest's hash."""
    import io

    fix = limit_fix(path.parent)
    try:
        return pd.read_csv(io.BytesIO(read_verified(path, digest, fix)))
    except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise ArtifactError(f"{path} is damaged ({exc}); {fix}") from None


def _method(name: str) -> str:
    return name.split("-seed")[0]


def _fuel(m: dict[str, float], rate: float) -> float:
    return corrected_fuel(m["fuel_all_L"], m["pending_vs"], rate)


def _values(m: dict[str, float], rate: float) -> dict[str, float]:
    return {"tts_vehh": m["tts_vehh"], "fuel_all_L": m["fuel_all_L"],
            "fuel_corrected_L": _fuel(m, rate), "discharged": m["discharged"]}


def state_table(folder: Path, idle_rate_ml_s: float | None = None, verified: bool = True
                ) -> pd.DataFrame:
    """One row per state, window and controller: tts_vehh, fuel_all_L, fuel_corrected_L
    (network fuel plus ``idle_rate_ml_s`` per waiting vehicle-second; default: the rate of
    the search's config) and discharged.

    Controllers: each reference and trained policy (trained policies averaged over their
    seeds, as ``dqn`` and ``dyna``), ``limit`` (the searched best of total time spent),
    ``limit_perturbed`` (the mean of its perturbed replays), ``limit_fuel`` and
    ``limit_fuel_perturbed`` (the same for the plan of least corrected fuel), and
    ``rule_<name>`` for each fixed rule the search starts with (``SEED_PLAN_NAMES``: the same
    plan on every state, so no hindsight).
    """
    conf, states = read_states(folder, verified)
    rate = conf["search"]["idle_rate_ml_s"] if idle_rate_ml_s is None else idle_rate_ml_s
    rows = []
    for doc in states:
        windows = list(doc["best"]["measures"])
        for w in windows:
            per: dict[str, list[dict[str, float]]] = {}
            for name, by_w in doc["references"].items():
                per.setdefault(_method(name), []).append(_values(by_w[w], rate))
            for t in doc["trials"][:len(SEED_PLAN_NAMES)]:  # the fixed rules
                per[f"rule_{SEED_PLAN_NAMES[t['number']]}"] = [_values(t["measures"][w], rate)]
            for key, label in (("best", "limit"), ("best_fuel", "limit_fuel")):
                per[label] = [_values(doc[key]["measures"][w], rate)]
                reps = [_values(r["measures"][w], rate) for r in doc[key]["perturbed"]]
                if reps:
                    per[f"{label}_perturbed"] = reps
            for ctrl, vals in per.items():
                rows.append({"state": doc["state"], "window": float(w), "controller": ctrl,
                             **{k: float(np.mean([v[k] for v in vals])) for k in vals[0]}})
    return pd.DataFrame(rows)


PLANS = ("limit", "limit_perturbed", "limit_fuel", "limit_fuel_perturbed",
         *(f"rule_{n}" for n in SEED_PLAN_NAMES))
AGAINST = ("krauss", "no_platoon", "dqn", "dyna", "max_accel", "speed_hold")
COMPARED = ("no_platoon", "dqn", "dyna")
"""Controllers also compared with the others (as ``plan``), for the row's context."""


def summary_table(folder: Path, idle_rate_ml_s: float | None = None,
                  confidence: float = 0.95, verified: bool = True) -> pd.DataFrame:
    """Paired comparisons of the limit with every other controller, per window and measure.

    Returns:
        One row per (window, measure, plan, against): ``n`` states, both means, and
        ``reduction_pct`` (``100 * (1 - mean plan / mean against)``: positive, the plan is
        lower) with its paired percentile bootstrap interval (9999 resamples, seeded:
        :func:`replication.studies.evaluation.reduction_intervals`); ``discharged`` as the
        mean paired difference in vehicles instead.
    """
    from replication.studies.evaluation import reduction_intervals

    t = state_table(folder, idle_rate_ml_s, verified)
    rows = []
    for w, tw in t.groupby("window"):
        wide = {c: g.set_index("state") for c, g in tw.groupby("controller")}
        for measure in ("tts_vehh", "fuel_corrected_L", "fuel_all_L"):
            for plan in (*PLANS, *COMPARED):
                for against in AGAINST:
                    if plan not in wide or against not in wide or plan == against:
                        continue
                    idx = wide[plan].index.intersection(wide[against].index)
                    x = wide[plan].loc[idx, measure].to_numpy(dtype=float)
                    b = wide[against].loc[idx, measure].to_numpy(dtype=float)
                    iv = reduction_intervals(x, b, confidence)
                    rows.append({"window": w, "measure": measure, "plan": plan,
                                 "against": against, "n": len(idx), "mean": x.mean(),
                                 "mean_against": b.mean(), "reduction_pct": iv["of_means"],
                                 "ci_low": iv["of_means_ci_low"],
                                 "ci_high": iv["of_means_ci_high"]})
    return pd.DataFrame(rows)


def plan_kinds(folder: Path, verified: bool = True) -> pd.DataFrame:
    """What each state's best plans do: one row per state and plan (``best``,
    ``best_fuel``), with the stop (position, duration; NaN if none), the slowest knot
    speed, and the plan in words."""
    conf, states = read_states(folder, verified)
    limit = int(conf["env"]["time_limit"])
    rows = []
    for doc in states:
        for key in ("best", "best_fuel"):
            plan = Plan.from_dict(doc[key]["plan"])
            pos, dur = plan.stops[0] if plan.stops else (np.nan, np.nan)
            rows.append({"state": doc["state"], "plan": key, "trial": doc[key]["number"],
                         "stop_position": pos, "stop_duration": dur,
                         "stands_to_timeout": bool(plan.stops) and dur >= limit,
                         "min_knot_speed": min(plan.knot_speeds),
                         "describe": plan.describe(limit)})
    return pd.DataFrame(rows)


def write_summary(folder: Path, idle_rate_ml_s: float | None = None) -> pd.DataFrame:
    """Write ``summary.csv``, ``states.csv`` and ``plans.csv`` beside the state files (the
    corrected fuel at ``idle_rate_ml_s``; default: the search's rate, ``config.json``; the
    fuel-best plan stays the one the search chose at its rate), then ``manifest.json``: the
    hashes of these tables, ``config.json`` and every state file of the search, through
    which every later read goes (:func:`read_states`)."""
    from replication.io import write_manifest

    folder = Path(folder)
    conf, states = read_states(folder, verified=False)
    summary = summary_table(folder, idle_rate_ml_s, verified=False)
    atomic_to_csv(summary, folder / "summary.csv")
    atomic_to_csv(state_table(folder, idle_rate_ml_s, verified=False), folder / "states.csv")
    atomic_to_csv(plan_kinds(folder, verified=False), folder / "plans.csv")
    from replication.pipeline.limit_search import state_path

    names = [*LIMIT_TABLES, *(state_path(folder, int(d["state"])).name for d in states),
             *(n for n in BOUND_TABLES if (folder / n).is_file())]
    write_manifest(folder, names)
    return summary


def _pick(s: pd.DataFrame, window: float, measure: str, plan: str, against: str
          ) -> dict[str, Any] | None:
    r = s[(s["window"] == window) & (s["measure"] == measure) & (s["plan"] == plan)
          & (s["against"] == against)]
    return None if r.empty else r.iloc[0].to_dict()


def _pct(r: dict[str, Any] | None) -> str:
    if r is None:
        return "n/a"
    return f"{r['reduction_pct']:+.1f} % [{r['ci_low']:+.1f}, {r['ci_high']:+.1f}]"


def _share(s: pd.DataFrame, w: float, method: str) -> str:
    """``method``'s gain over Krauss as a share of the searched limit's gain, or that it
    loses time where the limit gains."""
    lim = _pick(s, w, "tts_vehh", "limit", "krauss")
    m = _pick(s, w, "tts_vehh", method, "krauss")
    if lim is None or m is None or lim["mean_against"] - lim["mean"] <= 0:
        return "no limit's gain to compare with"
    share = (m["mean_against"] - m["mean"]) / (lim["mean_against"] - lim["mean"])
    if share < 0:
        return "it loses time where the limit gains"
    return f"{100.0 * share:.0f} % of the searched limit's gain"


def _stops(folder: Path, n: int) -> str:
    kinds = plan_kinds(folder)
    best = kinds[kinds["plan"] == "best"]
    stops = best[best["stop_position"].notna()]
    entry = int((stops["stop_position"] < 250.0).sum())
    slow = int((best["stop_position"].isna() & (best["min_knot_speed"] < 5.0)).sum())
    long = int((stops["stop_duration"] >= 300.0).sum())
    return (f"what the best plans do: {len(stops)} of {n} stop ({entry} within 50 m of the "
            f"entry, {long} for 300 s or more, at a median of "
            f"{stops['stop_position'].median():.0f} m), {slow} of the others crawl below 5 m/s "
            f"somewhere")


def row_text(folder: Path, idle_rate_ml_s: float | None = None,
             bracket: dict[str, Any] | None = None) -> dict[str, str] | None:
    """The row's texts (``ours``, ``headline``, ``verdict``, ``short``, ``rule``, ``why``),
    or None if no state is finished; from ``summary.csv`` (:func:`write_summary`) at the
    search's idle rate, else from the state files at ``idle_rate_ml_s``; ``bracket``
    (:func:`replication.pipeline.limit_bound.bracket_text`) words the row from both sides."""
    conf, states = read_states(folder)
    if not states:
        return None
    stored = Path(folder) / "summary.csv"
    files = verify_limit(folder)
    s = (_read_csv(stored, files["summary.csv"]) if idle_rate_ml_s is None
         else summary_table(folder, idle_rate_ml_s))
    w = float(conf["search"]["window"])
    short_w = min(float(x) for x in conf["search"]["report_windows"])
    n = len(states)

    def pct(plan: str, against: str = "krauss", window: float = w,
            measure: str = "tts_vehh") -> str:
        return _pct(_pick(s, window, measure, plan, against))

    lim_k = _pick(s, w, "tts_vehh", "limit", "krauss")
    rule_k = _pick(s, w, "tts_vehh", "rule_stand_entry", "krauss")
    per_k = _pick(s, w, "tts_vehh", "limit_perturbed", "krauss")
    ours = (f"{n} held-out states, {conf['search']['trials']} plans searched each over a "
            f"{w:g} s window; total time spent against Krauss: the searched best "
            f"{pct('limit')}, perturbed {pct('limit_perturbed')}; the fixed rule \"stand at "
            f"the entry until the timeout\" (no hindsight) {pct('rule_stand_entry')}, its "
            f"corrected fuel {pct('rule_stand_entry', measure='fuel_corrected_L')}; no "
            f"platoon {pct('no_platoon')}; against no platoon: the searched best "
            f"{pct('limit', 'no_platoon')}, perturbed {pct('limit_perturbed', 'no_platoon')}; "
            f"over the first {short_w:g} s against Krauss: searched "
            f"{pct('limit', window=short_w)}, perturbed "
            f"{pct('limit_perturbed', window=short_w)}; corrected fuel "
            f"(idling charged to the waiting vehicles) of the fuel-best plan against Krauss "
            f"{pct('limit_fuel', measure='fuel_corrected_L')}, perturbed "
            f"{pct('limit_fuel_perturbed', measure='fuel_corrected_L')}; Dyna-Q "
            f"{pct('dyna')} ({_share(s, w, 'dyna')}), DQN "
            f"{pct('dqn')} ({_share(s, w, 'dqn')}); {_stops(folder, n)}")
    real = [r for r in (per_k, rule_k) if r is not None and r["ci_low"] > 0]
    room = lim_k["reduction_pct"] if lim_k is not None else float("nan")
    if bracket is not None:
        ours = bracket["ours"] + "; " + ours
        found, most = bracket["found"], bracket["bound"]
        verdict = f"at least {found:.1f} % less time than Krauss is achievable, at most " \
                  f"{most:.1f} % possible"
        short = f"at least {found:.1f} %, at most {most:.1f} % of the road's time to gain"
    else:
        verdict = f"at least {room:.1f} % less time than Krauss is achievable (no bound)"
        short = f"at least {room:.1f} % of the road's time to gain"
    if real:
        top = max(real, key=lambda r: r["reduction_pct"])
        verdict += (f"; {top['reduction_pct']:.1f} % holds without luck "
                    f"({'standing at the entry' if top is rule_k else 'perturbed best'})")
        short += f", {top['reduction_pct']:.1f} % reliably"
    else:
        verdict += "; none of it reliable under perturbation"
        short += ", none reliably"
    verdict += f"; Dyna-Q {pct('dyna')}"
    return {"ours": ours, "verdict": verdict,
            "short": short,
            "headline": (bracket["headline"] + "; " if bracket is not None else "")
                        + f"the road's time spent, % less than under Krauss: searched best "
                        f"{pct('limit')}, perturbed {pct('limit_perturbed')}, standing at "
                        f"the entry {pct('rule_stand_entry')}, Dyna-Q {pct('dyna')} "
                        f"({w:g} s, n = {n} states)",
            "rule": "per state, the plan of least total time spent among the searched ones "
                    "(Optuna TPE and CMA-ES, seeded: at least this much is achievable), the "
                    "least any controller can reach (the identity TTS = sum of vehicles "
                    "present, with departures bounded by the exit's measured envelope: at "
                    "most this much is possible), the mean of the best plan's perturbed "
                    "replays and the fixed rules the search starts with, against each "
                    "controller on the same state: reduction of the means with a 95 % paired "
                    "bootstrap interval; a gain holds without luck if the perturbed or a "
                    "fixed rule's interval is above 0",
            "why": "the searched best is what one plan achieved with hindsight on one random "
                   "stream, a lower end of what is possible; the bound is the upper end; "
                   "what survives the perturbations, or a fixed rule "
                   "with no hindsight, is the road's; the only way to gain is to let the lane "
                   "drop discharge earlier: a platoon standing at the entry keeps out of the "
                   "lane drop's way much as removing it does (standing at the entry against no "
                   f"platoon {pct('rule_stand_entry', 'no_platoon')})"}


def limit_figure(profile: Any, path: Path, folder: Path | None = None) -> Path | None:
    """The figure of row N-limit (:func:`replication.pipeline.plots.plot_limit`) at ``path``
    for the ``paper`` profile, from the committed search (verified: :func:`verify_limit`);
    None elsewhere."""
    from replication.pipeline.limit_search import limit_dir
    from replication.pipeline.plots import plot_limit

    folder = Path(folder) if folder is not None else limit_dir()
    if getattr(profile, "key", None) != "paper":
        return None
    verify_limit(folder)  # a missing or edited search is an error, never a missing figure
    return plot_limit(folder / "summary.csv", path)


ROAD_RUNS = (("DQN", "road_dqn"), ("Dyna-Q N = 5", "road_dyna"))
"""The road-reward study's agents (issue 21 item 4) and the prefix of their evaluated names
(``controllers/<prefix>_s<seed>/``, one per training seed)."""


def road_reward_text(folder: Path, controllers: Path, window: float = 600.0) -> str | None:
    """Can learning reach the limit? Each road-reward run's reduction of the road's total time
    spent against Krauss on the limit's states over ``window`` (from its evaluation,
    ``controllers/<name>/episodes.csv``), the mean over its training seeds with the range
    over seeds (a bootstrap over 3 seeds would be far narrower than the real uncertainty,
    issue 20), and the share of the searched limit's gain on the same states; None without
    evaluated runs."""
    from replication.pipeline.benchmark import read_result

    st = state_table(folder)
    st = st[st["window"] == window]
    states = sorted(st["state"].unique())
    per = st.pivot_table(index="state", columns="controller", values="tts_vehh")
    if "limit" not in per or "krauss" not in per:
        return None
    k_sum = float(per["krauss"].sum())
    limit_gain = 100.0 * (k_sum - float(per["limit"].sum())) / k_sum
    parts = []
    for label, prefix in ROAD_RUNS:
        reds = []
        for sub in sorted(Path(controllers).glob(f"{prefix}_s*")):
            if not sub.is_dir():
                continue
            e = read_result(sub)[1]  # through its manifest: an edited table is an error
            e = e[e["episode"].isin(states)]
            mine = e[e["controller"] == sub.name].set_index("episode")["tts_vehh"]
            krauss = e[e["controller"] == "krauss"].set_index("episode")["tts_vehh"]
            if len(mine) != len(states) or len(krauss) != len(states):
                continue
            reds.append(100.0 * (float(krauss.sum()) - float(mine.sum())) / float(krauss.sum()))
        if not reds:
            continue
        mean, lo, hi = float(np.mean(reds)), min(reds), max(reds)
        share = mean / limit_gain if limit_gain > 0 else float("nan")
        parts.append(f"{label} {mean:+.1f} % (seeds {lo:+.1f} to {hi:+.1f}; {len(reds)} seeds, "
                     + (f"{100 * share:.0f} % of the searched limit's gain"
                        if share >= 0 else "it loses time where the limit gains") + ")")
    if not parts:
        return None
    return (f"trained with a reward of the road (A-21-R1), the road's time spent, % less than "
            f"under Krauss on the same {len(states)} states over {window:g} s (searched limit "
            f"{limit_gain:+.1f} %): " + ", ".join(parts))
