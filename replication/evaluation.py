"""Evaluation of trained policies against the Krauss-driven platoon (Sec. 4.4, Figs. 5-6).

Every controller (the Krauss baseline, and each trained run's greedy policy) drives the
platoon over the same evaluation episodes (the same warm-up states, so the same traffic at
the start). Each episode is recorded step by step and saved under
``data/evaluation/<env config hash>/<controller>-ep<i>.csv``; a rerun reuses what exists.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.baseline import controller_config
from replication.calibration import congestion_stats
from replication.config import FUEL_MODES, EnvConfig, config_hash, to_json
from replication.io import atomic_write_text
from replication.reward import REWARD_KEYS, step_fuel
from replication.rollout import record_episodes, states_from_table
from replication.scenario import data_dir

__all__ = ["evaluate_controller", "evaluate_runs", "episode_metrics", "summarise",
           "fuel_reduction", "reduction_intervals", "random_policy", "RANDOM"]

Policy = Callable[[np.ndarray], int]


def _folder(cfg: EnvConfig, root: Path | None) -> Path:
    root = Path(root) if root is not None else data_dir() / "evaluation"
    cfg = dataclasses.replace(cfg, platoon_control="agent")
    return root / f"{cfg.scenario.variant}-{config_hash(cfg)}"


def evaluate_controller(cfg: EnvConfig, name: str, policy: Policy | None,
                        episodes: Sequence[int], root: Path | None = None,
                        stem: str | None = None) -> pd.DataFrame:
    """Record one controller on the evaluation episodes (reusing finished episodes).

    Args:
        cfg: the environment.
        name: controller name in the tables (``krauss``, ``dyna-seed0``, ...).
        policy: greedy policy ``obs -> action``; ``None`` means the Krauss baseline.
        episodes: warm-up state indices.
        root: output root (default ``data/evaluation``).
        stem: file name stem, ``<stem>-ep<i>.csv`` (default ``name``). It must identify the
            policy, not just its name: a trained run's is its run folder's name, which
            carries the hash of its training config, so that policies of two profiles with
            the same ``name`` never share recordings.

    Returns:
        The per-step tables of all episodes with ``controller`` and ``episode`` columns.
    """
    folder = _folder(cfg, root)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "config.json", to_json(cfg))
    paths = record_episodes(controller_config(cfg, policy), name, policy, episodes, folder,
                            pattern=f"{stem or name}-ep{{i}}.csv")
    return pd.concat([pd.read_csv(p) for p in paths], ignore_index=True)


RANDOM = "random"
"""Controller name of the uniformly random policy (how hard is it not to time out?)."""


def random_policy(n_actions: int, seed: int) -> Policy:
    """A policy that ignores the observation and draws actions uniformly, seeded.

    Args:
        n_actions: size of the discrete action space.
        seed: seed of its own numpy generator.
    """
    rng = np.random.default_rng(seed)
    return lambda obs: int(rng.integers(n_actions))


def evaluate_runs(cfg: EnvConfig, runs: dict[str, Path], episodes: Sequence[int],
                  root: Path | None = None, random: bool = True) -> pd.DataFrame:
    """Evaluate the Krauss baseline, a random policy and the final greedy policy of every run.

    Args:
        cfg: the environment the policies were trained on.
        runs: controller name -> finished run folder.
        episodes: warm-up state indices.
        root: output root.
        random: also drive every episode with :func:`random_policy` (seeded by the
            episode index, so each episode is reproducible on its own): the reference for
            how often an untrained agent times out (report row F4).

    Returns:
        All per-step tables, one ``controller`` per policy plus ``krauss`` (and ``random``).
    """
    from replication.train import load_policy

    frames = [evaluate_controller(cfg, "krauss", None, episodes, root)]
    if random:
        frames += [evaluate_controller(cfg, RANDOM, random_policy(cfg.n_actions, 7919 + i),
                                       [i], root) for i in episodes]
    for name, run_dir in runs.items():
        frames.append(evaluate_controller(cfg, name, load_policy(run_dir), episodes, root,
                                          stem=Path(run_dir).name))
    return pd.concat(frames, ignore_index=True)


def episode_metrics(steps: pd.DataFrame, cfg: EnvConfig, threshold: float = 10.0
                    ) -> pd.DataFrame:
    """One row per (controller, episode): reward, fuel, travel time, congestion.

    Args:
        steps: per-step tables from :func:`evaluate_controller`.
        cfg: the environment (cell geometry).
        threshold: congestion threshold, veh/cell.

    Returns:
        Columns fuel_<mode> (the episode's fuel under each ``fuel_mode``, whichever the
        reward used), controller, episode, reward, the reward components, fuel (L), steps,
        travel_time (s), arrived, timed_out, share_congested (share of steps with any cell
        above ``threshold``), peak_density, peak_cell, congested_cells, max_cell_share.
    """
    n = cfg.scenario.n_cells
    rows: list[dict[str, Any]] = []
    for (ctrl, ep), df in steps.groupby(["controller", "episode"], sort=False):
        body = df[df["step"] > 0]
        rho = df[[f"rho_{i}" for i in range(1, n + 1)]].to_numpy()
        st = congestion_stats(rho, threshold)
        states = states_from_table(body, n)
        by_mode = {f"fuel_{mode}": float(step_fuel(states, mode, cfg.scenario.dt).sum())
                   for mode in FUEL_MODES}
        rows.append({**by_mode,
            "controller": ctrl, "episode": int(ep),
            "reward": float(body["reward"].sum()),
            **{k: float(body[k].sum()) for k in REWARD_KEYS},
            "fuel": float(body["fuel"].sum()),
            "steps": int(body["step"].max()),
            "travel_time": float(df["time"].max() - df["time"].min()),
            "arrived": bool(body["terminated"].astype(bool).any()),
            "timed_out": bool(body["truncated"].astype(bool).any()),
            "share_congested": st["any_share"], "peak_density": st["peak"],
            "peak_cell": st["peak_cell"], "max_cell_share": st["max_share"],
            "congested_cells": " ".join(map(str, st["congested_cells"])),
        })
    return pd.DataFrame(rows)


def fuel_reduction(metrics: pd.DataFrame, baseline: str = "krauss") -> pd.DataFrame:
    """Fuel reduction of every controller against ``baseline`` on the same episodes, in %.

    Returns:
        ``metrics`` with columns ``fuel_baseline`` and ``fuel_reduction_pct``
        (``100 * (baseline - fuel) / baseline``), and ``reduction_pct_<mode>`` for the fuel
        under each ``fuel_mode``.
    """
    out = metrics.copy()
    base_rows = metrics[metrics["controller"] == baseline].set_index("episode")
    out["fuel_baseline"] = out["episode"].map(base_rows["fuel"])
    out["fuel_reduction_pct"] = 100.0 * (out["fuel_baseline"] - out["fuel"]) / out["fuel_baseline"]
    for mode in FUEL_MODES:
        col = f"fuel_{mode}"
        if col in metrics:
            base = out["episode"].map(base_rows[col])
            out[f"reduction_pct_{mode}"] = 100.0 * (base - out[col]) / base
    return out


def _reduction_of_means(fuel: np.ndarray, base: np.ndarray, axis: int = -1) -> np.ndarray:
    """``100 * (1 - mean(fuel) / mean(base))``: the paper's 1 - 395.60 / 440.12 = 10.11 %."""
    return 100.0 * (1.0 - np.mean(fuel, axis=axis) / np.mean(base, axis=axis))


