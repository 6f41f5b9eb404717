"""Giving a finished training run the greedy learning curve it was trained without: the run
is trained again with the held-out evaluation (:mod:`replication.training.policy_eval`) and
the curve is adopted only if the retrained run is the committed one.

Above both :mod:`replication.training.train` (which it runs) and
:mod:`replication.training.policy_eval` (whose curve it adopts).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from replication.config import ConfigError, TrainConfig
from replication.io import atomic_path
from replication.training.policy_eval import EVAL_FILE, PolicyEval, load_policy_eval

__all__ = ["backfill_policy_eval"]


def backfill_policy_eval(run_dir: str | Path, spec: PolicyEval, scratch: str | Path
                         ) -> pd.DataFrame:
    """Give a finished run that was trained without it its greedy learning curve.

    The run is trained again from its own ``config.json`` in ``scratch`` with ``spec``
    (the same seed gives the same run), and the curve is adopted only if the retrained run
    is the committed one: ``policy.pt`` and ``model_params.npz`` equal to the bit and
    ``metrics.csv`` equal except for its ``wall_time`` column. Then ``policy_eval.csv`` is
    copied into the run folder and recorded in its manifest; nothing else of the folder
    changes. A run that already has a curve is returned as it is.

    Args:
        run_dir: a finished run folder (``done.json``, verified manifest).
        spec: the evaluation points and held-out states.
        scratch: an empty or missing folder for the retraining (left in place).

    Returns:
        The adopted ``policy_eval.csv``.

    Raises:
        ConfigError: ``scratch`` is a file or a folder that is not empty (a leftover
            checkpoint there would be resumed instead of retraining from the first step), the
            run is not finished, or its retraining differs from it (the message names the
            file); all but the last before anything is trained.
    """
    import json

    from replication.config import from_dict
    from replication.training.runfolder import (
        FINISHED_FILES,
        check_finished,
        finished_bytes,
        record_finished,
        retrained_differs,
        run_lock,
    )
    from replication.training.train import run_training

    run_dir, scratch = Path(run_dir), Path(scratch)
    if scratch.exists() and (not scratch.is_dir() or any(scratch.iterdir())):
        what = "a file" if not scratch.is_dir() else "a folder that is not empty"
        raise ConfigError(f"scratch must be an empty or missing folder (the run is trained "
                          f"again there from its first step), got {scratch}: {what}; give "
                          f"a new folder")
    if not (run_dir / "done.json").exists():
        raise ConfigError(f"run_dir must be a finished run (with done.json): {run_dir}")
    check_finished(run_dir)
    have = load_policy_eval(run_dir)
    if have is not None:
        return have
    cfg = from_dict(TrainConfig, json.loads(finished_bytes(run_dir, "config.json")))
    spec.check(cfg)
    redo = run_training(cfg, scratch, progress=False, policy_eval=spec)
    bad = retrained_differs(run_dir, redo)
    if bad:
        from replication.agents.numerics import retrain_hint

        hint = retrain_hint()
    if bad and bad[0] != "metrics.csv":
        raise ConfigError(f"the retrained {redo / bad[0]} differs from {run_dir / bad[0]}; "
                          f"the run cannot be given a curve it did not have.{hint}")
    if bad:
        raise ConfigError(f"the retrained {redo / 'metrics.csv'} differs from "
                          f"{run_dir / 'metrics.csv'} (beyond wall_time).{hint}")
    assert EVAL_FILE in FINISHED_FILES
    with run_lock(run_dir):
        with atomic_path(run_dir / EVAL_FILE) as tmp:
            shutil.copyfile(redo / EVAL_FILE, tmp)
        record_finished(run_dir)
    check_finished(run_dir)
    return load_policy_eval(run_dir)
