"""What the notebooks run: each profile's scenario, baselines, training and evaluation.

Every function is cached on disk under ``data/`` (keyed by config hashes), so a notebook
that is run again reuses what is complete and computes only what is missing.
"""

from __future__ import annotations

import dataclasses
import json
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
from replication.profiles import Profile, get_profile
from replication.scenario import data_dir

EVAL_SEED_OFFSET = 1000
"""Evaluation episodes start from warm-up states simulated with SUMO seeds
``scenario.seed + EVAL_SEED_OFFSET + i``: traffic the agents never trained on."""

__all__ = ["EVAL_SEED_OFFSET", "eval_env_config", "env_config", "capacity_sweep",
           "train_configs", "train_all", "run_name", "trained_runs", "results_dir",
           "training_summary", "evaluate_profile", "policy_model_errors", "with_agent"]


def env_config(profile: Profile | str, **overrides) -> EnvConfig:
    """The environment of a profile (its scenario variant and its ``env`` overrides), with
    optional further field overrides."""
    p = get_profile(profile) if isinstance(profile, str) else profile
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
    p = get_profile(profile) if isinstance(profile, str) else profile
    fields = {k: v for k, v in p.env if k != "variant"}
    return EnvConfig.from_kwargs(variant=variant, **fields).scenario


def capacity_sweep(profile: Profile | str, variants: tuple[str, ...] = ("paper", "calibrated")
                   ) -> pd.DataFrame:
    """Discharge past the lane drop against demand for each variant (cached CSV).

    Returns:
        :func:`replication.calibration.inflow_sweep` rows with a ``variant`` column.
    """
    from replication.calibration import inflow_sweep

    p = get_profile(profile) if isinstance(profile, str) else profile
    frames = []
    for v in variants:
        cfg = sweep_scenario(p, v)
        key = config_hash({"cfg": to_json(cfg), "inflows": p.sweep_inflows,
                           "seeds": p.sweep_seeds, "duration": p.sweep_duration})
        path = data_dir() / "calibration" / f"sweep-{v}-{key}.csv"
        if not path.exists():
            window = (min(300.0, p.sweep_duration / 3), p.sweep_duration)
            df = inflow_sweep(cfg, list(p.sweep_inflows), list(p.sweep_seeds),
                              p.sweep_duration, window)
            df.insert(0, "variant", v)
            atomic_to_csv(df, path)
        frames.append(pd.read_csv(path))
    return pd.concat(frames, ignore_index=True)


def train_configs(profile: Profile | str, env: EnvConfig | None = None) -> list[TrainConfig]:
    """One TrainConfig per (algorithm, seed) of the profile."""
    p = get_profile(profile) if isinstance(profile, str) else profile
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
    from replication.parallel import run_many

    cfgs = train_configs(profile)
    dirs = run_many(cfgs, n_workers=n_workers, backend=backend, ray_address=ray_address)
    p = get_profile(profile) if isinstance(profile, str) else profile
    index = {run_name(c): str(d) for c, d in zip(cfgs, dirs, strict=True)}
    atomic_write_text(data_dir() / "runs" / f"index-{p.key}.json",
                      pd.Series(index).to_json(indent=2))
    return {k: Path(v) for k, v in index.items()}


def trained_runs(profile: Profile | str) -> dict[str, Path]:
    """Run name -> folder of the profile's finished runs (raises if any is missing)."""
    from replication.train import default_run_dir

    out = {}
    for cfg in train_configs(profile):
        d = default_run_dir(cfg)
        if not (d / "done.json").exists():
            raise FileNotFoundError(f"run {run_name(cfg)} is not finished ({d}); run the "
                                    f"training notebook (03) first")
        out[run_name(cfg)] = d
    return out


def with_agent(cfg: TrainConfig, **fields) -> TrainConfig:
    """A copy of ``cfg`` with AgentConfig fields replaced."""
    return dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, **fields))


def figures_dir(profile: Profile | str) -> Path:
    """Where a profile's figures go: ``figures/`` for the ``paper`` profile (the committed
    figures the report links), ``figures/<profile key>/`` for every other profile and study,
    so that a smaller or changed run never overwrites them."""
    from replication.scenario import figures_dir as root

    p = get_profile(profile) if isinstance(profile, str) else profile
    path = root() if p.key == "paper" else root() / p.key
    path.mkdir(parents=True, exist_ok=True)
    return path


def results_dir(profile: Profile | str) -> Path:
    """``data/results/<profile key>/``: the small tables the report is built from (the key
    is the profile's name, plus a hash when it carries overrides), with ``profile.json``
    describing the profile and its overrides."""
    p = get_profile(profile) if isinstance(profile, str) else profile
    path = data_dir() / "results" / p.key
    path.mkdir(parents=True, exist_ok=True)
    desc = {**dataclasses.asdict(p), "key": p.key}
    desc = json.loads(json.dumps(desc, default=str))  # tuples as lists, as they are read back
    target = path / "profile.json"
    if not target.exists() or json.loads(target.read_text()) != desc:
        atomic_write_json(target, desc)  # which profile and overrides the tables come from
    return path


