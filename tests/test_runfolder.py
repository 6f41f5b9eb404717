"""Run folders you can trust: one writer, hashes checked on resume and reuse, safe checkpoints,
a stop on divergence, permissions from the umask (toy problems, no SUMO)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from toy_envs import (
    ChainEnv,
    make_chain_env,
    make_chain_model,
    make_failing_env,
    make_interrupting_env,
)

from replication.config import AgentConfig, TrainConfig, from_dict, to_json
from replication.io import atomic_write_text
from replication.training.runfolder import (
    MANIFEST,
    ManifestMismatchError,
    RunFolderError,
    RunLockedError,
    run_lock,
)
from replication.training.train import TrainingDiverged, load_metrics, load_policy, run_training

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
AGENT = AgentConfig(hidden=(16,), lr=1e-3, buffer_size=2_000, batch_size=16,
                    eps_decay_steps=200, learning_starts=30, target_update=30, planning_steps=1)


def _cfg(algo: str = "dqn", steps: int = 400, **kw) -> TrainConfig:
    return TrainConfig(algo=algo, seed=0, total_steps=steps, checkpoint_every=100,
                       agent=dataclasses.replace(AGENT, **kw))


def _train(cfg: TrainConfig, run: Path, env_fn=make_chain_env) -> Path:
    return run_training(cfg, run, env_fn=env_fn, model_fn=make_chain_model, progress=False)


def _interrupted(cfg: TrainConfig, run: Path, k: int = 250) -> None:
    import functools

    with pytest.raises(KeyboardInterrupt):
        _train(cfg, run, env_fn=functools.partial(make_interrupting_env, k=k))
    assert (run / "checkpoint.pt").exists() and not (run / "done.json").exists()


def _flip_byte(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0x01
    path.write_bytes(bytes(data))


# --------------------------------------------------------------------------------------
# One writer per run folder
# --------------------------------------------------------------------------------------


def test_second_writer_in_the_same_process_is_refused(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    with run_lock(run):
        with pytest.raises(RunLockedError, match=f"pid {os.getpid()}"):
            _train(_cfg(), run)
    _train(_cfg(), run)  # released: the run goes ahead
    assert (run / "done.json").exists()


_HOLD = """
import sys, time
from pathlib import Path
from replication.training.runfolder import run_lock
with run_lock(Path(sys.argv[1])):
    print("locked", flush=True)
    time.sleep(120)
"""


def test_second_training_process_is_refused_and_kill9_leaves_no_stale_lock(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(run)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunLockedError, match="in use by another training process"):
            _train(_cfg(), run)
        assert not (run / "metrics.csv").exists()  # nothing written by the refused writer
    finally:
        proc.kill()  # SIGKILL: the kernel drops the lock with the process
        proc.wait()
    _train(_cfg(), run)
    m = load_metrics(run)
    assert m["episode"].is_unique and m["episode"].tolist() == list(range(len(m)))


def test_cli_reports_a_locked_folder_in_one_line(tmp_path, capsys, monkeypatch) -> None:
    from replication.__main__ import main
    from replication.training.train import default_run_dir

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    from replication.params import env_config

    cfg = TrainConfig(algo="dqn", seed=0, total_steps=5, env=env_config("calibrated"))
    run = default_run_dir(cfg)  # the folder the command below would write
    run.mkdir(parents=True)
    with run_lock(run):
        assert main(["train", "--algo", "dqn", "--steps", "5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "in use by another" in err


# --------------------------------------------------------------------------------------
# The manifest: checked on resume and on reuse
# --------------------------------------------------------------------------------------


def test_flipped_byte_in_the_checkpoint_is_refused(tmp_path) -> None:
    cfg = _cfg(steps=600)
    run = tmp_path / "run"
    _interrupted(cfg, run)
    _flip_byte(run / "checkpoint.pt")
    with pytest.raises(ManifestMismatchError, match=r"checkpoint\.pt does not match.*delete"):
        _train(cfg, run)
    assert not (run / "done.json").exists()


def test_kill_between_the_manifest_and_the_checkpoint_still_resumes(tmp_path) -> None:
    """A kill after the manifest names the new checkpoint, before the file replaced the old."""
    cfg = _cfg(steps=600)
    ref = _train(cfg, tmp_path / "ref")
    run = tmp_path / "run"
    _interrupted(cfg, run)
    manifest = json.loads((run / MANIFEST).read_text())
    manifest["checkpoint"] = ["0" * 64, *manifest["checkpoint"]]  # phase 1 of a later write
    (run / MANIFEST).write_text(json.dumps(manifest))
    _train(cfg, run)
    pd.testing.assert_frame_equal(load_metrics(ref).drop(columns="wall_time"),
                                  load_metrics(run).drop(columns="wall_time"))


@pytest.mark.parametrize("name", ["policy.pt", "metrics.csv", "config.json", "done.json"])
def test_damaged_file_of_a_finished_run_is_named(tmp_path, name) -> None:
    cfg = _cfg(steps=200)
    run = _train(cfg, tmp_path / "run")
    manifest = json.loads((run / MANIFEST).read_text())
    assert set(manifest["files"]) >= {"policy.pt", "metrics.csv", "config.json", "done.json"}
    _flip_byte(run / name, 0.9)
    with pytest.raises(ManifestMismatchError, match=rf"{name.replace('.', '[.]')} does not "
                                                    rf"match.*delete the folder"):
        run_training(cfg, run, env_fn=make_failing_env, progress=False)
    if name == "policy.pt":
        with pytest.raises(ManifestMismatchError, match="policy"):
            load_policy(run)
    (run / name).unlink()
    with pytest.raises(ManifestMismatchError, match=rf"{name.replace('.', '[.]')} is missing"):
        run_training(cfg, run, env_fn=make_failing_env, progress=False)


COMMITTED = sorted(p.parent for p in (REPO / "data" / "runs").glob("*/done.json"))


def _lose_manifest(run: Path, how: str) -> None:
    """Take away what a finished run's manifest vouches for, as a careless user might."""
    path = run / MANIFEST
    if how == "deleted":
        path.unlink()
    elif how == "emptied":
        data = json.loads(path.read_text())
        data["files"] = {}
        path.write_text(json.dumps(data))
    elif how == "files removed":
        data = json.loads(path.read_text())
        del data["files"]
        path.write_text(json.dumps(data))
    elif how == "metrics.csv unlisted":
        data = json.loads(path.read_text())
        del data["files"]["metrics.csv"]
        path.write_text(json.dumps(data))
    elif how == "empty file":
        path.write_text("")


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
@pytest.mark.parametrize("how", ["deleted", "emptied", "files removed", "metrics.csv unlisted",
                                 "empty file"])
