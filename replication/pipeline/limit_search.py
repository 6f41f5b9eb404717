"""The limit's search over held-out states, resumable.

One JSON file per state under the results folder (``state-<i>.json``, written atomically):
the references measured on the state (Krauss, no platoon, the other references and the
trained policies, over the search's window), every plan tried, the best plans and their
perturbed replays (:func:`replication.studies.limit.search_state`). A rerun reuses every state
whose file holds the same search (``search_hash``) and searches only the others;
``config.json`` beside them holds the search and the environment. The summary and the
report's row are built from these files alone (:mod:`replication.pipeline.limit_report`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from replication.config import ConfigError, EnvConfig, config_hash, to_dict
from replication.io import atomic_write_json
from replication.profiles import get_profile
from replication.sim.scenario import data_dir
from replication.studies.limit import SearchConfig, reference_measures, search_state

__all__ = ["limit_dir", "search_spec", "search_env", "run_limit_search", "state_path",
           "LIMIT_REFERENCES", "TRIAL_KEYS"]

LIMIT_REFERENCES = ("krauss", "no_platoon", "max_accel", "speed_hold")
"""Reference controllers measured on every state beside the trained policies."""
TRIAL_KEYS = ("tts_vehh", "fuel_all_L", "pending_vs", "discharged", "timed_out")
"""Measures kept of every plan tried (the best plans and their replays keep all)."""


def limit_dir() -> Path:
    """Where the committed limit lives: ``data/results/limit/``."""
    return data_dir() / "results" / "limit"


def state_path(out: Path, state: int) -> Path:
    """The result file of one state."""
    return Path(out) / f"state-{state:03d}.json"


def search_spec(profile: str, search: SearchConfig, with_trained: bool = True,
                env: EnvConfig | None = None) -> dict[str, Any]:
    """What a state's result depends on: the held-out environment (the profile's, or
    ``env``), the search and which controllers are measured beside it (its hash names the
    search)."""
    from replication.pipeline.experiments import evaluation_env_config

    p = get_profile(profile)
    if p.custom:
        raise ConfigError("the limit is searched on a named profile's held-out states, got a "
                          "profile with overrides")
    cfg = env if env is not None else evaluation_env_config(p)
    fields = dataclasses.asdict(search)
    if fields["method"] == "tpe":  # the default: the committed TPE search keeps its hash
        del fields["method"]
    return {"profile": p.key, "env": to_dict(cfg), "env_hash": config_hash(cfg),
            "search": fields, "references": list(LIMIT_REFERENCES),
            "trained": bool(with_trained)}


def _controllers(profile: str, with_trained: bool) -> list[Any]:
    from replication.pipeline.experiments import evaluation_controllers, trained_runs

    runs = trained_runs(profile) if with_trained else {}
    return [c for c in evaluation_controllers(profile, runs)
            if c.name in LIMIT_REFERENCES or c.algo]


def _slim(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{"number": t["number"], "plan": t["plan"],
             "measures": {w: {k: m[k] for k in TRIAL_KEYS} for w, m in t["measures"].items()}}
            for t in trials]


def search_env(profile: str, env: EnvConfig | None = None) -> EnvConfig:
    """The environment searched: ``env``, else the profile's held-out evaluation's."""
    from replication.pipeline.experiments import evaluation_env_config

    return env if env is not None else evaluation_env_config(profile)


def _one_state(profile: str, state: int, search: SearchConfig, out: str,
               spec_hash: str, with_trained: bool, env: EnvConfig | None,
               data: str | None) -> dict[str, Any]:
    """Search one state and write its file (also the worker's task)."""
    if data is not None:
        os.environ["REPLICATION_DATA"] = data
    cfg = search_env(profile, env)
    t0, c0 = time.perf_counter(), time.process_time()
    refs = reference_measures(cfg, state, search, _controllers(profile, with_trained))
    t_refs = time.perf_counter() - t0
    res = search_state(cfg, state, search)
    res["trials"] = _slim(res["trials"])
    doc = {"state": int(state), "search_hash": spec_hash, "references": refs, **res}
    atomic_write_json(state_path(Path(out), state), doc)
    return {"state": int(state), "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0, "references_wall_s": t_refs,
            "windows": len(refs) + search.trials + 2 * search.perturbations,
            "loadavg_start": os.getloadavg()[0]}


def _done(out: Path, state: int, spec_hash: str) -> bool:
    path = state_path(out, state)
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("search_hash") == spec_hash
    except (OSError, ValueError):
        return False


def run_limit_search(profile: str, states: Sequence[int], search: SearchConfig,
                     out: Path | None = None, workers: int = 1, with_trained: bool = True,
                     env: EnvConfig | None = None) -> dict[str, Any]:
    """Search every state of ``states`` not finished under ``out`` with the same search.

    Args:
        profile: a named profile (its held-out states, SUMO seeds 1000 + i).
        states: held-out state indices.
        search: the search.
        out: the results folder (default :func:`limit_dir`); ``config.json`` there must hold
            the same search, or be absent.
        workers: processes, one state each at a time (one SUMO per process).
        with_trained: also measure the profile's trained policies on each state.
        env: the environment searched instead of the profile's held-out evaluation's (a
            point of the map, :mod:`replication.pipeline.limit_map`): another road or
            demand, the same held-out seeds.

    Returns:
        ``{"searched": [...], "reused": [...], "timings": [...]}``; the timings of the states
        searched now are merged into ``timings.json`` in ``out``.

    Raises:
        ConfigError: a bad setting, or ``out`` holds another search (before any simulation).
    """
    out = Path(out) if out is not None else limit_dir()
    cfg = search_env(profile, env)
    search.check(cfg)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    for i in states:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < cfg.n_warmup_states:
            raise ConfigError(f"states must be held-out indices in [0, "
                              f"{cfg.n_warmup_states - 1}], got {i!r}")
    spec = search_spec(profile, search, with_trained, env)
    spec_hash = config_hash(spec)
    conf = out / "config.json"
    if conf.is_file():
        old = json.loads(conf.read_text())
        if old.get("search_hash") != spec_hash:
            raise ConfigError(f"{out} holds another search (search_hash "
                              f"{old.get('search_hash')}, this one {spec_hash}); give another "
                              f"--out, or remove the folder to replace it")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(conf, {**spec, "search_hash": spec_hash})
    todo = [i for i in states if not _done(out, i, spec_hash)]
    reused = [i for i in states if i not in todo]
    timings: list[dict[str, Any]] = []
    args = (search, str(out), spec_hash, with_trained, env)
    if workers == 1 or len(todo) < 2:
        for i in todo:
            timings.append(_one_state(profile, i, *args, None))
            _progress(timings[-1], len(timings), len(todo))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        data = str(data_dir().resolve())
        from replication.procs import guard_worker

        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), initializer=guard_worker,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_one_state, profile, i, *args, data) for i in todo]
            for f in as_completed(futures):
                timings.append(f.result())
                _progress(timings[-1], len(timings), len(todo))
    if timings:
        path = out / "timings.json"
        old_t = json.loads(path.read_text()) if path.is_file() else {}
        old_t = old_t if old_t.get("search_hash") == spec_hash else {"search_hash": spec_hash}
        per = {str(t["state"]): t for t in old_t.get("states", {}).values()}
        per.update({str(t["state"]): t for t in timings})
        atomic_write_json(path, {"search_hash": spec_hash,
                                 "states": dict(sorted(per.items()))})
    return {"searched": todo, "reused": reused, "timings": timings}


def _progress(t: dict[str, Any], k: int, n: int) -> None:
    print(f"limit: state {t['state']} done in {t['wall_s']:.0f} s ({k}/{n})", file=sys.stderr,
          flush=True)