EARLY_STEPS = 20_000
"""Sec. 4.4's horizon for "stops timing out": the early phase of the learning curves."""


def training_summary(profile: Profile | str, runs: dict[str, Path]) -> pd.DataFrame:
    """Per run: the step from which it stops timing out, early and final rewards, wall time.

    ``early_*`` columns cover the episodes that end within the first :data:`EARLY_STEPS`
    steps; ``final_*`` the last tenth of the episodes.

    Writes ``results/<profile>/training_summary.csv`` and ``curves_<algo>.csv``.
    """
    import json

    from replication.analysis import curves_over_seeds, timeout_free_step
    from replication.train import load_metrics

    p = get_profile(profile) if isinstance(profile, str) else profile
    rows, by_algo = [], {}
    for name, d in runs.items():
        m = load_metrics(d)
        algo = name.split("-seed")[0]
        by_algo.setdefault(algo, []).append(m)
        tail = m.tail(max(1, len(m) // 10))
        early = m[m["step"] <= EARLY_STEPS]
        done = json.loads((Path(d) / "done.json").read_text())
        rows.append({"run": name, "algo": algo, "episodes": len(m),
                     "timeout_free_step": timeout_free_step(m),
                     "final_reward": float(tail["reward"].mean()),
                     "final_fuel": float(tail["fuel"].mean()),
                     "final_timeout_share": float(tail["timed_out"].astype(float).mean()),
                     "early_timeout_share": float(early["timed_out"].astype(float).mean()),
                     "early_reward": float(early["reward"].mean()),
                     "wall_time_s": float(done["wall_time"])})
    summary = pd.DataFrame(rows)
    out = results_dir(p)
    atomic_to_csv(summary, out / "training_summary.csv")
    for algo, ms in by_algo.items():
        atomic_to_csv(curves_over_seeds(ms, p.train_steps), out / f"curves_{algo}.csv")
    return summary


def evaluate_profile(profile: Profile | str, runs: dict[str, Path], held_out: bool = True
                     ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Evaluate Krauss and every trained run on the profile's evaluation episodes.

    The episodes start from held-out warm-up states (:data:`EVAL_SEED_OFFSET`), not from the
    ones the agents trained on; ``held_out=False`` uses the training states instead and
    writes its tables with the suffix ``_trainstates`` (the sensitivity of A13).

    Writes ``results/<profile>/evaluation_episodes.csv`` (one row per controller and
    episode), ``evaluation_summary.csv`` (mean and std per method) and ``fuel_rate.csv``
    (mean fuel rate per step per method).

    Returns:
        (per-step tables, per-episode metrics, summary).
    """
    from replication.evaluation import episode_metrics, evaluate_runs, fuel_reduction, summarise

    p = get_profile(profile) if isinstance(profile, str) else profile
    cfg = eval_env_config(p) if held_out else env_config(p)
    steps = evaluate_runs(cfg, runs, list(p.eval_episodes))
    metrics = fuel_reduction(episode_metrics(steps, cfg))
    summary = summarise(metrics)
    out = results_dir(p)
    if not held_out:
        atomic_to_csv(summary, out / "evaluation_summary_trainstates.csv")
        return steps, metrics, summary
    atomic_to_csv(metrics, out / "evaluation_episodes.csv")
    atomic_to_csv(summary, out / "evaluation_summary.csv")
    body = steps[steps["step"] > 0].assign(
        method=steps["controller"].str.replace(r"-seed\d+$", "", regex=True))
    rate = body.groupby(["method", "step"])["fuel"].agg(["mean", "count"]).reset_index()
    atomic_to_csv(rate, out / "fuel_rate.csv")
    return steps, metrics, summary


def policy_model_errors(profile: Profile | str, runs: dict[str, Path], steps: pd.DataFrame,
                        algo: str = "dyna") -> pd.DataFrame:
    """Table 1 on the trained policies' evaluation episodes (as the paper measures it).

    The ``kalman`` parameters start from those the run's model ended training with
    (``model_params.npz``) and keep updating online; ``untrained`` are the initial ones.
    Writes ``results/<profile>/table1_policy.csv`` and ``errors_policy.csv``.
    """
    import numpy as np

    from replication.rollout import states_from_table
    from replication.validation import accels_from_table, one_step_errors, table1

    p = get_profile(profile) if isinstance(profile, str) else profile
    cfg = eval_env_config(p)
    frames = []
    for name, d in runs.items():
        if not name.startswith(algo):
            continue
        params_path = Path(d) / "model_params.npz"
        params = dict(np.load(params_path)) if params_path.exists() else None
        for ep, df in steps[steps["controller"] == name].groupby("episode"):
            df = df.sort_values("step")
            err = one_step_errors(states_from_table(df, cfg.scenario.n_cells),
                                  accels_from_table(df), cfg, initial_params=params)
            frames.append(err.assign(run=name, episode=ep))
    errors = pd.concat(frames, ignore_index=True)
    out = results_dir(p)
    atomic_to_csv(errors, out / "errors_policy.csv")
    table = table1(errors).reset_index()
    atomic_to_csv(table, out / "table1_policy.csv")
    return errors
