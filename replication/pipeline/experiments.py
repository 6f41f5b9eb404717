"""What the notebooks run: each profile's scenario, baselines, training and evaluation.

Every function is cached on disk under ``data/`` (keyed by config hashes), so a notebook
that is run again reuses what is complete and computes only what is missing.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pandas as pd

from replication.config import (
    AgentConfig,
    EnvConfig,
    ScenarioConfig,
    TrainConfig,
    config_hash,
    to_json,
)
from replication.io import atomic_to_csv, atomic_write_json, atomic_write_text
from replication.pipeline.artifacts import Artifacts
from replication.profiles import Profile, get_profile
from replication.sim.scenario import data_dir

EVAL_SEED_OFFSET = 1000
"""Evaluation episodes start from warm-up states simulated with SUMO seeds
``scenario.seed + EVAL_SEED_OFFSET + i``: traffic the agents never trained on."""

__all__ = ["EVAL_SEED_OFFSET", "eval_env_config", "env_config", "capacity_sweep",
           "train_configs", "train_all", "run_name", "trained_runs", "results_dir",
           "training_summary", "evaluate_profile", "policy_model_errors", "with_agent",
           "network_sweep", "evaluation_controllers", "recording",
           "evaluation_env_config", "artifacts",
           "write_predictor_tables"]


def env_config(profile: Profile | str, **overrides) -> EnvConfig:
    """The environment of a profile (its scenario variant and its ``env`` overrides), with
    optional further field overrides."""
    p = get_profile(profile)
    fields = {**dict(p.env), **overrides}
    return EnvConfig.from_kwargs(variant=fields.pop("variant", p.variant), **fields)


def eval_env_config(profile: Profile | str) -> EnvConfig:
    """The profile's environment with the held-out evaluation warm-up states."""
    cfg = env_config(profile)
    return dataclasses.replace(cfg, scenario=dataclasses.replace(
        cfg.scenario, seed=cfg.scenario.seed + EVAL_SEED_OFFSET))


def sweep_scenario(profile: Profile | str, variant: str) -> ScenarioConfig:
    """The scenario of ``variant`` with the profile's other overrides (the diagram draws
    both variants, so a ``variant`` override does not apply to it)."""
    p = get_profile(profile)
    fields = {k: v for k, v in p.env if k != "variant"}
    return EnvConfig.from_kwargs(variant=variant, **fields).scenario


def capacity_sweep(profile: Profile | str, variants: tuple[str, ...] = ("paper", "calibrated")
                   ) -> pd.DataFrame:
    """Discharge past the lane drop against demand for each variant (cached CSV).

    Returns:
        :func:`replication.studies.calibration.inflow_sweep` rows with a ``variant`` column.
    """
    from replication.studies.calibration import inflow_sweep
    from replication.studies.evaluation import default_workers

    p = get_profile(profile)
    frames = []
    for v in variants:
        cfg = sweep_scenario(p, v)
        key = config_hash({"cfg": to_json(cfg), "inflows": p.capacity_inflows,
                           "seeds": p.capacity_seeds, "duration": p.capacity_duration})
        path = data_dir() / "calibration" / f"sweep-{v}-{key}.csv"
        if not path.exists():
            window = (min(300.0, p.capacity_duration / 3), p.capacity_duration)
            df = inflow_sweep(cfg, list(p.capacity_inflows), list(p.capacity_seeds),
                              p.capacity_duration, window, workers=default_workers())
            df.insert(0, "variant", v)
            atomic_to_csv(df, path)
        frames.append(pd.read_csv(path))
    return pd.concat(frames, ignore_index=True)


def capacity_drop(profile: Profile | str) -> pd.DataFrame:
    """The capacity-drop runs of every road of the profile's :class:`DropConfig` (cached CSV
    per road under ``data/calibration/``, keyed by the road and the measurement).

    Returns:
        :func:`replication.studies.capacity.drop_runs` rows of every road.
    """
    from replication.studies.capacity import drop_runs
    from replication.studies.evaluation import default_workers

    p = get_profile(profile)
    dc = p.capacity_drop
    frames = []
    for v in dc.variants:
        cfg = sweep_scenario(p, v)
        key = config_hash({"cfg": to_json(cfg), "drop": to_json(dc)})
        path = data_dir() / "calibration" / f"drop-{v}-{key}.csv"
        if not path.exists():
            atomic_to_csv(drop_runs(cfg, dc, workers=default_workers()), path)
        frames.append(pd.read_csv(path))
    return pd.concat(frames, ignore_index=True)