def test_finished_run_without_a_whole_manifest_is_never_adopted(tmp_path, how) -> None:
    """No "legacy" path: an edited metrics.csv with the manifest taken away is refused, the
    error names the file and what rebuilds the run, and nothing in the folder changes."""
    src = next(p for p in COMMITTED if p.name.startswith("dqn-"))
    run = tmp_path / src.name
    shutil.copytree(src, run)
    with open(run / "metrics.csv", "a") as fh:  # an edit ...
        fh.write("999,1,0,0,0,0,0,0,1,False,0,0,0\n")
    _lose_manifest(run, how)  # ... and the manifest that would reveal it taken away
    cfg = from_dict(TrainConfig, json.loads((run / "config.json").read_text()))
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(RunFolderError, match=r"manifest\.json.*(git checkout|delete the "
                                             r"folder)"):
        run_training(cfg, run, env_fn=make_failing_env, progress=False)
    with pytest.raises(RunFolderError, match=r"manifest\.json"):
        load_policy(run)
    from replication.pipeline.ablations import run_metrics

    with pytest.raises(RunFolderError, match=r"manifest\.json"):
        run_metrics(run)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing written


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
def test_every_committed_run_verifies_against_its_manifest() -> None:
    from replication.training.runfolder import check_finished

    for run in COMMITTED:
        assert check_finished(run)


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
@pytest.mark.parametrize("run", COMMITTED, ids=lambda p: p.name)
def test_committed_policies_load_safely(run: Path) -> None:
    import numpy as np

    policy = load_policy(run, check=False)  # check=False: writes nothing into data/runs
    obs = np.zeros(34, dtype=np.float32)
    assert 0 <= policy(obs) < 9


def test_damaged_manifest_is_named(tmp_path) -> None:
    cfg = _cfg(steps=200)
    run = _train(cfg, tmp_path / "run")
    (run / MANIFEST).write_text('{"files": ')
    with pytest.raises(RunFolderError, match=r"manifest\.json is damaged.*delete the folder"):
        run_training(cfg, run, env_fn=make_failing_env, progress=False)
    (run / MANIFEST).unlink()  # deleting it does not make the run trusted
    with pytest.raises(RunFolderError, match=r"manifest\.json is missing"):
        run_training(cfg, run, env_fn=make_failing_env, progress=False)
    shutil.rmtree(run)  # as told: the run is trained again
    _train(cfg, run)
    assert json.loads((run / MANIFEST).read_text())["files"]


