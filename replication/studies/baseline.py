"""The Krauss baseline: the platoon left to SUMO's car-following model (Sec. 4.4).

Each evaluation episode is recorded step by step (cell densities and speeds, the platoon's
position and speed, fuel and the reward under the same reward function) and saved under
``data/baseline/<config hash>/`` as verified binary recordings
(:func:`replication.sim.rollout.write_recording`: ``krauss-ep<i>.npz``, keyed by the config
hash and the episode), beside the config as JSON. A rerun reuses the episodes that are
intact; a truncated, edited, empty or swapped one is simulated again.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from replication.config import EnvConfig, config_hash, to_json
from replication.io import atomic_write_text
from replication.sim.rollout import RECORDING_SUFFIX, read_recording, record_episodes
from replication.sim.scenario import data_dir

__all__ = ["krauss_config", "controller_config", "run_krauss_baseline", "load_baseline",
           "baseline_key"]


def krauss_config(cfg: EnvConfig) -> EnvConfig:
    """The same environment with the platoon driven by SUMO's Krauss model."""
    return dataclasses.replace(cfg, platoon_control="krauss")


def controller_config(cfg: EnvConfig, policy: object | None) -> EnvConfig:
    """The environment for a controller: Krauss-driven without a policy, agent-driven with one."""
    if policy is None:
        return krauss_config(cfg)
    return dataclasses.replace(cfg, platoon_control="agent")


def _folder(cfg: EnvConfig, root: Path | None) -> Path:
    root = Path(root) if root is not None else data_dir() / "baseline"
    return root / f"{cfg.scenario.variant}-{config_hash(cfg)}"


def run_krauss_baseline(cfg: EnvConfig, episodes: list[int], root: Path | None = None
                        ) -> list[Path]:
    """Record the Krauss-driven platoon on the given warm-up states (one episode each).

    Args:
        cfg: the environment (its ``platoon_control`` is set to ``krauss``).
        episodes: warm-up state indices, each in ``[0, n_warmup_states)``.
        root: output root (default ``data/baseline``).

    Returns:
        Paths of the recordings ``krauss-ep{i}.npz``, one per episode (read them with
        :func:`load_baseline` or :func:`replication.sim.rollout.read_recording`).
    """
    cfg = krauss_config(cfg)
    folder = _folder(cfg, root)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "config.json", to_json(cfg))
    return record_episodes(cfg, "krauss", None, episodes, folder,
                           "{name}-ep{i}" + RECORDING_SUFFIX, baseline_key(cfg))


def baseline_key(cfg: EnvConfig) -> dict[str, str]:
    """The part of a baseline recording's key that names its environment."""
    return {"env": config_hash(krauss_config(cfg))}


def load_baseline(cfg: EnvConfig, episodes: list[int], root: Path | None = None) -> pd.DataFrame:
    """Load (running what is missing or damaged) the Krauss baseline episodes as one table."""
    paths = run_krauss_baseline(cfg, episodes, root)
    key = baseline_key(cfg)
    return pd.concat([read_recording(p, {**key, "controller": "krauss", "episode": int(i)})
                      for p, i in zip(paths, episodes, strict=True)], ignore_index=True)
