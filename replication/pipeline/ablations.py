"""The studies' runner: their runs' configs, training, tables, figures and evaluation.

A :class:`Study` (defined with the registry :data:`STUDIES` in
:mod:`replication.pipeline.registry`, re-exported here) is a base profile (its scenario
variant, environment and agent), a budget of real steps, seeds, and a list of
:class:`Variant` s, each an algorithm with environment
and agent field overrides. Its runs are ordinary training runs: :func:`study_configs`
builds their :class:`~replication.config.TrainConfig` through the profiles machinery
(:func:`replication.profiles.get_profile` with the overrides,
:func:`replication.pipeline.experiments.train_configs`), so every run lives in
``data/runs/<algo>-seed<s>-<config hash>/`` (:func:`replication.training.train.default_run_dir`): a
run shared by two studies (e.g. Dyna-Q with N = 5 under the default reward) is trained once,
and a finished run (``done.json``) is never recomputed. :func:`run_study` trains what is
missing through :func:`replication.training.parallel.run_many` (resumable: interrupted runs continue
from their checkpoint) and :func:`summarise_study` writes the study's tables and figure to
``data/results/studies/<study>/`` (atomic writes).

Variants that set an AgentConfig field this version of the code does not have yet (see
:data:`PENDING_FIELDS`) are skipped with a message instead of failing, so the registry can
name studies whose code is still being written; any other unknown field is a
:class:`~replication.config.ConfigError` naming the study, the variant and the field,
raised before anything runs.

Command line: ``python -m replication study NAME [--workers K] [--seeds 0 1] [--steps N]
[--only VARIANT] [--dry-run]``. Costs and the questions each study asks:
``docs/studies.md``.

The module is over 600 lines because it is one pipeline whose steps share the study's
resolved runs: configs (which seeds, which fields, what a run costs), training, the
per-run and per-variant tables with their figures, and the evaluation of the policies on
held-out states; what the steps do not share lives below it (the registry, the statistics
of :mod:`replication.pipeline.trend`, the comparison with the committed tables of
:mod:`replication.pipeline.committed`, the verdicts of :mod:`replication.pipeline.verdicts`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import AgentConfig, ConfigError, EvalConfig, TrainConfig, config_hash
from replication.io import atomic_to_csv, atomic_write_json
from replication.pipeline.committed import REGENERATED, stale_message
from replication.pipeline.committed import _same_table as _same_table
from replication.pipeline.committed import _what_differs as _what_differs
from replication.pipeline.registry import (
    STUDIES,
    TEN_SEEDS,
    Study,
    Variant,
    get_study,
)
from replication.pipeline.trend import TREND_COLUMNS, bootstrap_ci, rank_trend
from replication.sim.scenario import data_dir

__all__ = [
    "Variant",
    "Study",
    "StudyRun",
    "STUDIES",
    "PENDING_FIELDS",
    "COST_MS_PER_STEP",
    "get_study",
    "study_configs",
    "study_runs",
    "estimate_cost_s",
    "run_study",
    "run_metrics",
    "verified_metrics",
    "summarise_study",
    "regenerate_studies",
    "stale_message",
    "rank_trend",
    "bootstrap_ci",
    "study_dir",
    "describe_runs",
    "RUN_COLUMNS",
    "SUMMARY_METRICS",
    "standing_share",
    "evaluate_study",
    "record_study_windows",
    "EVAL_COLUMNS",
    "IQM_METRICS",
    "policy_curves",
    "POLICY_CURVE_COLUMNS",
]

PENDING_FIELDS: dict[str, Any] = {"planning_model": "kalman"}
"""AgentConfig fields that studies may set before the field exists in this version of the
code, each with the value that the code without the field already implements: Dyna-Q plans
with the Kalman-updated macroscopic model. Without the field, a variant setting it to that
value runs with the override dropped (it is what the code does); a variant setting it to
anything else is skipped with a message. Once AgentConfig has the field, it is passed on
like any other."""

COST_MS_PER_STEP = {"dqn": 3.3, "dyna_base": 3.0, "dyna_per_planning_step": 1.8,
                    "sb3_dqn": 4.0}
"""CPU cost of one real training step after learning starts, in ms, on this machine
(one shared core; docs/studies.md): DQN 3.3 ms; Dyna-Q 3.0 ms + 1.8 ms per planning update;
SB3's DQN (the peer) 4 ms, its committed runs' wall time beside another training process.
Measured by ``scripts/bench_study_cost.py`` (2000 steps each: DQN 3.26, Dyna-Q N = 0, 5, 20:
2.85, 12.35, 37.99 ms), rounded up a little for the machine's 10-20 % variation."""


@dataclass(frozen=True)
class StudyRun:
    """One training run of a study: a variant, a seed and its config (or why it is skipped)."""

    variant: str
    seed: int
    cfg: TrainConfig | None
    """``None`` when the variant is skipped."""
    skipped: str = ""
    """Why the variant cannot run with this version of the code (empty if it can)."""

    @property
    def run_dir(self) -> Path | None:
        """The run folder (:func:`replication.training.train.default_run_dir`), None when
        skipped."""
        from replication.training.train import default_run_dir

        return default_run_dir(self.cfg) if self.cfg is not None else None

    @property
    def done(self) -> bool:
        """Whether the run is finished (``done.json`` in its folder)."""
        d = self.run_dir
        return d is not None and (d / "done.json").exists()


