"""The greedy policy's held-out learning curve during training (replication.training.policy_eval):
training is the same to the bit with and without it, the folder name does not move, the
curve is recorded in the run's manifest (issue 20)."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import pandas as pd
import pytest

from replication.config import AgentConfig, ConfigError, EnvConfig, TrainConfig, config_hash
from replication.pipeline.experiments import EVAL_SEED_OFFSET
from replication.sim.env import PlatoonEnv
from replication.training.backfill import backfill_policy_eval
from replication.training.policy_eval import (
    EVAL_COLUMNS,
    HELD_OUT_SEED_OFFSET,
    PolicyEval,
    load_policy_eval,
)
from replication.training.runfolder import check_finished, read_manifest
from replication.training.train import default_run_dir, load_metrics, run_training

AGENT = AgentConfig(hidden=(32, 32), buffer_size=5_000, batch_size=32, learning_starts=100,
                    eps_decay_steps=300, target_update=100, planning_steps=2)


def _cfg() -> TrainConfig:
    env = EnvConfig.from_kwargs(variant="paper", time_limit=100, n_warmup_states=2)
    return TrainConfig(algo="dyna", seed=3, total_steps=400, checkpoint_every=150, env=env,
                       agent=AGENT)


class _Interrupting(PlatoonEnv):
    """Raises KeyboardInterrupt at its 250th step (a Ctrl-C in the middle of a run)."""

    def __init__(self, config: EnvConfig) -> None:
        super().__init__(config)
        self.count = 0

    def step(self, action):
        self.count += 1
        if self.count == 250:
            raise KeyboardInterrupt
        return super().step(action)


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_policy_eval_settings_are_checked() -> None:
    assert HELD_OUT_SEED_OFFSET == EVAL_SEED_OFFSET  # the evaluation's held-out states
    with pytest.raises(ConfigError, match="every"):
        PolicyEval(every=0)
    with pytest.raises(ConfigError, match="episodes"):
        PolicyEval(episodes=())
    with pytest.raises(ConfigError, match=r"episodes must be in \[0, 1\]"):
        PolicyEval(episodes=(0, 5)).check(_cfg())
    with pytest.raises(ConfigError, match="sb3_dqn"):  # before anything runs
        run_training(dataclasses.replace(_cfg(), algo="sb3_dqn"), policy_eval=PolicyEval())


@pytest.mark.slow
def test_training_is_bit_identical_with_the_policy_curve(tmp_path) -> None:
    cfg = _cfg()
    plain = run_training(cfg, tmp_path / "plain", progress=False)
    spec = PolicyEval(every=100, episodes=(0, 1))
    seen = run_training(cfg, tmp_path / "seen", progress=False, policy_eval=spec)
    pd.testing.assert_frame_equal(load_metrics(plain).drop(columns="wall_time"),
                                  load_metrics(seen).drop(columns="wall_time"))
    assert _sha(plain / "policy.pt") == _sha(seen / "policy.pt")
    assert _sha(plain / "model_params.npz") == _sha(seen / "model_params.npz")
    assert default_run_dir(cfg).name.endswith(config_hash(cfg))  # the name is the config's
    curve = load_policy_eval(seen)
    assert list(curve.columns) == EVAL_COLUMNS
    assert sorted(curve["eval"].unique()) == [1, 2, 3, 4]  # every 100 steps, the final one
    assert (curve.groupby("eval").size() == 2).all()
    assert curve["step"].is_monotonic_increasing and curve["step"].max() == 400
    assert (curve["arrived"] | curve["timed_out"]).all()
    assert (curve["steps"] <= cfg.env.time_limit).all()
    assert "policy_eval.csv" in read_manifest(seen)["files"] and check_finished(seen)
    assert load_policy_eval(plain) is None and not (seen / ".policy_eval").exists()
    # the final policy's held-out episodes are those of the run's policy.pt, evaluated again
    again = run_training(cfg, tmp_path / "seen", progress=False, policy_eval=spec)
    assert again == seen and load_policy_eval(seen).equals(curve)  # finished: reused

    # interrupted and resumed: the same curve (the CPU seconds aside)
    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, tmp_path / "cut", env_fn=_Interrupting, progress=False,
                     policy_eval=spec)
    assert (tmp_path / "cut" / "checkpoint.pt").exists()
    run_training(cfg, tmp_path / "cut", progress=False, policy_eval=spec)
    pd.testing.assert_frame_equal(load_policy_eval(tmp_path / "cut").drop(columns="cpu_s"),
                                  curve.drop(columns="cpu_s"))

    # a finished run without a curve gets it by retraining, only because the retraining is it
    with pytest.raises(ConfigError, match="finished run"):
        backfill_policy_eval(tmp_path / "nowhere", spec, tmp_path / "s0")
    before = {n: _sha(plain / n) for n in ("metrics.csv", "policy.pt", "done.json")}
    got = backfill_policy_eval(plain, spec, tmp_path / "scratch")
    pd.testing.assert_frame_equal(got.drop(columns="cpu_s"), curve.drop(columns="cpu_s"))
    assert {n: _sha(plain / n) for n in before} == before  # nothing else of the run moves
    assert "policy_eval.csv" in read_manifest(plain)["files"] and check_finished(plain)
    (tmp_path / "other").mkdir()
    other = run_training(dataclasses.replace(cfg, seed=4), tmp_path / "other" / "r",
                         progress=False)
    (other / "policy.pt").write_bytes((plain / "policy.pt").read_bytes())  # not its training
    from replication.training.runfolder import record_finished
    record_finished(other)
    with pytest.raises(ConfigError, match="differs"):
        backfill_policy_eval(other, spec, tmp_path / "scratch2")
    assert load_policy_eval(other) is None


def test_the_backfill_refuses_a_scratch_folder_that_is_not_empty(tmp_path) -> None:
    """The documented precondition, enforced before anything trains (issue 33 item 7): a
    scratch folder holding anything (a leftover checkpoint would be resumed) or a file."""
    from replication.io import repo_root

    run = repo_root() / "data" / "runs" / "dqn-seed0-4037fbafe858"  # a committed run
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "checkpoint.pt").write_bytes(b"left over")
    (tmp_path / "afile").write_text("x")
    for scratch, what in (("busy", "not empty"), ("afile", "a file")):
        with pytest.raises(ConfigError, match=f"scratch must be an empty or missing folder.*"
                                              f"{what}"):
            backfill_policy_eval(run, PolicyEval(every=500), tmp_path / scratch)
    assert (tmp_path / "busy" / "checkpoint.pt").read_bytes() == b"left over"
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "done.json",
                                                     "manifest.json", "metrics.csv",
                                                     "policy.pt"]


def test_policy_curves_over_seeds_and_their_figure(monkeypatch, tmp_path) -> None:
    from replication.io import write_manifest
    from replication.pipeline import ablations
    from replication.pipeline.plots import plot_policy_curves

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "data"))
    study = ablations.Study("fake", "?", (ablations.Variant("N=0", "dyna",
                                                            {"planning_steps": 0}),),
                            base_profile="quick", budget=3000, seeds=(0, 1, 2))
    runs = ablations.study_runs(study)
    for r, shares in zip(runs, ([1, 0.5, 0], [1, 0, 0], [0.5, 0.5, 0]), strict=True):
        r.run_dir.mkdir(parents=True)
        (r.run_dir / "done.json").write_text("{}")
        rows = [{"eval": k + 1, "step": 1000 * (k + 1) + r.seed, "episode": e,
                 "steps": 100, "arrived": not (e < 2 * s), "timed_out": e < 2 * s,
                 "reward": -100.0 * (k + 1), "cpu_s": 0.1}
                for k, s in enumerate(shares) for e in range(2)]
        pd.DataFrame(rows, columns=EVAL_COLUMNS).to_csv(r.run_dir / "policy_eval.csv",
                                                        index=False)
        for name in ("config.json", "metrics.csv", "policy.pt"):  # a finished run's files
            (r.run_dir / name).write_text("")
        write_manifest(r.run_dir, ["config.json", "metrics.csv", "policy.pt", "done.json",
                                   "policy_eval.csv"])  # read through it
    c = ablations.policy_curves(study, runs)
    assert list(c.columns) == ablations.POLICY_CURVE_COLUMNS
    assert c["eval"].tolist() == [1, 2, 3] and (c["seeds"] == 3).all()
    assert c["timeout_share_mean"].tolist() == pytest.approx([2.5 / 3, 1 / 3, 0.0])
    assert c["step"].tolist() == pytest.approx([1001.0, 2001.0, 3001.0])
    assert (c["timeout_share_ci_low"] <= c["timeout_share_mean"]).all()
    assert plot_policy_curves(c, tmp_path / "fig.png").stat().st_size > 1000


@pytest.mark.slow
def test_seeds_trained_together_have_the_curves_of_seeds_trained_alone(tmp_path) -> None:
    """The batched runner (issue 23) with the policy curve, through ``run_many(batch_seeds=2,
    policy_eval=...)`` as the ten-seed studies ran it: each seed's policy_eval.csv (but the
    CPU seconds) and training equal those of the same seed trained alone."""
    from replication.training.parallel import run_many

    spec = PolicyEval(every=150, episodes=(0,))
    cfgs = [dataclasses.replace(_cfg(), seed=s) for s in (3, 4)]
    together = run_many(cfgs, n_workers=1, run_dirs=[tmp_path / "k3", tmp_path / "k4"],
                        batch_seeds=2, policy_eval=spec)
    for d in together:  # trained together, not one after the other
        done = json.loads((d / "done.json").read_text())
        assert (done["trainer"], done["batch_seeds"]) == ("batched", 2)
    alone = run_many(cfgs[:1], n_workers=1, run_dirs=[tmp_path / "alone"], policy_eval=spec)[0]
    a, b = load_policy_eval(together[0]), load_policy_eval(alone)
    assert sorted(a["eval"].unique()) == [1, 2, 3]  # every 150 steps and the final policy
    pd.testing.assert_frame_equal(a.drop(columns="cpu_s"), b.drop(columns="cpu_s"))
    pd.testing.assert_frame_equal(load_metrics(together[0]).drop(columns="wall_time"),
                                  load_metrics(alone).drop(columns="wall_time"))
    assert _sha(together[0] / "policy.pt") == _sha(alone / "policy.pt")
    assert "policy_eval.csv" in read_manifest(together[1])["files"]
    assert check_finished(together[1]) and not (together[1] / ".policy_eval").exists()
    assert not load_policy_eval(together[1]).drop(columns="cpu_s").equals(a.drop(columns="cpu_s"))