def capacity_drop_tables(profile: Profile | str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The capacity drop of every road (:func:`capacity_drop`), summarised and written as the
    profile's ``capacity_drop.csv`` and ``breakdown.csv``.

    Returns:
        The runs and :func:`replication.studies.capacity.drop_summary`.
    """
    from replication.studies.capacity import breakdown_curve, drop_summary

    runs = capacity_drop(profile)
    art = artifacts(profile)
    summary = drop_summary(runs)
    art.write("capacity_drop", summary)
    art.write("breakdown", breakdown_curve(runs))
    return runs, summary


def train_configs(profile: Profile | str, env: EnvConfig | None = None) -> list[TrainConfig]:
    """One TrainConfig per (algorithm, seed) of the profile."""
    p = get_profile(profile)
    env = env or env_config(p)
    agent = AgentConfig(**dict(p.agent))
    return [TrainConfig(algo=a, seed=s, total_steps=p.train_steps,
                        checkpoint_every=p.checkpoint_every, env=env, agent=agent)
            for a in p.algos for s in p.seeds]


def run_name(cfg: TrainConfig) -> str:
    """``dyna-seed0`` style name of a run."""
    return f"{cfg.algo}-seed{cfg.seed}"


def train_all(profile: Profile | str, n_workers: int = 1, backend: str = "process",
              ray_address: str | None = None) -> dict[str, Path]:
    """Train (or reuse) every run of the profile; returns run name -> run folder.

    Args:
        profile: the profile.
        n_workers: parallel processes (one libsumo each); 1 runs them one after another.
        backend: ``process`` or ``ray``.
        ray_address: address of a Ray cluster (``None``: a local instance).
    """
    from replication.training.parallel import run_many

    cfgs = train_configs(profile)
    dirs = run_many(cfgs, n_workers=n_workers, backend=backend, ray_address=ray_address)
    p = get_profile(profile)
    index = {run_name(c): str(d) for c, d in zip(cfgs, dirs, strict=True)}
    atomic_write_text(data_dir() / "runs" / f"index-{p.key}.json",
                      pd.Series(index).to_json(indent=2))
    return {k: Path(v) for k, v in index.items()}


def trained_runs(profile: Profile | str) -> dict[str, Path]:
    """Run name -> folder of the profile's finished runs (raises if any is missing)."""
    from replication.training.train import default_run_dir

    out = {}
    for cfg in train_configs(profile):
        d = default_run_dir(cfg)
        if not (d / "done.json").exists():
            p = get_profile(profile)
            other = ""
            if p.custom:
                other = (f"; the overrides ({_overrides(p) or 'agent or evaluation fields'})"
                         f" make these other runs than the {p.name} profile's, trained at "
                         f"them: train them (notebook 03, or python -m replication reproduce "
                         f"--profile {p.name} with the same --set), or to evaluate the "
                         f"{p.name} profile's trained policies at another demand use python -m "
                         f"replication evaluate --policy <run folder> --set inflow=VALUE")
            raise FileNotFoundError(f"run {run_name(cfg)} is not finished ({d}); run the "
                                    f"training notebook (03) first{other}")
        out[run_name(cfg)] = d
    return out


def with_agent(cfg: TrainConfig, **fields) -> TrainConfig:
    """A copy of ``cfg`` with AgentConfig fields replaced."""
    return dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, **fields))


def figures_dir(profile: Profile | str) -> Path:
    """Where a profile's figures go: ``figures/`` for the ``paper`` profile (the committed
    figures the report links), ``figures/<profile key>/`` for every other profile and study,
    so that a smaller or changed run never overwrites them."""
    from replication.sim.scenario import figures_dir as root

    p = get_profile(profile)
    path = root() if p.key == "paper" else root() / p.key
    path.mkdir(parents=True, exist_ok=True)
    return path