# --------------------------------------------------------------------------------------
# Configs
# --------------------------------------------------------------------------------------


def _agent_fields() -> set[str]:
    return {f.name for f in dataclasses.fields(AgentConfig)}


def _resolve_agent(study: Study, variant: Variant) -> tuple[dict[str, Any], str]:
    """The variant's agent overrides for this version of the code, or why it is skipped."""
    have = _agent_fields()
    agent = dict(variant.agent)
    for key in list(agent):
        if key in have:
            continue
        if key not in PENDING_FIELDS:
            raise ConfigError(f"study {study.name!r}, variant {variant.name!r}: unknown agent "
                              f"parameter {key!r}; AgentConfig has: {', '.join(sorted(have))}")
        if agent[key] == PENDING_FIELDS[key]:
            del agent[key]  # what the code without the field already does
        else:
            return agent, (f"AgentConfig has no field {key!r} yet (needed for {key}="
                           f"{agent[key]!r}); this variant runs once that field is merged")
    return agent, ""


def _variant_profile(study: Study, variant: Variant) -> tuple[Any, str]:
    """The variant's profile (seeds aside), or why it is skipped."""
    from replication.profiles import get_profile

    agent, skipped = _resolve_agent(study, variant)
    if skipped:
        return None, skipped
    try:
        p = get_profile(study.base_profile, dict(variant.env), agent)
    except ConfigError as exc:
        raise ConfigError(f"study {study.name!r}, variant {variant.name!r}: {exc}") from exc
    return dataclasses.replace(p, algos=(variant.algo,), train_steps=study.budget,
                               checkpoint_every=study.checkpoint_every), ""


def _variant_configs(study: Study, variant: Variant) -> tuple[list[TrainConfig], str]:
    from replication.pipeline.experiments import train_configs

    p, skipped = _variant_profile(study, variant)
    if skipped:
        return [], skipped
    return train_configs(dataclasses.replace(p, seeds=variant_seeds(study, variant))), ""


def _run_key(study: Study, variant: Variant) -> str | None:
    """What a variant trains, its seed aside (the config hash of its seed-0 run); None when
    skipped. Two arms with the same key are the same runs."""
    return _cached_run_key(study, variant, frozenset(_agent_fields()),
                           tuple(sorted(PENDING_FIELDS.items())))


@functools.cache
def _cached_run_key(study: Study, variant: Variant, _fields: frozenset,
                    _pending: tuple) -> str | None:
    """:func:`_run_key`, cached by what it depends on beyond the arm."""
    from replication.pipeline.experiments import train_configs

    p, skipped = _variant_profile(study, variant)
    return None if skipped else config_hash(train_configs(dataclasses.replace(p, seeds=(0,)))[0])


def variant_seeds(study: Study, variant: Variant) -> tuple[int, ...]:
    """The seeds a variant of ``study`` runs over.

    Its own (:attr:`Variant.seeds`), else :data:`TEN_SEEDS`' entry, else the study's; in a
    registered study
    (:data:`STUDIES`), the union of the seeds declared for the same runs anywhere in the
    registry, so that a run shared between studies has the same seeds in each (issue 20:
    the ten seeds of Dyna-Q N = 5 count wherever it appears). A study whose seeds were asked
    for (``get_study(..., seeds=...)``) uses those for every variant.
    """
    if study.seeds_given:
        return study.seeds
    registered = STUDIES.get(study.name) == study
    own = _declared(study, variant, registered)
    if not registered or study.confirmatory or _run_key(study, variant) is None:
        return own
    key, seeds = _run_key(study, variant), set(own)
    for other in STUDIES.values():
        if other.confirmatory:  # a pre-registered test's fresh seeds stay its own
            continue
        for v in other.variants:
            if _run_key(other, v) == key:
                seeds |= set(_declared(other, v, True))
    return tuple(sorted(seeds))


def _declared(study: Study, variant: Variant, registered: bool) -> tuple[int, ...]:
    """A variant's own seeds, else (registered) :data:`TEN_SEEDS`' entry, else the study's."""
    if variant.seeds is not None:
        return variant.seeds
    if registered and (study.name, variant.name) in TEN_SEEDS:
        return TEN_SEEDS[(study.name, variant.name)]
    return study.seeds


def _span(seeds: Sequence[int]) -> str:
    s = sorted(seeds)
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}"
    return ", ".join(map(str, s))


def seeds_text(study: Study) -> str:
    """The study's seeds, and those of the variants with their own (``0, 1, 2; 0-9: N=5``)."""
    own: dict[tuple[int, ...], list[str]] = {}
    for v in study.variants:
        seeds = variant_seeds(study, v)
        if seeds != study.seeds:
            own.setdefault(seeds, []).append(v.name)
    return "; ".join([", ".join(map(str, study.seeds))] + [f"{_span(k)}: {', '.join(names)}"
                                             for k, names in own.items()])


