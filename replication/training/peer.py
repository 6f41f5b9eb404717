"""Training runs of the peer DQN (Stable-Baselines3, :mod:`replication.agents.peer`).

A run of ``TrainConfig(algo="sb3_dqn")`` goes through
:func:`replication.training.train.run_training` like any other (same folder, lock,
``config.json``, manifest and ``done.json``), and writes the same ``metrics.csv``
(:data:`~replication.training.train.METRIC_COLUMNS`; ``loss`` is nan, ``epsilon`` is SB3's
exploration rate) and a ``policy.pt`` in our format, so the studies summarise it and the
evaluation drives it like our own DQN. Episode ``k`` is reset with
``episode_seed(seed, k)``, the warm-up states of our runs of the same seed.

SB3 drives its own loop (``DQN.learn``), so a run is not checkpointed: an interrupted run
starts over (a run of the studies' 30k steps takes a few minutes).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from replication.config import TrainConfig
from replication.training.episodes import (
    INFO_KEYS,
    TrainingDiverged,
    _append_metrics,
    _check_config,
    _finish_files,
    _write_metrics,
    episode_seed,
    nonfinite_parameter,
)
from replication.training.runfolder import check_unfinished

__all__ = ["EpisodeLog", "train_peer"]


class EpisodeLog(gym.Wrapper):
    """Seeds every reset as our training loop does and appends each finished episode to
    ``metrics.csv``.

    Args:
        env: the environment (raw observations or normalised; rewards and ``info`` as
            :class:`replication.sim.env.PlatoonEnv` reports them).
        seed: the run's seed (episode ``k`` is reset with ``episode_seed(seed, k)``).
        write: called with each finished episode's metrics row.
        exploration: returns the current exploration rate (SB3's ``exploration_rate``).
    """

    def __init__(self, env: gym.Env, seed: int, write: Callable[[dict[str, Any]], None],
                 exploration: Callable[[], float] = lambda: math.nan) -> None:
        super().__init__(env)
        self.seed, self.write, self.exploration = seed, write, exploration
        self.episode, self.steps, self.t0 = 0, 0, time.perf_counter()
        self._reset_sums()

    def _reset_sums(self) -> None:
        self.reward, self.length = 0.0, 0
        self.sums = dict.fromkeys(INFO_KEYS, 0.0)
        self.seen: set[str] = set()

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[Any, dict[str, Any]]:
        self._reset_sums()  # SB3's seed is ignored: our episodes' warm-up states
        return self.env.reset(seed=episode_seed(self.seed, self.episode), options=options)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self.length += 1
        self.reward += float(r)
        for k in self.sums:
            if k in info:
                self.sums[k] += float(info[k])
                self.seen.add(k)
        if terminated or truncated:
            self.write({"episode": self.episode, "step": self.steps, "reward": self.reward,
                        **{k: (v if k in self.seen else math.nan) for k, v in self.sums.items()},
                        "length": self.length, "timed_out": bool(truncated and not terminated),
                        "epsilon": float(self.exploration()), "loss": math.nan,
                        "wall_time": time.perf_counter() - self.t0})
            self.episode += 1
        return obs, r, terminated, truncated, info


def train_peer(cfg: TrainConfig, run_dir: Path, env_fn: Callable[[Any], Any] | None,
               progress: bool) -> Path:
    """Train SB3's DQN for ``cfg.total_steps`` real steps into ``run_dir`` (lock held).

    Raises:
        TrainingDiverged: a network parameter is not finite at the end.
    """
    from replication.agents.dqn import seed_torch
    from replication.agents.peer import NormalizedObservation, export_policy, make_sb3_dqn

    _check_config(run_dir, cfg)
    check_unfinished(run_dir)
    if env_fn is None:
        from replication.sim.env import PlatoonEnv

        env_fn = PlatoonEnv
    seed_torch(cfg.seed)
    metrics = run_dir / "metrics.csv"
    _write_metrics(metrics, [])  # no checkpoint: a rerun starts over
    raw = env_fn(cfg.env)
    low, high = raw.observation_space.low, raw.observation_space.high
    model = None
    log = EpisodeLog(NormalizedObservation(raw), cfg.seed,
                     lambda row: _append_metrics(metrics, row),
                     lambda: model.exploration_rate if model is not None else math.nan)
    try:
        model = make_sb3_dqn(log, cfg.agent, cfg.total_steps, cfg.seed)
        model.learn(total_timesteps=cfg.total_steps, progress_bar=False)
    finally:
        log.close()
    bad = nonfinite_parameter(model, ("q_net", "q_net_target"))
    if bad is not None:
        raise TrainingDiverged(f"training diverged: {bad} in SB3's DQN; {run_dir} is not "
                                  f"marked finished")
    export_policy(model, np.asarray(low), np.asarray(high), cfg.agent, run_dir / "policy.pt")
    _finish_files(cfg, run_dir, log.steps, log.episode, time.perf_counter() - log.t0)
    return run_dir
