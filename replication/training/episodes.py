"""What every training loop shares (ours, the batched learner's, the peer's): the episodes'
reset seeds and the ``info`` entries summed over them, the run folder's ``config.json``,
``metrics.csv`` and completion (``done.json``), and the check for a diverged network.

Below :mod:`replication.training.train`, :mod:`replication.training.batched` and
:mod:`replication.training.peer`, which all import it; it imports only the configs, the
atomic writes and :mod:`replication.training.runfolder`.
"""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path
from typing import Any

from replication.config import TrainConfig, config_hash, to_dict, to_json
from replication.io import atomic_path, atomic_write_text
from replication.training.runfolder import RunFolderError, record_finished

__all__ = ["METRIC_COLUMNS", "INFO_KEYS", "ConfigMismatchError", "TrainingDiverged",
           "episode_seed", "nonfinite_parameter"]


METRIC_COLUMNS = ("episode", "step", "reward", "r_fc", "r_bonus", "r_ot", "r_acc", "fuel",
                  "length", "timed_out", "epsilon", "loss", "wall_time")
"""Columns of ``metrics.csv``: episode index (0-based), cumulative real steps at the
episode's end, episode sums of the reward and of the ``info`` entries :data:`INFO_KEYS`
(nan when the environment does not report one), episode length, whether it ended by
truncation, epsilon at its last step, mean real TD loss over its updates (nan if none),
seconds of training so far."""


INFO_KEYS = ("r_fc", "r_bonus", "r_ot", "r_acc", "fuel")
"""Per-step ``info`` entries summed over each episode."""


class ConfigMismatchError(ValueError):
    """A run folder already holds a run of a different configuration."""


class TrainingDiverged(RuntimeError):
    """A non-finite loss or parameter: the run stops, nothing is marked finished."""


def nonfinite_parameter(owner: Any, names: tuple[str, ...]) -> str | None:
    """``"parameter NET.P is not finite"`` for the first such parameter of the named nets.

    Args:
        owner: object whose attributes ``names`` are torch modules (missing ones skipped).
        names: attribute names of the networks to check, in order.

    Returns:
        The message for the first non-finite parameter, or None when all are finite.
    """
    for name in names:
        net = getattr(owner, name, None)
        if net is None or not hasattr(net, "named_parameters"):
            continue
        for pname, param in net.named_parameters():
            if not bool(param.detach().isfinite().all()):
                return f"parameter {name}.{pname} is not finite"
    return None


def episode_seed(seed: int, episode: int) -> int:
    """Seed of the ``env.reset`` of episode ``episode`` (0-based) of a run seeded ``seed``."""
    return seed * 100_003 + episode


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _check_config(run_dir: Path, cfg: TrainConfig) -> bool:
    """Write config.json if absent; raise if it holds another config. True if it existed."""
    path = run_dir / "config.json"
    if not path.exists():
        atomic_write_text(path, to_json(cfg))
        return False
    try:
        saved = _flatten(json.loads(path.read_text()))
    except (ValueError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path} is not valid JSON ({exc}); the folder is damaged: "
                             f"delete {run_dir} to start the run over") from None
    wanted = _flatten(to_dict(cfg))
    diff = sorted(k for k in saved.keys() | wanted.keys() if saved.get(k) != wanted.get(k))
    if diff:
        shown = "; ".join(f"{k}: saved {saved.get(k)!r}, requested {wanted.get(k)!r}"
                          for k in diff[:10])
        raise ConfigMismatchError(
            f"run folder {run_dir} holds a run with a different config ({len(diff)} "
            f"field(s) differ: {shown}); use another run_dir or delete the folder")
    return True


def _write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite ``metrics.csv`` atomically with ``rows``."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _append_metrics(path: Path, row: dict[str, Any]) -> None:
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=METRIC_COLUMNS).writerow(row)


def _finish_files(cfg: TrainConfig, run_dir: Path, step: int, episode: int,
                  wall: float) -> None:
    """Once the policy is written: the manifest and ``done.json``; drop the checkpoint."""
    done = json.dumps({"steps": step, "episodes": episode, "wall_time": wall,
                       "config_hash": config_hash(cfg)}, indent=2)
    # the manifest records done.json before it is written: done.json marks a complete folder
    record_finished(run_dir, {"done.json": hashlib.sha256(done.encode()).hexdigest()})
    atomic_write_text(run_dir / "done.json", done)
    (run_dir / "checkpoint.pt").unlink(missing_ok=True)  # complete without it (~80 MB)