def study_runs(study: str | Study, only: Iterable[str] | None = None) -> list[StudyRun]:
    """Every run of a study (variant x seed), in the study's order, skipped ones included.

    Validates the whole study first: an unknown field or invalid value in any variant
    raises before anything is returned.

    Args:
        study: a study or its name.
        only: variant names to keep (default: all).

    Raises:
        ConfigError: an unknown variant in ``only``, or a variant with an unknown field or
            an invalid value (the message names the study, the variant and the field).
    """
    study = get_study(study)
    built = {v.name: _variant_configs(study, v) for v in study.variants}  # validate all
    names = [v.name for v in study.variants]
    if only is not None:
        only = list(only)
        for name in only:
            study.variant(name)  # raises for an unknown one
        names = [n for n in names if n in only]
    runs = []
    for name in names:
        cfgs, skipped = built[name]
        if skipped:
            runs.extend(StudyRun(name, s, None, skipped)
                        for s in variant_seeds(study, study.variant(name)))
        else:
            runs.extend(StudyRun(name, c.seed, c) for c in cfgs)
    return runs


def study_configs(study: str | Study, only: Iterable[str] | None = None
                  ) -> list[TrainConfig]:
    """The TrainConfigs of the study's runnable runs (skipped variants left out)."""
    return [r.cfg for r in study_runs(study, only) if r.cfg is not None]


def estimate_cost_s(cfg: TrainConfig) -> float:
    """Estimated CPU seconds of a run on this machine (:data:`COST_MS_PER_STEP`)."""
    return _ms_per_step(cfg.algo, cfg.agent.planning_steps) * cfg.total_steps / 1e3


def _ms_per_step(algo: str, planning_steps: int) -> float:
    if algo != "dyna":
        return COST_MS_PER_STEP[algo]
    return (COST_MS_PER_STEP["dyna_base"]
            + COST_MS_PER_STEP["dyna_per_planning_step"] * planning_steps)


def _variant_cost_s(study: Study, variant: Variant) -> float:
    """Estimated CPU seconds of one run of a variant, whether or not it can run yet."""
    n = dict(variant.agent).get("planning_steps", AgentConfig().planning_steps)
    return _ms_per_step(variant.algo, n) * study.budget / 1e3


def study_dir(study: str | Study) -> Path:
    """``data/results/studies/<study>/``."""
    return data_dir() / "results" / "studies" / get_study(study).name


def describe_runs(study: str | Study, only: Iterable[str] | None = None) -> str:
    """A plain-text listing of a study's runs: folders, finished or not, estimated cost."""
    study = get_study(study)
    runs = study_runs(study, only)
    lines = [f"study {study.name}: {study.question}",
             f"base profile {study.base_profile}, budget {study.budget} real steps, seeds "
             f"{seeds_text(study)}"]
    todo = skipped_cost = 0.0
    seen: set[Path] = set()
    for r in runs:
        if r.cfg is None:
            skipped_cost += _variant_cost_s(study, study.variant(r.variant))
            if r.seed == variant_seeds(study, study.variant(r.variant))[0]:
                lines.append(f"  SKIP  {r.variant:32s} all seeds: {r.skipped}")
            continue
        cost = estimate_cost_s(r.cfg)
        shared = " (shared with an earlier run)" if r.run_dir in seen else ""
        seen.add(r.run_dir)
        state = "done" if r.done else "todo"
        if not r.done and not shared:
            todo += cost
        lines.append(f"  {state:4s}  {r.variant:32s} seed {r.seed}: {r.run_dir}  "
                     f"~{cost / 60:.1f} min{shared}")
    n_done = sum(r.done for r in runs)
    n_run = sum(r.cfg is not None for r in runs)
    lines.append(f"{n_done} of {n_run} runnable runs finished, {len(runs) - n_run} skipped; "
                 f"estimated cost of the rest: {todo / 60:.1f} min of one core"
                 + (f" (+ {skipped_cost / 60:.1f} min for the skipped runs once they can run)"
                    if skipped_cost else ""))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Running and summarising
# --------------------------------------------------------------------------------------


def run_study(name: str | Study, workers: int = 1, only: Iterable[str] | None = None, *,
              seeds: Sequence[int] | None = None, steps: int | None = None,
              backend: str = "process", ray_address: str | None = None,
              summarise: bool = True, batch_seeds: int | None = 1,
              policy_eval: Any = None) -> pd.DataFrame | None:
    """Train the study's missing runs and write its summary.

    Finished runs are reused (never recomputed), interrupted ones resume from their
    checkpoint, runs shared between variants or studies are trained once, and skipped
    variants (:data:`PENDING_FIELDS`) are reported and left out.

    Args:
        name: the study or its name.
        workers: parallel training processes (one SUMO each).
        only: variant names to run (default: all).
        seeds, steps: other seeds or another budget than the study's.
        backend, ray_address: as for :func:`replication.training.parallel.run_many`.
        summarise: write the summary (:func:`summarise_study`) afterwards.
        batch_seeds: seeds of a variant trained together in one learner (issue 23; the
            same numbers as one at a time); 1: one at a time; None: a variant's missing
            seeds in up to ``workers`` batches of at most 10 (``run_many``).
        policy_eval: a :class:`replication.training.policy_eval.PolicyEval` for the runs
            trained now (their greedy learning curves, ``policy_curves.csv``); None: none.

    Returns:
        The per-variant summary, or None with ``summarise=False``.
    """
    from replication.training.parallel import run_many

    study = get_study(name, seeds, steps)
    runs = study_runs(study, only)
    for r in runs:
        if r.cfg is None and r.seed == variant_seeds(study, study.variant(r.variant))[0]:
            print(f"[study {study.name}] skipping variant {r.variant!r}: {r.skipped}")
    todo, seen = [], set()
    for r in runs:
        if r.cfg is not None and not r.done and r.run_dir not in seen:
            seen.add(r.run_dir)
            todo.append(r.cfg)
    if todo:
        print(f"[study {study.name}] training {len(todo)} run(s) with {workers} worker(s)")
        run_many(todo, n_workers=workers, backend=backend, ray_address=ray_address,
                 batch_seeds=batch_seeds, policy_eval=policy_eval)
    # the summary covers every finished run of the study, not only the variants trained now
    return summarise_study(study) if summarise else None