def test_damaged_config_json_is_named(tmp_path) -> None:
    cfg = _cfg(steps=600)
    run = tmp_path / "run"
    _interrupted(cfg, run)
    (run / "config.json").write_text("{not json")
    with pytest.raises(RunFolderError, match=r"config\.json is not valid JSON"):
        _train(cfg, run)


# --------------------------------------------------------------------------------------
# Checkpoints load without unpickling arbitrary objects
# --------------------------------------------------------------------------------------


class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_crafted_checkpoint_does_not_execute_code(tmp_path) -> None:
    cfg = _cfg(steps=600)
    run = tmp_path / "run"
    _interrupted(cfg, run)
    marker = tmp_path / "pwned"
    torch.save({"version": 2, "evil": _Payload(str(marker))}, run / "checkpoint.pt")
    # the attacker controls the folder, so the manifest agrees with the file
    from replication.training.runfolder import sha256_file

    manifest = json.loads((run / MANIFEST).read_text())
    manifest["checkpoint"] = [sha256_file(run / "checkpoint.pt")]
    (run / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(RunFolderError, match="cannot be loaded safely"):
        _train(cfg, run)
    assert not marker.exists()


def test_crafted_policy_does_not_execute_code(tmp_path) -> None:
    run = _train(_cfg(steps=200), tmp_path / "run")
    marker = tmp_path / "pwned"
    torch.save({"evil": _Payload(str(marker))}, run / "policy.pt")
    (run / MANIFEST).unlink()  # no manifest: refused before anything is loaded
    with pytest.raises(RunFolderError, match="manifest"):
        load_policy(run)
    with pytest.raises(Exception):  # noqa: B017 - torch's UnpicklingError
        load_policy(run, check=False)
    with pytest.raises(RunFolderError, match="manifest"):
        run_training(_cfg(steps=200), run, env_fn=make_failing_env, progress=False)
    assert not marker.exists()


# --------------------------------------------------------------------------------------
# Divergence stops the run
# --------------------------------------------------------------------------------------


class _HugeRewardEnv(ChainEnv):
    def step(self, action):
        obs, _, term, trunc, info = super().step(action)
        return obs, -1e39, term, trunc, info  # inf in float32: the TD loss is not finite


def _make_huge(env_cfg=None):
    return _HugeRewardEnv()


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("algo", ["dqn", "dyna"])
def test_non_finite_loss_stops_training_and_nothing_is_finished(tmp_path, algo) -> None:
    run = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match=r"diverged at step \d+ .*TD loss is inf"):
        _train(_cfg(algo, steps=400), run, env_fn=_make_huge)
    assert not (run / "done.json").exists() and not (run / "policy.pt").exists()


def test_checkpoint_with_non_finite_parameters_is_refused(tmp_path) -> None:
    from replication.training.runfolder import load_checkpoint, save_checkpoint

    cfg = _cfg(steps=600)
    run = tmp_path / "run"
    _interrupted(cfg, run)
    ckpt = load_checkpoint(run / "checkpoint.pt")
    first = next(iter(ckpt["agent"]["q_net"]))
    ckpt["agent"]["q_net"][first][0] = float("nan")
    save_checkpoint(ckpt, run / "checkpoint.pt")  # a valid file, with a NaN weight
    with pytest.raises(TrainingDiverged, match="q_net"):
        _train(cfg, run)
    assert not (run / "done.json").exists()


# --------------------------------------------------------------------------------------
# Permissions follow the umask
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_written_files_follow_the_umask(tmp_path, mask) -> None:
    old = os.umask(mask)
    try:
        path = atomic_write_text(tmp_path / "x.json", "{}")
        run = _train(_cfg(steps=200), tmp_path / "run")
    finally:
        os.umask(old)
    want = 0o666 & ~mask
    assert stat.S_IMODE(path.stat().st_mode) == want
    for name in ("config.json", "metrics.csv", "policy.pt", "done.json", MANIFEST):
        assert stat.S_IMODE((run / name).stat().st_mode) == want, name


def test_resume_is_identical_after_the_new_checkpoint_format(tmp_path) -> None:
    cfg = _cfg("dyna", steps=600)
    ref = _train(cfg, tmp_path / "ref")
    run = tmp_path / "run"
    _interrupted(cfg, run, k=350)
    t0 = time.perf_counter()
    _train(cfg, run)
    assert time.perf_counter() - t0 < 60
    pd.testing.assert_frame_equal(load_metrics(ref).drop(columns="wall_time"),
                                  load_metrics(run).drop(columns="wall_time"))
    assert (run / "done.json").exists() and not (run / "checkpoint.pt").exists()
    assert to_json(cfg) == (run / "config.json").read_text()
