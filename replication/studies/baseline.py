"""The Krauss baseline: the platoon left to SUMO's car-following model (Sec. 4.4).

Each evaluation episode is recorded step by step (cell densities and speeds, the platoon's
position and speed, fuel and the reward under the same reward function) and saved under
``data/baseline/<config hash>/`` as CSV tables pandas reads, beside the config as JSON.
A rerun reuses the episodes already written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from replication.config import EnvConfig, config_hash, to_json
from replication.io import atomic_write_text
from replication.sim.rollout import record_episodes
from replication.sim.scenario import data_dir

__all__ = ["krauss_config", "controller_config", "run_krauss_baseline", "load_baseline"]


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
        Paths of the CSV tables ``krauss-ep{i}.csv``, one per episode.
    """
    cfg = krauss_config(cfg)
    folder = _folder(cfg, root)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "config.json", to_json(cfg))
    return record_episodes(cfg, "krauss", None, episodes, folder)


def load_baseline(cfg: EnvConfig, episodes: list[int], root: Path | None = None) -> pd.DataFrame:
    """Load (running what is missing) the Krauss baseline episodes as one table."""
    paths = run_krauss_baseline(cfg, episodes, root)
    return pd.concat([pd.read_csv(p) for p in paths], ignore_index=True)