RUN_COLUMNS = ["variant", "algo", "seed", "run", "planning_steps", "episodes", "steps",
               "timeout_free_step", "timeout_line_marks", "last_timeout_step", "timeouts",
               "timeout_auc", "early_reward", "early_timeout_share", "final_reward",
               "final_timeout_share", "final_fuel", "final_length", "wall_time_s"]
"""Columns of a study's ``runs.csv`` (see :func:`run_metrics`)."""

SUMMARY_METRICS = ("timeout_free_step", "last_timeout_step", "early_reward",
                   "early_timeout_share", "final_reward", "final_timeout_share", "final_length",
                   "wall_time_s", "timeouts", "timeout_auc")
"""Run metrics summarised per variant in ``summary.csv`` (the last two, issue 20, at the end
so that the earlier columns keep their places)."""

IQM_METRICS = ("last_timeout_step", "timeouts", "timeout_auc")
"""Run metrics whose interquartile mean (:func:`replication.studies.stats.iqm_ci`, with a
95 % bootstrap interval over seeds) ``summary.csv`` carries too: the metrics of the verdicts
(:data:`replication.pipeline.verdicts.VERDICT_METRICS`)."""


def run_metrics(run_dir: str | Path, early_steps: int = 20_000) -> dict[str, Any]:
    """The summary metrics of one finished run (from its ``metrics.csv`` and ``done.json``).

    - ``timeout_free_step``: :func:`replication.studies.analysis.marked_timeout_free_step`
      (the step from which the 10-episode rolling mean reward stays above -3000, the report's F4
      definition); nan for a run that never gets there or whose rewards the line does not
      split into timeouts and arrivals (a smaller timeout penalty, ``fuel_mode="vehicles"``);
    - ``timeout_line_marks``: :func:`replication.studies.analysis.line_marks_timeouts`, whether
      it does;
    - ``last_timeout_step``: the real step at the end of the last episode that timed out
      (0 if none did): from there on every episode arrives, whatever the reward;
    - ``timeouts``: :func:`replication.studies.analysis.timeout_count`, the number of
      timed-out training episodes;
    - ``timeout_auc``: :func:`replication.studies.analysis.timeout_share_auc`, the area under
      the 10-episode timed-out share over the run's real steps, divided by them (the mean
      timed-out share over training);
    - ``early_*``: episodes ending within ``early_steps`` real steps; ``final_*``: the last
      tenth of the episodes (reward, timeout share, fuel, length in steps);
    - ``wall_time_s``: the run's training wall time (``done.json``); for a run trained in a
      batch of K seeds (``batch_seeds`` in done.json, A29) the batch's time divided by K, the
      run's share of it.
    """
    from replication.studies.analysis import (
        last_timeout_step,
        marked_timeout_free_step,
        timeout_count,
        timeout_share_auc,
    )
    from replication.training.runfolder import check_finished, finished_bytes

    run_dir = Path(run_dir)
    check_finished(run_dir)  # every file against the manifest: an edit is never summarised
    m = verified_metrics(run_dir)
    done = json.loads(finished_bytes(run_dir, "done.json"))
    tail = m.tail(max(1, len(m) // 10))
    early = m[m["step"] <= early_steps]
    free, marks = marked_timeout_free_step(m)
    return {"run": run_dir.name, "episodes": len(m), "steps": int(done["steps"]),
            "timeout_free_step": free, "timeout_line_marks": marks,
            "last_timeout_step": last_timeout_step(m), "timeouts": timeout_count(m),
            "timeout_auc": timeout_share_auc(m, int(done["steps"])) if len(m) else math.nan,
            "early_reward": float(early["reward"].mean()) if len(early) else math.nan,
            "early_timeout_share": float(early["timed_out"].astype(float).mean())
            if len(early) else math.nan,
            "final_reward": float(tail["reward"].mean()),
            "final_timeout_share": float(tail["timed_out"].astype(float).mean()),
            "final_fuel": float(tail["fuel"].mean()),
            "final_length": float(tail["length"].mean()),
            "wall_time_s": float(done["wall_time"]) / int(done.get("batch_seeds", 1))}


def verified_metrics(run_dir: str | Path) -> pd.DataFrame:
    """A finished run's ``metrics.csv``, read through its manifest
    (:func:`replication.training.runfolder.finished_bytes`: what is parsed is what was hashed).

    Raises:
        ManifestMismatchError: the run's manifest is missing, incomplete or disagrees (the
            message names the file and the command that restores or rebuilds it).
    """
    import io

    from replication.training.runfolder import finished_bytes

    return pd.read_csv(io.BytesIO(finished_bytes(Path(run_dir), "metrics.csv")))


def summarise_study(name: str | Study, only: Iterable[str] | None = None,
                    out_dir: str | Path | None = None, verdicts: bool = True) -> pd.DataFrame:
    """Write a study's tables and figure from its finished runs (nothing is trained).

    Writes into ``out_dir`` (default :func:`study_dir`), each file atomically:

    - ``study.json``: the study's definition and every run (variant, seed, folder, config
      hash, finished or skipped);
    - ``runs.csv``: one row per finished run, columns :data:`RUN_COLUMNS`
      (:func:`run_metrics`);
    - ``summary.csv``: one row per variant with ``seeds_done``, ``seeds_skipped``, the
      variant's ``algo``, ``planning_steps``, ``overrides`` and ``note``, and for each
      metric M of :data:`SUMMARY_METRICS`: ``M_mean``, ``M_ci_low``, ``M_ci_high`` (95 %
      percentile bootstrap of the mean over seeds, finite values only) and ``M_n`` (seeds
      with a finite value);
    - ``curves.csv``: per variant, the learning curve's mean, std, min and max over seeds
      on 200 grid points (:func:`replication.studies.analysis.curves_over_seeds`);
    - ``trend.csv`` (studies with an ``x`` field): :func:`rank_trend` of the last timeout
      against ``x`` over the finished runs;
    - ``fig_<study>.png``: :func:`replication.pipeline.plots.plot_study` (reward against real steps
      per variant; steps to timeout-free against the x field or the variant);
    - ``policy_curves.csv`` and ``fig_<study>_policy.png``, where runs have held-out
      policy evaluations (:func:`policy_curves`,
      :func:`replication.pipeline.plots.plot_policy_curves`);
    - ``survival.csv`` and ``fig_<study>_survival.png``: the Kaplan-Meier curve of the runs
      still timing out per variant (:func:`survival_table`, issue 36);
    - with ``verdicts``: every study's ``verdicts.csv`` beside it
      (:func:`replication.pipeline.verdicts.write_verdicts`: the report's family of
      comparisons is corrected over all studies, so one study's new runs can move another's
      corrected p).

    Returns:
        The summary table.
    """
    study = get_study(name)
    runs = study_runs(study, only)
    out = Path(out_dir) if out_dir is not None else study_dir(study)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "study.json", _study_spec(study, runs))
    per_run = _per_run(study, runs)
    atomic_to_csv(per_run, out / "runs.csv")
    summary, curves_df = _per_variant(study, runs, per_run)
    atomic_to_csv(summary, out / "summary.csv")
    atomic_to_csv(curves_df, out / "curves.csv")
    if study.x in per_run.columns:
        atomic_to_csv(pd.DataFrame([rank_trend(per_run, study.x)], columns=TREND_COLUMNS),
                      out / "trend.csv")
    _write_policy_curves(study, runs, out)
    _write_survival(study, per_run, out)
    if len(per_run):
        from replication.pipeline.plots import plot_study

        plot_study(curves_df, summary, out / f"fig_{study.name}.png", x=study.x,
                   title=f"study {study.name}: {study.budget} real steps, seeds "
                         f"{seeds_text(study)}")
    if verdicts:
        from replication.pipeline.verdicts import write_verdicts

        committed = data_dir() / "results" / "studies"
        write_verdicts(out.parent, fallback=committed if out.parent != committed else None)
    return summary


POLICY_CURVE_COLUMNS = ["variant", "eval", "step", "seeds",
                        "timeout_share_mean", "timeout_share_ci_low", "timeout_share_ci_high",
                        "reward_mean", "reward_ci_low", "reward_ci_high"]
"""Columns of ``policy_curves.csv``: per variant and evaluation point (``eval`` k: the first
episode end after k x every real steps; ``step``: the mean real step of the snapshots), the
seeds evaluated there, and the mean over seeds of each run's held-out timed-out share and
mean reward, with 95 % bootstrap intervals (:func:`bootstrap_ci`)."""


def policy_curves(study: Study, runs: list) -> pd.DataFrame:
    """The greedy policies' held-out learning curves of a study's finished runs that have
    them (``policy_eval.csv``, :mod:`replication.training.policy_eval`), per variant."""
    from replication.training.policy_eval import load_policy_eval

    rows = []
    for v in study.variants:
        per = []
        for r in runs:
            if r.variant != v.name or not r.done:
                continue
            ev = load_policy_eval(r.run_dir)
            if ev is not None and len(ev):
                per.append(ev.assign(timed_out=ev["timed_out"].astype(float), seed=r.seed)
                           .groupby("eval")[["step", "timed_out", "reward"]].mean()
                           .reset_index().assign(seed=r.seed))
        if not per:
            continue
        d = pd.concat(per, ignore_index=True)
        for k, g in d.groupby("eval"):
            share, reward = bootstrap_ci(g["timed_out"].to_list()), bootstrap_ci(
                g["reward"].to_list())
            rows.append({"variant": v.name, "eval": int(k), "step": float(g["step"].mean()),
                         "seeds": len(g), "timeout_share_mean": share[0],
                         "timeout_share_ci_low": share[1], "timeout_share_ci_high": share[2],
                         "reward_mean": reward[0], "reward_ci_low": reward[1],
                         "reward_ci_high": reward[2]})
    return pd.DataFrame(rows, columns=POLICY_CURVE_COLUMNS)


def _write_policy_curves(study: Study, runs: list, out: Path) -> None:
    """``policy_curves.csv`` and ``fig_<study>_policy.png`` where any run has a curve."""
    curves = policy_curves(study, runs)
    if curves.empty:
        return
    from replication.pipeline.plots import plot_policy_curves

    atomic_to_csv(curves, out / "policy_curves.csv")
    plot_policy_curves(curves, out / f"fig_{study.name}_policy.png",
                       title=f"study {study.name}: the greedy policy on held-out states")


def survival_table(study: Study, per_run: pd.DataFrame) -> pd.DataFrame:
    """The Kaplan-Meier curve of "still timing out" per variant of a study's finished runs
    (the last timeout censored at the budget, :mod:`replication.studies.survival`)."""
    from replication.studies.survival import KM_COLUMNS, censor, kaplan_meier

    parts = []
    for v in study.variants:
        sub = per_run[per_run["variant"] == v.name]
        if sub.empty:
            continue
        t, e = censor(sub["last_timeout_step"].to_numpy(dtype=float),
                      sub["steps"].to_numpy(dtype=float))
        parts.append(kaplan_meier(t, e, v.name))
    return (pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=KM_COLUMNS))