def artifacts(profile: Profile | str) -> Artifacts:
    """The profile's result tables and figures by name
    (:class:`replication.pipeline.artifacts.Artifacts`); its results folder exists and holds
    ``profile.json``."""
    p = get_profile(profile)
    results_dir(p)
    return Artifacts.of(p.key)


def results_dir(profile: Profile | str) -> Path:
    """``data/results/<profile key>/``: the small tables the report is built from (the key
    is the profile's name, plus a hash when it carries overrides), with ``profile.json``
    describing the profile and its overrides."""
    p = get_profile(profile)
    path = data_dir() / "results" / p.key
    path.mkdir(parents=True, exist_ok=True)
    desc = {**dataclasses.asdict(p), "key": p.key}
    desc = json.loads(json.dumps(desc, default=str))  # tuples as lists, as they are read back
    target = path / "profile.json"
    if not target.exists() or json.loads(target.read_text()) != desc:
        atomic_write_json(target, desc)  # which profile and overrides the tables come from
    if not (path / "report.md").exists():  # every results folder has its report.md
        atomic_write_text(path / "report.md", report_stub(p))
    return path


def _overrides(p: Profile) -> str:
    """``inflow=3300.0, planning_steps=10``: the environment and agent fields ``p`` changes
    against its named profile, and its evaluation's (as the report's ``user_overrides`` writes
    them; here without importing the report)."""
    from replication.profiles import PROFILES

    base = PROFILES[p.name]
    parts = []
    for own, named in ((p.env, base.env), (p.agent, base.agent)):
        named_d = dict(named)
        parts += [f"{k}={v}" for k, v in own if named_d.get(k, object()) != v]
    parts += [f"{f.name}={getattr(p.evaluation, f.name)}"
              for f in dataclasses.fields(p.evaluation)
              if getattr(p.evaluation, f.name) != getattr(base.evaluation, f.name)]
    if p.eval_states != base.eval_states:
        parts.append(f"eval_states={p.eval_states}")
    return ", ".join(parts)


REPORT_STUB = "<!-- report stub: notebook 06 replaces this file -->"
"""The first line of a results folder's ``report.md`` before its notebook 06 has run."""


def report_stub(profile: Profile | str) -> str:
    """The ``report.md`` of a results folder whose notebook 06 has not run yet: which
    profile and overrides it holds and the one command that writes the report (issue 32)."""
    p = get_profile(profile)
    over = _overrides(p)
    return (f"{REPORT_STUB}\n# Replication report: not written yet\n\n"
            f"This folder holds the result tables of the `{p.name}` profile"
            + (f" with the overrides {over}" if over else "") + ". The notebooks that ran so "
            f"far wrote their tables here; the report is written by its last notebook, "
            f"`notebooks/06_report.ipynb`: `python -m replication reproduce --profile "
            f"{p.name}`" + (" with the same overrides (`--set`, `--agent`)" if over else "")
            + " writes it.\n")


EARLY_STEPS = 20_000
"""Sec. 4.4's horizon for "stops timing out": the early phase of the learning curves."""