def _mean_of_reductions(fuel: np.ndarray, base: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean over episodes of each episode's own ``100 * (base - fuel) / base``."""
    return np.mean(100.0 * (base - fuel) / base, axis=axis)


def reduction_intervals(fuel: np.ndarray, base: np.ndarray, confidence: float = 0.95,
                        seed: int = 0) -> dict[str, float]:
    """Both definitions of the fuel reduction with paired bootstrap confidence intervals.

    Each policy-episode is paired with the baseline episode that starts from the same
    warm-up state; the pairs are resampled together (``scipy.stats.bootstrap``, percentile
    method, 9999 resamples, seeded) so the interval reflects the spread over evaluation
    episodes and training seeds (docs/assumptions.md, A16).

    Args:
        fuel: shape (n,), the controller's fuel per episode.
        base: shape (n,), the baseline's fuel on the same episodes.
        confidence: the interval's confidence level.
        seed: seed of the bootstrap's generator.

    Returns:
        ``of_means``, ``of_means_ci_low``, ``of_means_ci_high``, ``mean_of``,
        ``mean_of_ci_low``, ``mean_of_ci_high`` in %.
    """
    from scipy.stats import bootstrap

    fuel, base = np.asarray(fuel, dtype=float), np.asarray(base, dtype=float)
    out: dict[str, float] = {}
    for key, stat in (("of_means", _reduction_of_means), ("mean_of", _mean_of_reductions)):
        out[key] = float(stat(fuel, base))
        if fuel.size < 2 or np.allclose(fuel, base):
            out[f"{key}_ci_low"] = out[f"{key}_ci_high"] = out[key]
            continue
        res = bootstrap((fuel, base), stat, paired=True, vectorized=True,
                        confidence_level=confidence, method="percentile",
                        rng=np.random.default_rng(seed))
        out[f"{key}_ci_low"] = float(res.confidence_interval.low)
        out[f"{key}_ci_high"] = float(res.confidence_interval.high)
    return out


def summarise(metrics: pd.DataFrame) -> pd.DataFrame:
    """Mean, standard deviation and median over episodes (and seeds) per method.

    The method is the controller name without its ``-seedN`` suffix, so the spread covers
    both training seeds and evaluation episodes. The fuel reduction against Krauss comes
    in two definitions (A16), each with a 95 % paired bootstrap interval:
    ``fuel_reduction_of_means_pct`` (``100 * (1 - mean fuel / mean Krauss fuel)``, the
    arithmetic of the paper's 10.11 %) and ``fuel_reduction_pct_mean`` (the mean of each
    episode's own reduction), with ``_ci_low`` / ``_ci_high`` columns.
    """
    m = fuel_reduction(metrics)
    m["method"] = m["controller"].str.replace(r"-seed\d+$", "", regex=True)
    cols = ["reward", "fuel", "fuel_reduction_pct", "travel_time", "share_congested",
            "peak_density", "timed_out"] + [c for c in m.columns if c.startswith("reduction_pct_")
                                            or (c.startswith("fuel_") and c[5:] in FUEL_MODES)]
    m["timed_out"] = m["timed_out"].astype(float)
    agg = m.groupby("method")[cols].agg(["mean", "std", "median"])
    agg.columns = [f"{a}_{b}" for a, b in agg.columns]
    agg["n"] = m.groupby("method").size()
    for method, g in m.groupby("method"):
        iv = reduction_intervals(g["fuel"].to_numpy(), g["fuel_baseline"].to_numpy())
        agg.loc[method, "fuel_reduction_of_means_pct"] = iv["of_means"]
        for end in ("low", "high"):
            agg.loc[method, f"fuel_reduction_of_means_pct_ci_{end}"] = iv[f"of_means_ci_{end}"]
            agg.loc[method, f"fuel_reduction_pct_ci_{end}"] = iv[f"mean_of_ci_{end}"]
    return agg.reset_index()