def _write_survival(study: Study, per_run: pd.DataFrame, out: Path) -> None:
    """``survival.csv`` and ``fig_<study>_survival.png`` where the study has finished runs."""
    km = survival_table(study, per_run)
    if km.empty:
        return
    from replication.pipeline.plots import plot_survival
    from replication.studies.plan import CENSOR_TAIL

    atomic_to_csv(km, out / "survival.csv")
    plot_survival(km, out / f"fig_{study.name}_survival.png", float(study.budget),
                  title=f"study {study.name}: runs still timing out\n(the last timeout "
                        f"censored in the last {100 * CENSOR_TAIL:.0f} % of the budget)",
                  censor_from=(1.0 - CENSOR_TAIL) * study.budget)


def regenerate_studies(out_root: str | Path | None = None, evaluate: bool = True,
                       names: Iterable[str | Study] | None = None,
                       source: str | Path | None = None) -> pd.DataFrame:
    """Every study's tables and figure from its finished runs: nothing is trained.

    Args:
        out_root: where each study's folder is written (default ``data/results/studies/``,
            the committed tables); elsewhere, the regenerated tables are compared with the
            committed ones.
        evaluate: also :func:`evaluate_study` (drives every finished policy on the
            held-out episodes; the recordings are cached under ``data/evaluation/``).
        names: the studies (default: every study of :data:`STUDIES`).
        source: the data folder whose runs and committed tables are read (default
            :func:`~replication.sim.scenario.data_dir`; the repository's ``data/`` for a test
            run, whose own data folder is empty).

    Returns:
        One row per study: ``study``, ``variants``, ``runs``, ``done``, ``budget``,
        ``evaluated``, and ``same_as_committed`` (with ``out_root``: whether each table of
        :data:`REGENERATED` equals the committed one, value for value, or both are
        missing; else None).
    """
    from replication.sim.scenario import data_root

    rows = []
    names = list(names) if names is not None else list(STUDIES)
    if evaluate:  # every study's windows at once, over every core
        with data_root(source):
            record_study_windows(names)
    for name in names:
        study = get_study(name)
        out = Path(out_root) / study.name if out_root is not None else None
        with data_root(source):
            runs = study_runs(study)
            done = sum(r.done for r in runs)  # inside: a run is done in the folder read
            committed = study_dir(study)
            out = out or committed
            summarise_study(study, out_dir=out, verdicts=False)
            if evaluate:
                evaluate_study(study, out_dir=out)
        rows.append({"study": study.name, "variants": len(study.variants), "runs": len(runs),
                     "done": done, "budget": study.budget,
                     "evaluated": evaluate, "out": out, "committed": committed})
    if rows:  # the family spans the studies: corrected once all are summarised
        from replication.pipeline.verdicts import write_verdicts

        root = rows[0]["committed"].parent
        out_parent = Path(out_root) if out_root is not None else root
        write_verdicts(out_parent, fallback=root if out_root is not None else None)
    for row in rows:
        out, committed = row.pop("out"), row.pop("committed")
        same = (all(_same_table(out / f, committed / f) for f in REGENERATED)
                if out_root is not None else None)
        row["same_as_committed"] = same
        row["differs"] = "" if same is None or same else _what_differs(out, committed)
    return pd.DataFrame(rows)