def training_summary(profile: Profile | str, runs: dict[str, Path]) -> pd.DataFrame:
    """Per run: the step from which it stops timing out, early and final rewards, wall time.

    ``timeout_free_step`` and ``timeout_line_marks`` come from
    :func:`replication.studies.analysis.marked_timeout_free_step`; ``early_*`` columns cover
    the episodes that end within the first :data:`EARLY_STEPS` steps; ``final_*`` the last
    tenth of the episodes.

    Writes ``results/<profile>/training_summary.csv`` and ``curves_<algo>.csv``.
    """
    import json

    from replication.studies.analysis import curves_over_seeds, marked_timeout_free_step
    from replication.training.train import load_metrics

    p = get_profile(profile)
    rows, by_algo = [], {}
    for name, d in runs.items():
        m = load_metrics(d)
        spec = json.loads((Path(d) / "config.json").read_text())
        algo, seed = spec["algo"], int(spec["seed"])
        by_algo.setdefault(algo, []).append(m)
        tail = m.tail(max(1, len(m) // 10))
        early = m[m["step"] <= EARLY_STEPS]
        done = json.loads((Path(d) / "done.json").read_text())
        free, marks = marked_timeout_free_step(m)
        rows.append({"run": name, "algo": algo, "seed": seed, "episodes": len(m),
                     "timeout_free_step": free, "timeout_line_marks": marks,
                     "final_reward": float(tail["reward"].mean()),
                     "final_fuel": float(tail["fuel"].mean()),
                     "final_timeout_share": float(tail["timed_out"].astype(float).mean()),
                     "early_timeout_share": float(early["timed_out"].astype(float).mean()),
                     "early_reward": float(early["reward"].mean()),
                     "wall_time_s": float(done["wall_time"])})
    summary = pd.DataFrame(rows)
    art = artifacts(p)
    art.write("training_summary", summary)
    for algo, ms in by_algo.items():
        art.write("curves", curves_over_seeds(ms, p.train_steps), algo=algo)
    return summary


def evaluation_controllers(profile: Profile | str, runs: dict[str, Path]) -> list:
    """The references of the profile's evaluation (Krauss first) and every trained run."""
    from replication.studies.evaluation import reference_controllers, trained_controllers

    p = get_profile(profile)
    return reference_controllers(p.evaluation) + trained_controllers(runs)


def _eval_states_config(cfg: EnvConfig, n_states: int) -> EnvConfig:
    """``cfg`` with a warm-up pool large enough for ``n_states`` evaluation states."""
    return dataclasses.replace(cfg, n_warmup_states=max(cfg.n_warmup_states, n_states))


def evaluation_env_config(profile: Profile | str) -> EnvConfig:
    """The environment of the profile's evaluation: held-out states, ``eval_states`` of them
    (the recordings of notebook 04 are keyed by it)."""
    p = get_profile(profile)
    return _eval_states_config(eval_env_config(p), p.eval_states)


def evaluate_profile(profile: Profile | str, runs: dict[str, Path], held_out: bool = True
                     ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Evaluate every controller (references and trained runs) on the same states.

    The episodes start from ``eval_states`` held-out warm-up states (:data:`EVAL_SEED_OFFSET`),
    not from the ones the agents trained on; each is recorded over the evaluation window.
    ``held_out=False`` uses the training states (``eval_episodes``) instead and writes only
    ``evaluation_summary_trainstates.csv`` (the sensitivity of A13).

    Writes to ``results/<profile>/``: ``evaluation_episodes.csv`` (one row per controller and
    episode, every measure), ``evaluation_summary.csv`` (per method: means, spreads and the
    paired intervals against Krauss), ``fuel_rate.csv`` (mean fuel rate per step and method)
    and ``density_mean.csv`` (mean density per window step, cell and method).

    Returns:
        (per-episode metrics with the paired baseline columns, summary).
    """
    from replication.studies.evaluation import Aggregates, evaluate, fuel_reduction, summarise

    p = get_profile(profile)
    ev = p.evaluation
    if held_out:
        cfg, episodes = eval_env_config(p), list(range(p.eval_states))
    else:
        cfg, episodes = env_config(p), list(p.eval_episodes)
    print(f"evaluation: {len(episodes)} {'held-out' if held_out else 'training'} states; "
          f"preparing their warm-up states (simulated once, then read from the cache) ...",
          file=sys.stderr, flush=True)
    cfg = _eval_states_config(cfg, len(episodes))
    ctrls = evaluation_controllers(p, runs)
    print(f"evaluation: {len(ctrls)} controllers ({', '.join(c.name for c in ctrls)}); "
          f"windows recorded before are verified and reused", file=sys.stderr, flush=True)
    windows = None
    if held_out:  # first the longer rollouts: they write the windows too (issue 21)
        ev.check_env(cfg, len(episodes))
        if ev.trip_cap <= ev.trip_cap_limit(cfg):
            windows = network_windows(p, cfg, ctrls, episodes)
        else:  # a shorter time limit: the demand ends before the cap (docs/assumptions.md)
            print(f"evaluation: no trip set or longer windows (the demand ends "
                  f"{ev.trip_cap_limit(cfg):g} s after the platoon's entry, before trip_cap = "
                  f"{ev.trip_cap:g} s; set trip_cap and long_windows below it to have them)",
                  file=sys.stderr)
    agg = Aggregates(cfg.scenario.n_cells)
    metrics = fuel_reduction(evaluate(cfg, ctrls, episodes, ev, on_episode=agg.add))
    summary = summarise(metrics, ev.confidence)
    art = artifacts(p)
    if not held_out:
        art.write("evaluation_summary_trainstates", summary)
        return metrics, summary
    art.write("evaluation_episodes", metrics)
    art.write("evaluation_summary", summary)
    art.write("fuel_rate", agg.fuel_rate())
    art.write("density_mean", agg.density())
    if windows is not None:
        art.write("network_windows_episodes", windows[0])
        art.write("network_windows", windows[1])
    return metrics, summary


def network_windows(profile: Profile | str, cfg: EnvConfig, ctrls: list,
                    episodes: list[int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Issue 21 on the held-out states only (not the demand sweep, not the training states):
    every controller of the evaluation and ``evaluation.trip_references`` rolled out once to
    the longest of ``evaluation.long_windows`` and on until the fixed trip set has left the
    road (:func:`replication.studies.trips.evaluate_trips`); the windows' recordings are its
    first ``evaluation.window`` seconds.

    Returns:
        (one row per controller and state, the summary of
        :func:`replication.studies.trips.window_summary`).
    """
    from replication.studies.trips import evaluate_trips, trip_controllers, window_summary

    ev = get_profile(profile).evaluation
    eps = evaluate_trips(cfg, trip_controllers(ctrls, ev), episodes, ev)
    return eps, window_summary(eps, ev)


def network_sweep(profile: Profile | str, runs: dict[str, Path]) -> pd.DataFrame:
    """The network evaluation at every demand of ``evaluation.sweep_inflows``: can any
    controller lower the road's total time spent below Krauss's anywhere?

    Every controller on the first ``sweep_states`` held-out states of each demand (the
    demand's own warm-up states; at the profile's demand they are the main evaluation's).
    Writes ``results/<profile>/network_sweep_episodes.csv`` and ``network_sweep.csv`` (per
    demand and method: total time spent, fuel of all vehicles and k(v) over the window as
    reductions against Krauss in %, discharge as a difference in vehicles, each with its
    paired interval).
    """
    from replication.studies.evaluation import evaluate, fuel_reduction, record_windows, summarise

    p = get_profile(profile)
    ev = p.evaluation
    base = evaluation_env_config(p)
    ctrls = evaluation_controllers(p, runs)
    episodes = list(range(ev.sweep_states))
    cfgs = []
    for q in ev.sweep_inflows:
        cfg = base if q == base.scenario.inflow else EnvConfig.from_kwargs(base=base, inflow=q)
        cfgs.append(_eval_states_config(cfg, ev.sweep_states))
    # every demand's windows at once, over every core (then evaluate only reads)
    record_windows([(cfg, c, i) for cfg in cfgs for c in ctrls for i in episodes], ev,
                   label="demand sweep")
    frames, summaries = [], []
    for q, cfg in zip(ev.sweep_inflows, cfgs, strict=True):
        m = fuel_reduction(evaluate(cfg, ctrls, episodes, ev))
        frames.append(m)
        summaries.append(summarise(m, ev.confidence).assign(inflow=q))
    episodes_df = pd.concat(frames, ignore_index=True)
    summary = pd.concat(summaries, ignore_index=True)
    cols = ["inflow", "method", "n"] + [c for c in summary.columns if c.startswith(
        ("tts_vehh_reduction", "fuel_all_L_reduction", "kv_window_L_reduction",
         "discharged_diff"))] + ["tts_vehh_mean", "discharged_mean", "timed_out_mean",
                                 "stand_two_mean"]
    summary = summary[[c for c in cols if c in summary]]
    art = artifacts(p)
    art.write("network_sweep_episodes", episodes_df)
    art.write("network_sweep", summary)
    return summary


def recording(profile: Profile | str, controller: str, episode: int,
              runs: dict[str, Path] | None = None) -> pd.DataFrame:
    """The recorded window of one controller on one held-out state (for the trajectory
    figure); recorded now if missing."""
    from replication.studies.evaluation import load_window

    p = get_profile(profile)
    ctrl = next(c for c in evaluation_controllers(p, runs or {}) if c.name == controller)
    return load_window(evaluation_env_config(p), ctrl, episode, p.evaluation)


def policy_model_errors(profile: Profile | str, runs: dict[str, Path], algo: str = "dyna"
                        ) -> pd.DataFrame:
    """Table 1 on the trained policies' evaluation episodes (as the paper measures it).

    The episodes are the first ``len(eval_episodes)`` held-out states of the evaluation
    (their episode steps only). The ``kalman`` parameters start from those the run's model
    ended training with (``model_params.npz``) and keep updating online; ``untrained`` are
    the initial ones. Writes ``results/<profile>/table1_policy.csv`` and ``errors_policy.csv``.
    """
    import numpy as np

    from replication.sim.rollout import states_from_table
    from replication.studies.evaluation import episode_steps, trained_controllers
    from replication.studies.validation import accels_from_table, one_step_errors, table1

    p = get_profile(profile)
    cfg = evaluation_env_config(p)
    episodes = list(range(min(len(p.eval_episodes), p.eval_states)))
    frames = []
    for ctrl in trained_controllers(runs):
        if ctrl.algo != algo:
            continue
        params_path = ctrl.run_path / "model_params.npz"
        params = dict(np.load(params_path)) if params_path.exists() else None
        steps = episode_steps(cfg, ctrl, episodes, p.evaluation)
        for ep, df in steps.groupby("episode", sort=False):
            df = df.sort_values("step")
            err = one_step_errors(states_from_table(df, cfg.scenario.n_cells),
                                  accels_from_table(df), cfg, initial_params=params)
            frames.append(err.assign(run=ctrl.name, episode=ep))
    errors = pd.concat(frames, ignore_index=True)
    art = artifacts(p)
    art.write("errors_policy", errors)
    art.write("table1_policy", table1(errors).reset_index())
    return errors


def mean_density_panels(profile: Profile | str, methods: tuple[str, ...] = ("krauss", "dyna",
                                                                             "dqn")
                        ) -> dict[str, pd.DataFrame]:
    """Fig. 6 over every held-out state: title -> mean density (window step x cell) of each
    method, from ``density_mean.csv``."""
    p = get_profile(profile)
    dens = artifacts(p).read("density_mean")
    labels = {"krauss": "Krauss", "dyna": "Dyna-Q", "dqn": "DQN"}
    out = {}
    for k, m in enumerate(methods):
        g = dens[dens["method"] == m].sort_values("step")
        if len(g):
            rho = g[[c for c in g.columns if c.startswith("rho_")]].to_numpy()
            out[f"({chr(97 + k)}) {labels.get(m, m)}: mean of {p.eval_states} states"] = rho
    return out


def trajectory_panels(profile: Profile | str, runs: dict[str, Path], episode: int = 0,
                      names: tuple[str, ...] = ("krauss", "dyna-seed0", "dqn-seed0")
                      ) -> dict[str, pd.DataFrame]:
    """Recordings of Krauss, a Dyna-Q and a DQN policy on the same held-out state, for the
    trajectory figure (title -> recording)."""
    p = get_profile(profile)
    labels = {"krauss": "Krauss"}
    out = {}
    for k, name in enumerate(n for n in names if n == "krauss" or n in runs):
        label = labels.get(name, name.replace("dyna", "Dyna-Q").replace("dqn", "DQN"))
        out[f"({chr(97 + k)}) {label}, state {episode}"] = recording(p, name, episode, runs)
    return out


def write_predictor_tables(profile: Profile | str, tables: dict[str, pd.DataFrame], src: str
                           ) -> None:
    """Write the tables of :func:`replication.studies.validation.compare_predictors` (or of its
    policy variant) as the artifacts ``table1_persistence``, ``errors_persistence``,
    ``fig3_summary``, ``predictors`` and ``predictors_multistep`` of ``src`` (``krauss`` or
    ``policy``)."""
    art = artifacts(profile)
    art.write("table1_persistence", tables["table1"].reset_index(), src=src)
    art.write("errors_persistence", tables["errors"], src=src)
    art.write("fig3_summary", tables["fig3"], src=src)
    art.write("predictors", tables["predictors"], src=src)
    art.write("predictors_multistep", tables["multistep"], src=src)
