"""Run one episode of the platoon environment and record every step as a table."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import EnvConfig
from replication.core.reward import REWARD_KEYS
from replication.core.state import StateLayout
from replication.io import atomic_to_csv
from replication.sim.env import PlatoonEnv

__all__ = ["rollout", "record_episodes", "record_missing", "state_columns", "states_from_table",
           "window_rollout", "episode_rows", "NETWORK_KEYS"]

NETWORK_KEYS = ("n_hdv", "n_pending", "fuel_hdv", "fuel_platoon", "arrived_hdv", "n_hdv_drop")
"""Columns of :func:`window_rollout` from :class:`replication.sim.sumo_sim.NetworkMeasures`."""

Policy = Callable[[np.ndarray], int]


def state_columns(n_cells: int) -> list[str]:
    """Column names of the state vector: x_p, v_p, rho_1..rho_n, vbar_1..vbar_n."""
    return StateLayout(n_cells).columns()


def states_from_table(df: pd.DataFrame, n_cells: int) -> np.ndarray:
    """The states of a rollout table as an array of shape (T + 1, 2 + 2n)."""
    return df[state_columns(n_cells)].to_numpy(dtype=np.float64)


def _step_row(k: int, obs: np.ndarray, action: int, r: float, term: bool, trunc: bool,
              info: dict[str, Any], cols: list[str]) -> dict[str, Any]:
    """The table row of episode step ``k``: the state after it and what the step gave."""
    return {"step": k, "time": info["time"], **dict(zip(cols, obs.tolist(), strict=True)),
            "action": action, "accel": info["accel"], "speed_cmd": info["speed_cmd"],
            "reward": r, **{key: info[key] for key in REWARD_KEYS}, "fuel": info["fuel"],
            "terminated": term, "truncated": trunc}


def rollout(env: PlatoonEnv, policy: Policy | None = None, seed: int | None = None,
            warmup_index: int | None = None,
            on_step: Callable[[np.ndarray, int, np.ndarray, dict[str, Any]], None] | None = None,
            ) -> pd.DataFrame:
    """Run one episode and return one row per state.

    Args:
        env: the environment (``platoon_control="krauss"`` ignores the policy).
        policy: observation -> action index; ``None`` sends action 0 (used under Krauss).
        seed: seed passed to ``reset``.
        warmup_index: warm-up state to start from (drawn from the seed if None).
        on_step: called as ``on_step(obs, action, next_obs, info)`` after every step.

    Returns:
        Row 0 is the initial state (step 0, no reward); row k the state after step k with
        the reward components, fuel, action and commanded acceleration of that step.
        Columns: step, time, the state (:func:`state_columns`), action, accel, speed_cmd,
        reward, r_fc, r_bonus, r_ot, r_acc, fuel, terminated, truncated.
    """
    options = {"warmup_index": warmup_index} if warmup_index is not None else None
    obs, info = env.reset(seed=seed, options=options)
    n = env.config.scenario.n_cells
    cols = state_columns(n)
    rows: list[dict[str, Any]] = [{"step": 0, "time": info["time"],
                                   **dict(zip(cols, obs.tolist(), strict=True))}]
    done = False
    k = 0
    while not done:
        action = 0 if policy is None else int(policy(obs))
        nxt, r, term, trunc, info = env.step(action)
        if on_step is not None:
            on_step(obs, action, nxt, info)
        k += 1
        rows.append(_step_row(k, nxt, action, r, term, trunc, info, cols))
        obs = nxt
        done = term or trunc
    return pd.DataFrame(rows)


def record_episodes(cfg: EnvConfig, name: str, policy: Policy | None, episodes: Sequence[int],
                    folder: Path, pattern: str = "{name}-ep{i}.csv") -> list[Path]:
    """Record one controller on warm-up states ``episodes``, one CSV each, reusing files.

    Args:
        cfg: the environment (``platoon_control`` decides who drives).
        name: controller name: the files (``pattern``) have columns ``controller`` and
            ``episode`` before those of :func:`rollout`.
        policy: observation -> action, or ``None`` (action 0; used under Krauss control).
        episodes: warm-up state indices, each in ``[0, n_warmup_states)``.
        folder: output folder.
        pattern: file name of episode ``i``.

    Returns:
        The CSV paths, one per episode; an episode whose file exists is not re-simulated.
    """
    for i in episodes:
        if not 0 <= i < cfg.n_warmup_states:
            raise ValueError(f"episodes must be warm-up indices in [0, {cfg.n_warmup_states - 1}]"
                             f", got {i}")
    folder.mkdir(parents=True, exist_ok=True)

    def record(env: PlatoonEnv, i: int) -> pd.DataFrame:
        df = rollout(env, policy, seed=i, warmup_index=i)
        df.insert(0, "episode", i)
        df.insert(0, "controller", name)
        return df

    return record_missing(cfg, episodes, lambda i: folder / pattern.format(name=name, i=i),
                          record)


def record_missing(cfg: EnvConfig, episodes: Sequence[int], path_of: Callable[[int], Path],
                   record: Callable[[PlatoonEnv, int], pd.DataFrame]) -> list[Path]:
    """``record(env, i)`` written atomically to ``path_of(i)`` for every episode whose file
    does not exist yet; the environment is opened only if one is missing, and closed.

    Returns:
        The paths, one per episode, in order.
    """
    paths = []
    env: PlatoonEnv | None = None
    try:
        for i in episodes:
            path = path_of(i)
            if not path.exists():
                env = env or PlatoonEnv(cfg)
                atomic_to_csv(record(env, i), path)
            paths.append(path)
    finally:
        if env is not None:
            env.close()
    return paths


def window_rollout(env: PlatoonEnv, policy: Policy | None, window_steps: int, warmup_index: int,
                   seed: int | None = None, remove_platoon: bool = False) -> pd.DataFrame:
    """One episode and the whole road over a fixed window from the platoon's entry.

    SUMO runs ``window_steps`` steps from the reset whatever the platoon does: while the
    episode runs the policy commands the platoon exactly as in :func:`rollout` (the same
    trajectory, step for step); after it terminates SUMO runs on without the platoon; after a
    timeout the platoon is handed back to SUMO's car-following; with ``remove_platoon`` it is
    taken off the road at the reset and there is no episode.

    Args:
        env: the environment (``platoon_control="krauss"`` ignores the policy).
        policy: observation -> action index; ``None`` sends action 0.
        window_steps: steps of the window (>= the environment's ``time_limit``).
        warmup_index: warm-up state to start from.
        seed: seed passed to ``reset``.
        remove_platoon: the "no platoon" reference.

    Returns:
        ``window_steps + 1`` rows: the columns of :func:`rollout` (NaN outside the episode),
        ``in_episode`` (the step belongs to the episode) and :data:`NETWORK_KEYS` (the step's
        network measures; row 0 holds those of the warm-up's last step).
    """
    if window_steps < env.config.time_limit:
        raise ValueError(f"window_steps must be >= time_limit = {env.config.time_limit}, "
                         f"got {window_steps}")
    obs, info = env.reset(seed=seed, options={"warmup_index": warmup_index})
    if remove_platoon:
        env.remove_platoon()
    cols = state_columns(env.config.scenario.n_cells)
    rows: list[dict[str, Any]] = [{"step": 0, "time": info["time"], "in_episode": False,
                                   **dict(zip(cols, obs.tolist(), strict=True)),
                                   **env.network_measures()}]
    running = not remove_platoon
    for k in range(1, window_steps + 1):
        if running:
            action = 0 if policy is None else int(policy(obs))
            obs, r, term, trunc, info = env.step(action)
            row: dict[str, Any] = {"in_episode": True,
                                   **_step_row(k, obs, action, r, term, trunc, info, cols)}
            running = not (term or trunc)
            if trunc and not term:
                env.release_platoon()
        else:
            obs = env.advance()
            row = {"step": k, "time": rows[-1]["time"] + env.config.scenario.dt,
                   "in_episode": False, **dict(zip(cols, obs.tolist(), strict=True))}
        row.update(env.network_measures())
        rows.append(row)
    columns = ["step", "time", "in_episode", *cols, "action", "accel", "speed_cmd", "reward",
               *REWARD_KEYS, "fuel", "terminated", "truncated", *NETWORK_KEYS]
    return pd.DataFrame(rows).reindex(columns=columns)


def episode_rows(window: pd.DataFrame) -> pd.DataFrame:
    """The paper's episode in a recording of :func:`window_rollout`: state 0 and the episode's
    steps (the rows of :func:`rollout` for the same state and policy)."""
    return window[(window["step"] == 0) | window["in_episode"].astype(bool)]