def _study_spec(study: Study, runs: list) -> dict[str, Any]:
    """``study.json``: the definition, every run, and the commit and date of the summary."""
    from replication.provenance import code_commit, now

    return {
        "provenance": {"commit": code_commit(), "date": now()},
        "name": study.name, "question": study.question, "base_profile": study.base_profile,
        "budget": study.budget, "seeds": list(study.seeds),
        "checkpoint_every": study.checkpoint_every, "early_steps": study.early_steps,
        "variants": [{"name": v.name, "algo": v.algo, "agent": dict(v.agent),
                      "env": dict(v.env), "note": v.note,
                      **({"seeds": list(variant_seeds(study, v))} if v.seeds else {})}
                     for v in study.variants],
        "runs": [{"variant": r.variant, "seed": r.seed,
                  "run_dir": str(r.run_dir.relative_to(data_dir())) if r.cfg else None,
                  "config_hash": config_hash(r.cfg) if r.cfg else None,
                  "done": r.done, "skipped": r.skipped or None} for r in runs]}


def _per_run(study: Study, runs: list) -> pd.DataFrame:
    """``runs.csv``: the metrics of every finished run (:func:`run_metrics`)."""
    rows = []
    for r in runs:
        if not r.done:
            continue
        v = study.variant(r.variant)
        rows.append({"variant": r.variant, "algo": v.algo, "seed": r.seed,
                     "planning_steps": r.cfg.agent.planning_steps if v.algo == "dyna" else 0,
                     **run_metrics(r.run_dir, study.early_steps)})
    return pd.DataFrame(rows, columns=RUN_COLUMNS)


