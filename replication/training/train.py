"""The training runner: one run = (TrainConfig, run folder), resumable and reproducible.

A run folder holds

- ``config.json``: ``to_json(cfg)``, written first; a folder is never reused for another
  config (:class:`ConfigMismatchError`);
- ``metrics.csv``: one row per finished episode (:data:`METRIC_COLUMNS`), appended live;
- ``checkpoint.pt``: agent state (networks, optimiser, replay memory, rngs, model),
  metrics and counters, written atomically at the first episode end after every
  ``checkpoint_every`` real steps;
- ``policy.pt``: the final greedy policy, ``model_params.npz`` (Dyna-Q: the Kalman-estimated
  V and R at the end), and ``done.json``: the completion marker, after which the checkpoint
  (about 80 MB with a full replay memory) is deleted;
- ``manifest.json``: hashes of the checkpoint and of the finished run's files, checked on
  resume and reuse, and ``.lock``, held by the one process that writes the folder
  (:mod:`replication.training.runfolder`).

Training stops with :class:`TrainingDiverged` when a loss or a network or model parameter
is not finite (checked at every episode end, before any checkpoint or completion marker is
written), so a diverged run is never stored as finished.

Reproducibility: ``torch.manual_seed(seed)``, the agent's own numpy Generator seeded with
``seed``, and episode ``k`` (0-based) reset with ``env.reset(seed=episode_seed(seed, k))``.
Checkpoints are taken at episode boundaries only, so a run interrupted at any point
(Ctrl-C, kill -9) and resumed produces the same metrics as an uninterrupted run (apart
from ``wall_time``). The run stops after exactly ``total_steps`` real steps; an episode
cut by the budget is not written to ``metrics.csv``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import ConfigError, TrainConfig, config_hash, to_json
from replication.io import atomic_path
from replication.training.episodes import (
    INFO_KEYS,
    METRIC_COLUMNS,
    ConfigMismatchError,
    TrainingDiverged,
    _append_metrics,
    _check_config,
    _finish_files,
    _write_metrics,
    episode_seed,
    nonfinite_parameter,
)
from replication.training.policy_eval import PolicyEval, PolicyEvaluator
from replication.training.runfolder import (
    check_finished,
    check_unfinished,
    load_checkpoint,
    run_lock,
    save_checkpoint,
)

__all__ = [
    "METRIC_COLUMNS",
    "INFO_KEYS",
    "ConfigMismatchError",
    "TrainingDiverged",
    "default_run_dir",
    "episode_seed",
    "run_training",
    "load_metrics",
    "load_policy",
]


CHECKPOINT_VERSION = 2  # 2: loaded with weights_only=True (numpy arrays as tensors)


def _check_finite(agent: Any, loss: float, step: int, episode: int, run_dir: Path) -> None:
    """Raise :class:`TrainingDiverged` on an infinite loss or a non-finite parameter."""
    bad = f"the TD loss is {loss}" if math.isinf(loss) else None
    if bad is None:
        bad = nonfinite_parameter(agent, ("q_net", "target_net"))
    model = getattr(agent, "model", None)
    if bad is None and model is not None and hasattr(model, "params"):
        for pname, value in model.params().items():
            if not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
                bad = f"model parameter {pname} is not finite"
                break
    if bad is not None:
        raise TrainingDiverged(
            f"training diverged at step {step} (episode {episode}): {bad}; the run in "
            f"{run_dir} is not marked finished and its last checkpoint is kept; a smaller "
            f"learning rate (--agent lr=...) or gradient clip (--agent grad_clip=...) is a "
            f"new run")


def default_run_dir(cfg: TrainConfig) -> Path:
    """``data/runs/{algo}-seed{seed}-{config_hash(cfg)}`` (``data/`` from :func:`data_dir`)."""
    from replication.sim.scenario import data_dir

    return data_dir() / "runs" / f"{cfg.algo}-seed{cfg.seed}-{config_hash(cfg)}"


def _make_agent(cfg: TrainConfig, env: Any, model_fn: Callable | None):
    from replication.agents.dqn import DQNAgent
    from replication.agents.dyna import DynaQAgent

    obs_space, act_space = env.observation_space, env.action_space
    if len(obs_space.shape) != 1 or not hasattr(act_space, "n"):
        raise ValueError(f"the environment must have a flat Box observation space and a "
                         f"Discrete action space, got {obs_space} and {act_space}")
    args = (obs_space.shape[0], int(act_space.n), cfg.agent, obs_space.low, obs_space.high,
            cfg.seed)
    if cfg.algo == "dqn":
        return DQNAgent(*args)
    from replication.core.model import FrozenModel, MacroModel, PersistenceModel

    kind = cfg.agent.planning_model  # docs/assumptions.md A21
    model = None  # "replay": planning updates on real replayed transitions, no model
    if kind in ("kalman", "untrained"):
        model = (MacroModel if model_fn is None else model_fn)(cfg.env, cfg.model)
        if kind == "untrained":
            model = FrozenModel(model)
    elif kind == "persistence":
        model = PersistenceModel(cfg.env, cfg.model)
    return DynaQAgent(*args, model=model)


def run_training(cfg: TrainConfig, run_dir: Path | None = None,
                 env_fn: Callable[[Any], Any] | None = None,
                 model_fn: Callable[[Any, Any], Any] | None = None,
                 progress: bool = True, policy_eval: PolicyEval | None = None) -> Path:
    """Train ``cfg.algo`` for ``cfg.total_steps`` real steps, resuming a checkpoint if any.

    Args:
        cfg: the run's configuration.
        run_dir: its folder; default :func:`default_run_dir`.
        env_fn: ``env_fn(cfg.env) -> gymnasium.Env``; default
            ``replication.sim.env.PlatoonEnv(cfg.env)``.
        model_fn: ``model_fn(cfg.env, cfg.model) -> model`` for ``dyna``; default
            ``replication.core.model.MacroModel(cfg.env, cfg.model)``. Used by
            ``cfg.agent.planning_model`` ``kalman`` and ``untrained`` (wrapped in
            ``FrozenModel``); ``persistence`` and ``replay`` do not use it.
        progress: show a tqdm progress bar.
        policy_eval: evaluate the greedy policy on held-out states during training
            (:mod:`replication.training.policy_eval`: a worker process, ``policy_eval.csv``);
            it only observes, so it is not part of ``cfg`` or of the folder's name. Not for
            ``sb3_dqn``. Default: off.

    Returns:
        The run folder. If it already holds a finished run of ``cfg`` (``done.json``),
        nothing is recomputed.

    Raises:
        ConfigMismatchError: the folder holds a run of another config.
        RunLockedError: another process is writing the folder.
        ManifestMismatchError: a checkpoint or a finished run's file differs from its
            recorded hash (the message names the file and what to do).
        TrainingDiverged: a non-finite loss or parameter.
    """
    if policy_eval is not None:
        if cfg.algo == "sb3_dqn":
            raise ConfigError("policy_eval is not available for algo 'sb3_dqn' (SB3's "
                              "DQN.learn drives its own loop); use it with 'dqn' or 'dyna'")
        policy_eval.check(cfg)
    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    if (run_dir / "done.json").exists():
        return _reuse(run_dir, cfg)
    with run_lock(run_dir):
        if (run_dir / "done.json").exists():  # finished by the lock's previous holder
            return _reuse(run_dir, cfg)
        if cfg.algo == "sb3_dqn":  # the peer implementation drives its own loop
            from replication.training.peer import train_peer

            return train_peer(cfg, run_dir, env_fn, progress)
        return _train(cfg, run_dir, env_fn, model_fn, progress, policy_eval)


def _reuse(run_dir: Path, cfg: TrainConfig) -> Path:
    """A finished run: check its files against its manifest (never adopted without one),
    then its config."""
    check_finished(run_dir)
    _check_config(run_dir, cfg)
    return run_dir


def _train(cfg: TrainConfig, run_dir: Path, env_fn: Callable | None, model_fn: Callable | None,
           progress: bool, policy_eval: PolicyEval | None = None) -> Path:
    """The training loop: resume, run episodes until the budget, checkpoint, finish."""
    # text (not tqdm.auto's widget), so an executed notebook keeps the final state
    from tqdm import tqdm

    from replication.agents.dqn import seed_torch

    _check_config(run_dir, cfg)
    check_unfinished(run_dir)
    if env_fn is None:
        from replication.sim.env import PlatoonEnv

        def env_fn(env_cfg):
            return PlatoonEnv(env_cfg)

    seed_torch(cfg.seed)
    env = env_fn(cfg.env)
    metrics_path, ckpt_path = run_dir / "metrics.csv", run_dir / "checkpoint.pt"
    bar = evaluator = None
    try:
        evaluator = PolicyEvaluator.start(policy_eval, cfg, run_dir)  # observes only
        agent = _make_agent(cfg, env, model_fn)
        rows, step, episode, elapsed_before = _resume(cfg, agent, ckpt_path, run_dir)
        _write_metrics(metrics_path, rows)  # drops rows written after the checkpoint
        every = cfg.checkpoint_every
        next_ckpt = (step // every + 1) * every
        t0 = time.perf_counter()
        bar = tqdm(total=cfg.total_steps, initial=step, disable=not progress,
                   desc=f"{cfg.algo} seed {cfg.seed}", unit="step", smoothing=0.05)
        while step < cfg.total_steps:
            step, row = _episode(cfg, env, agent, step, episode, run_dir, bar)
            if row is None:
                break  # budget reached mid-episode: the partial episode is not logged
            row["wall_time"] = elapsed_before + time.perf_counter() - t0
            rows.append(row)
            _append_metrics(metrics_path, row)
            episode += 1
            bar.set_postfix(ep=episode, reward=f"{row['reward']:.1f}", refresh=False)
            if evaluator is not None:
                evaluator.after_episode(agent, step)
            if step >= next_ckpt and step < cfg.total_steps:
                if evaluator is not None:
                    evaluator.sync()  # evaluations up to here are in the file first
                save_checkpoint({"version": CHECKPOINT_VERSION, "config": to_json(cfg),
                                 "agent": agent.state_dict(), "metrics": rows, "step": step,
                                 "episode": episode, "wall_time": row["wall_time"]},
                                ckpt_path)
                next_ckpt = (step // every + 1) * every
        if evaluator is not None:
            evaluator.finish(agent, step)  # policy_eval.csv complete before the manifest
    finally:
        if bar is not None:
            bar.close()
        if evaluator is not None:
            evaluator.close()
        env.close()
    _finish(cfg, agent, run_dir, step, episode, elapsed_before + time.perf_counter() - t0)
    return run_dir


def _resume(cfg: TrainConfig, agent: Any, ckpt_path: Path, run_dir: Path
            ) -> tuple[list[dict[str, Any]], int, int, float]:
    """The checkpoint's state loaded into ``agent``: (metrics rows, step, episode, wall time
    before this process); an empty start without a checkpoint."""
    if not ckpt_path.exists():
        return [], 0, 0, 0.0
    ckpt = load_checkpoint(ckpt_path)
    if (not isinstance(ckpt, dict) or ckpt.get("version") != CHECKPOINT_VERSION
            or ckpt.get("config") != to_json(cfg)):
        raise ConfigMismatchError(f"{ckpt_path} was written by another config or "
                                  f"version of the runner; delete it to start over")
    agent.load_state_dict(ckpt["agent"])
    step, episode = int(ckpt["step"]), int(ckpt["episode"])
    _check_finite(agent, 0.0, step, episode, run_dir)
    return list(ckpt["metrics"]), step, episode, float(ckpt["wall_time"])


def _episode(cfg: TrainConfig, env: Any, agent: Any, step: int, episode: int, run_dir: Path,
             bar: Any) -> tuple[int, dict[str, Any] | None]:
    """One training episode from ``reset``: (real step after it, its metrics row without
    ``wall_time``), the row None if the budget ended the episode."""
    from replication.agents.dqn import linear_epsilon

    obs, _ = env.reset(seed=episode_seed(cfg.seed, episode))
    ep_reward, length, losses = 0.0, 0, []
    sums = dict.fromkeys(INFO_KEYS, 0.0)
    seen: set[str] = set()
    terminated = truncated = False
    while step < cfg.total_steps:
        action = agent.act(obs, step)
        obs_next, r, terminated, truncated, info = env.step(action)
        out = agent.observe(obs, action, float(r), obs_next, bool(terminated), step)
        if math.isinf(out["loss"]):
            _check_finite(agent, out["loss"], step, episode, run_dir)
        if not math.isnan(out["loss"]):
            losses.append(out["loss"])
        ep_reward += float(r)
        for k in INFO_KEYS:
            if k in info:
                sums[k] += float(info[k])
                seen.add(k)
        step += 1
        length += 1
        obs = obs_next
        bar.update(1)
        if terminated or truncated:
            break
    _check_finite(agent, 0.0, step, episode, run_dir)
    if not (terminated or truncated):
        return step, None
    return step, {"episode": episode, "step": step, "reward": ep_reward,
                  **{k: (sums[k] if k in seen else math.nan) for k in INFO_KEYS},
                  "length": length, "timed_out": bool(truncated and not terminated),
                  "epsilon": linear_epsilon(step - 1, cfg.agent),
                  "loss": float(np.mean(losses)) if losses else math.nan}


def _finish(cfg: TrainConfig, agent: Any, run_dir: Path, step: int, episode: int,
            wall: float) -> None:
    """Write the policy, the model's final V and R, the manifest and ``done.json``; drop the
    checkpoint."""
    agent.save_policy(run_dir / "policy.pt")
    model = getattr(agent, "model", None)
    if model is not None and hasattr(model, "params"):
        # the Kalman-estimated V and R at the end of training, for the model validation
        with atomic_path(run_dir / "model_params.npz") as tmp:
            np.savez(tmp, **{k: np.asarray(v) for k, v in model.params().items()})
    _finish_files(cfg, run_dir, step, episode, wall)


def load_metrics(run_dir: str | Path) -> pd.DataFrame:
    """The per-episode metrics of a run (finished or in progress)."""
    return pd.read_csv(Path(run_dir) / "metrics.csv")


def load_policy(run_dir: str | Path, check: bool = True) -> Callable[[np.ndarray], int]:
    """The final greedy policy of a finished run, as ``obs -> action``.

    Args:
        run_dir: the run folder.
        check: check the run's files against its manifest first (a finished run without
            a complete manifest is refused, never adopted).

    Raises:
        FileNotFoundError: the run is not finished.
        ManifestMismatchError: a file differs from its recorded hash.
    """
    from replication.agents.dqn import load_greedy_policy

    path = Path(run_dir) / "policy.pt"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: the run in {run_dir} is not finished")
    if check and (Path(run_dir) / "done.json").exists():
        check_finished(Path(run_dir))
    return load_greedy_policy(path)