def _per_variant(study: Study, runs: list, per_run: pd.DataFrame
                 ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``summary.csv`` (bootstrap over seeds of every metric) and ``curves.csv``."""
    from replication.studies.analysis import curves_over_seeds
    from replication.studies.stats import iqm_ci

    summary_rows, curves = [], []
    for v in study.variants:
        vr = [r for r in runs if r.variant == v.name]
        if not vr:
            continue
        sub = per_run[per_run["variant"] == v.name]
        agent = dict(v.agent)
        row: dict[str, Any] = {
            "variant": v.name, "algo": v.algo,
            "planning_steps": agent.get("planning_steps", AgentConfig().planning_steps)
            if v.algo == "dyna" else 0,
            "overrides": json.dumps({"agent": agent, "env": dict(v.env)}, sort_keys=True),
            "seeds_done": len(sub), "seeds_skipped": sum(r.cfg is None for r in vr),
            "note": v.note,
            "timeout_line_marks": bool(sub["timeout_line_marks"].astype(bool).all())}
        for key in SUMMARY_METRICS:
            mean, lo, hi = bootstrap_ci(sub[key].to_list())
            row.update({f"{key}_mean": mean, f"{key}_ci_low": lo, f"{key}_ci_high": hi,
                        f"{key}_n": int(np.isfinite(sub[key].to_numpy(dtype=float)).sum())})
        for key in IQM_METRICS:
            mid, lo, hi = iqm_ci(sub[key].to_numpy(dtype=float))
            row.update({f"{key}_iqm": mid, f"{key}_iqm_ci_low": lo, f"{key}_iqm_ci_high": hi})
        summary_rows.append(row)
        metrics = [m for m in (verified_metrics(r.run_dir) for r in vr if r.done) if len(m)]
        if metrics:
            with warnings.catch_warnings():  # nan before the first episode ends
                warnings.simplefilter("ignore", RuntimeWarning)
                c = curves_over_seeds(metrics, study.budget)
            curves.append(c.assign(variant=v.name)[["variant", *c.columns]])
    curves_df = (pd.concat(curves, ignore_index=True) if curves else
                 pd.DataFrame(columns=["variant", "step", "mean", "std", "min", "max", "n"]))
    return pd.DataFrame(summary_rows), curves_df


# --------------------------------------------------------------------------------------
# Evaluating a study's policies (issue 13 item 6: standing in the two-lane section)
# --------------------------------------------------------------------------------------

STANDING_FROM_M = 700.0
"""Where the two-lane section starts (the lane drop), m from the start of the road."""
STANDING_BELOW_MS = 0.5
"""A platoon slower than this, m/s, stands."""


def standing_share(steps: pd.DataFrame, x_from: float = STANDING_FROM_M,
                   v_below: float = STANDING_BELOW_MS) -> float:
    """Share of an episode's steps in which the platoon stands past ``x_from``.

    Args:
        steps: one episode's per-step table (:func:`replication.sim.rollout.rollout`: columns
            ``step``, ``x_p`` and ``v_p``; row 0, the initial state, is not a step).
        x_from: position of the platoon's front from which standing counts, m.
        v_below: speed below which the platoon stands, m/s.
    """
    body = steps[steps["step"] > 0]
    if body.empty:
        return math.nan
    stands = (body["x_p"] >= x_from) & (body["v_p"] < v_below)
    return float(stands.mean())


EVAL_COLUMNS = ["variant", "algo", "seed", "run", "episode", "steps", "arrived", "timed_out",
                "reward", "fuel", "standing_share", "standing_steps"]
"""Columns of a study's ``evaluation.csv`` (:func:`evaluate_study`)."""


STANDING_COLUMNS = ["variant", "algo", "seeds", "episodes"] + [
    f"{key}_{stat}" for key in ("standing_share", "arrived", "steps")
    for stat in ("mean", "ci_low", "ci_high")]
"""Columns of a study's ``standing.csv`` (:func:`evaluate_study`), also when it is empty."""


def _episode_standing(df: pd.DataFrame) -> dict[str, Any]:
    """Steps, outcome, reward, fuel and the standing share past 700 m of one episode."""
    body = df[df["step"] > 0]
    share = standing_share(df)
    arrived = bool(body["terminated"].astype(bool).any())
    return {"steps": len(body), "arrived": arrived,
            "timed_out": bool(body["truncated"].astype(bool).any() and not arrived),
            "reward": float(body["reward"].sum()), "fuel": float(body["fuel"].sum()),
            "standing_share": share,
            "standing_steps": int(round(share * len(body))) if np.isfinite(share) else 0}


def evaluate_study(name: str | Study, only: Iterable[str] | None = None,
                   episodes: Sequence[int] | None = None,
                   out_dir: str | Path | None = None) -> pd.DataFrame:
    """Drive every finished run's greedy policy on the held-out evaluation episodes.

    Each policy drives the environment it was trained in with the held-out warm-up states
    (:data:`replication.pipeline.experiments.EVAL_SEED_OFFSET`), on the base profile's evaluation
    episodes; the recordings are those of :func:`replication.studies.evaluation.episode_steps`
    (cached under ``data/evaluation/``, so a rerun simulates nothing). Writes into
    ``out_dir`` (default :func:`study_dir`):

    - ``evaluation.csv``: one row per (run, episode), columns :data:`EVAL_COLUMNS`
      (``standing_share``: :func:`standing_share`, the share of steps the platoon stands,
      slower than 0.5 m/s, past 700 m, in the two-lane section);
    - ``standing.csv``: one row per variant: ``variant``, ``algo``, ``seeds``, and the mean
      over seeds with a 95 % bootstrap interval (``_mean``, ``_ci_low``, ``_ci_high``) of
      each run's mean ``standing_share``, ``arrived`` share and ``steps``.

    Returns:
        The per-variant table.
    """
    study = get_study(name)
    eps = _study_episodes(study, episodes)
    per_ep = pd.DataFrame(_evaluation_rows(study, only, eps), columns=EVAL_COLUMNS)
    out = Path(out_dir) if out_dir is not None else study_dir(study)
    out.mkdir(parents=True, exist_ok=True)
    earlier = out / "evaluation.csv"
    if only is not None and earlier.exists():  # keep the other variants' evaluations
        old = pd.read_csv(earlier)
        old = old[~old["variant"].isin(per_ep["variant"].unique())]
        per_ep = pd.concat([old, per_ep], ignore_index=True) if len(old) else per_ep
    atomic_to_csv(per_ep, out / "evaluation.csv")
    table = _standing_table(study, per_ep, len(eps))
    atomic_to_csv(table, out / "standing.csv")
    return table


def _study_tasks(study: Study, only: Iterable[str] | None = None) -> list[tuple[Any, Any, Any]]:
    """(finished run, its environment on the held-out states, its controller) per run."""
    from replication.pipeline.experiments import EVAL_SEED_OFFSET
    from replication.studies.evaluation import trained_controllers

    todo = []
    for r in study_runs(study, only):
        if not r.done:
            continue
        env = r.cfg.env
        env = dataclasses.replace(env, scenario=dataclasses.replace(
            env.scenario, seed=env.scenario.seed + EVAL_SEED_OFFSET))
        todo.append((r, env, trained_controllers({r.run_dir.name: r.run_dir})[0]))
    return todo


def _study_episodes(study: Study, episodes: Sequence[int] | None) -> list[int]:
    from replication.profiles import get_profile

    return list(episodes) if episodes is not None else list(
        get_profile(study.base_profile).eval_episodes)


def record_study_windows(names: Iterable[str | Study], only: Iterable[str] | None = None,
                         episodes: Sequence[int] | None = None,
                         workers: int | None = None) -> int:
    """Simulate the held-out windows of every finished run of the studies ``names`` that are
    not recorded yet, all together over ``workers`` processes
    (:func:`replication.studies.evaluation.record_windows`); :func:`evaluate_study` then only
    reads. Returns how many were simulated."""
    from replication.studies.evaluation import record_windows

    tasks = []
    for name in names:
        study = get_study(name)
        eps = _study_episodes(study, episodes)
        tasks += [(env, ctrl, i) for _, env, ctrl in _study_tasks(study, only) for i in eps]
    return record_windows(tasks, EvalConfig(), workers=workers, label="studies")


def _evaluation_rows(study: Study, only: Iterable[str] | None, eps: list[int]
                     ) -> list[dict[str, Any]]:
    """One row per (finished run, held-out episode): identity and :func:`_episode_standing`
    (windows not recorded yet are simulated first, over every core)."""
    from replication.studies.evaluation import episode_steps

    record_study_windows([study], only, eps)
    rows = []
    for r, env, ctrl in _study_tasks(study, only):
        steps = episode_steps(env, ctrl, eps, EvalConfig())
        for ep, df in steps.groupby("episode"):
            rows.append({"variant": r.variant, "algo": r.cfg.algo, "seed": r.seed,
                         "run": r.run_dir.name, "episode": int(ep),
                         **_episode_standing(df.sort_values("step"))})
    return rows


def _standing_table(study: Study, per_ep: pd.DataFrame, n_episodes: int) -> pd.DataFrame:
    """Per variant: the mean over seeds of each run's episode means, 95 % bootstrap."""
    per_run = (per_ep.assign(arrived=per_ep["arrived"].astype(float))
               .groupby(["variant", "seed"], sort=False)[["standing_share", "arrived", "steps"]]
               .mean().reset_index())
    summary = []
    for v in study.variants:
        sub = per_run[per_run["variant"] == v.name]
        if sub.empty:
            continue
        row: dict[str, Any] = {"variant": v.name, "algo": v.algo, "seeds": len(sub),
                               "episodes": n_episodes}
        for key in ("standing_share", "arrived", "steps"):
            mean, lo, hi = bootstrap_ci(sub[key].to_list())
            row.update({f"{key}_mean": mean, f"{key}_ci_low": lo, f"{key}_ci_high": hi})
        summary.append(row)
    return pd.DataFrame(summary, columns=STANDING_COLUMNS)
