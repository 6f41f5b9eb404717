"""Ablation studies (replication.pipeline.ablations): definitions, keyed and reused runs, a
tiny real study."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError, config_hash
from replication.pipeline import ablations
from replication.pipeline.ablations import Study, Variant
from replication.training.train import METRIC_COLUMNS, default_run_dir


def test_registry_validates_and_shares_runs_between_studies() -> None:
    for name in ablations.STUDIES:
        runs = ablations.study_runs(name)
        study = ablations.get_study(name)
        assert len(runs) == sum(len(ablations.variant_seeds(study, v)) for v in study.variants)
        for r in runs:
            assert (r.cfg is None) == bool(r.skipped)
            if r.cfg is not None:
                assert r.cfg.total_steps == study.budget
                assert r.run_dir == default_run_dir(r.cfg)
                assert r.run_dir.name.endswith(config_hash(r.cfg))
    n = {r.cfg.agent.planning_steps for r in ablations.study_runs("planning_steps")}
    assert n == {0, 1, 2, 5, 10, 20}
    # the same run (Dyna-Q N = 5, default reward, seed 0) in three studies: one folder
    dirs = {ablations.study_runs(s, only=[v])[0].run_dir
            for s, v in (("planning_steps", "N=5"), ("planning_model", "kalman"),
                         ("reward_density", "dyna default"))}
    assert len(dirs) == 1
    # a default value given explicitly is the same run as the default
    assert (ablations.study_runs("fuel_mode", only=["dqn network_mean"])[0].run_dir
            == ablations.study_runs("reward_density", only=["dqn default"])[0].run_dir)
    sparse = ablations.study_runs("reward_density", only=["dqn no_cell_bonus"])[0].cfg
    assert sparse.env.reward.bonus_cell == 0.0 and sparse.algo == "dqn"
    # another budget or seed is another run
    other = ablations.study_runs(ablations.get_study("planning_steps", seeds=[4], steps=1000),
                               only=["N=5"])
    assert [r.seed for r in other] == [4] and other[0].run_dir not in dirs


def test_a_run_shared_between_studies_has_the_same_seeds_in_each() -> None:
    """A variant's own seeds (issue 20's ten) hold wherever its runs appear, so that no
    study's verdict reads three seeds of a run that another reads over ten."""
    arms: dict[str, dict[tuple[str, str], set[int]]] = {}
    fresh: dict[str, set[int]] = {}
    for name, study in ablations.STUDIES.items():
        for r in ablations.study_runs(name):
            if r.cfg is not None:
                key = config_hash(dataclasses.replace(r.cfg, seed=0))
                if study.confirmatory:  # a pre-registered test's fresh seeds (issue 36)
                    fresh.setdefault(key, set()).add(r.seed)
                    continue
                arms.setdefault(key, {}).setdefault((name, r.variant), set()).add(r.seed)
    for key, where in arms.items():
        assert len({frozenset(s) for s in where.values()}) == 1, (key, where)
    assert any(len(w) > 1 for w in arms.values())  # the check has something to check
    # the confirmatory seeds are the same runs' configs, and none of the exploratory seeds
    assert fresh and all(key in arms for key in fresh)
    for key, seeds in fresh.items():
        assert not seeds & set().union(*arms[key].values()), key


def test_variant_seeds_override_the_study_unless_seeds_are_asked_for() -> None:
    study = ablations.Study(name="s", question="q", variants=(
        ablations.Variant("a", "dqn"), ablations.Variant("b", "dqn", seeds=(0, 1, 2, 3))))
    assert ablations.variant_seeds(study, study.variant("a")) == (0, 1, 2)
    assert ablations.variant_seeds(study, study.variant("b")) == (0, 1, 2, 3)
    assert ablations.seeds_text(study) == "0, 1, 2; 0-3: b"
    asked = ablations.get_study(study, seeds=[5])
    assert ablations.variant_seeds(asked, asked.variant("b")) == (5,)
    with pytest.raises(ConfigError, match="variant 'c': seeds must be distinct"):
        ablations.Variant("c", seeds=(1, 1))


def test_unknown_fields_and_values_fail_before_anything_runs(monkeypatch) -> None:
    def boom(*a, **k):  # pragma: no cover - must not be reached
        raise AssertionError("run_many called")

    monkeypatch.setattr("replication.training.parallel.run_many", boom)
    bad_agent = Study("t", "?", (Variant("ok", "dqn"), Variant("bad", "dyna", {"bogus": 1})))
    with pytest.raises(ConfigError, match=r"variant 'bad'.*'bogus'"):
        ablations.study_runs(bad_agent, only=["ok"])  # the whole study is validated
    with pytest.raises(ConfigError, match="bogus"):
        ablations.run_study(bad_agent)
    bad_env = Study("t", "?", (Variant("e", "dqn", env={"no_such_field": 1}),))
    with pytest.raises(ConfigError, match="no_such_field"):
        ablations.study_runs(bad_env)
    bad_value = Study("t", "?", (Variant("v", "dyna", {"planning_steps": -1}),))
    with pytest.raises(ConfigError, match="planning_steps"):
        ablations.study_runs(bad_value)
    with pytest.raises(ConfigError, match="algo"):
        Variant("x", "ppo")
    with pytest.raises(ConfigError, match="unique"):
        Study("t", "?", (Variant("a"), Variant("a")))
    with pytest.raises(ConfigError, match="no variant"):
        ablations.study_runs("planning_steps", only=["N=3"])
    with pytest.raises(ConfigError, match="study must be one of"):
        ablations.get_study("nope")


def test_pending_fields_skip_or_drop(monkeypatch) -> None:
    monkeypatch.setattr(ablations, "PENDING_FIELDS",
                        {**ablations.PENDING_FIELDS, "future_field": "current"})
    study = Study("t", "?", (Variant("now", "dyna", {"future_field": "current"}),
                             Variant("later", "dyna", {"future_field": "other"})), seeds=(0,))
    runs = {r.variant: r for r in ablations.study_runs(study)}
    assert runs["now"].cfg is not None and not runs["now"].skipped
    assert runs["later"].cfg is None and "future_field" in runs["later"].skipped
    assert "SKIP" in ablations.describe_runs(study)
    # the real pending field: AgentConfig may or may not have it yet; both work
    pm = ablations.study_runs("planning_model")
    kalman = [r for r in pm if r.variant == "kalman"]
    assert all(r.cfg is not None for r in kalman)


def _fake_run(cfg, rewards, timed_out, wall=12.0) -> None:
    """A finished run folder of ``cfg`` with the given episodes (no training)."""
    from replication.config import to_json

    d = default_run_dir(cfg)
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text(to_json(cfg))
    steps = np.cumsum(np.full(len(rewards), 100))
    m = pd.DataFrame({c: 0.0 for c in METRIC_COLUMNS}, index=range(len(rewards)))
    m["episode"], m["step"], m["reward"] = range(len(rewards)), steps, rewards
    m["timed_out"], m["length"], m["wall_time"] = timed_out, 100, np.linspace(1, wall, len(m))
    m.to_csv(d / "metrics.csv", index=False)
    (d / "done.json").write_text(json.dumps({"steps": int(steps[-1]), "episodes": len(m),
                                             "wall_time": wall}))
    (d / "policy.pt").write_bytes(b"not read by the summary")
    from replication.io import write_manifest  # a finished run is read through its manifest

    write_manifest(d, ["config.json", "metrics.csv", "policy.pt", "done.json"])


def test_finished_runs_are_reused_and_summarised(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "data"))
    study = Study("fake", "?", (Variant("N=0", "dyna", {"planning_steps": 0}),
                                Variant("N=2", "dyna", {"planning_steps": 2})),
                  base_profile="quick", budget=3000, seeds=(0, 1), x="planning_steps",
                  early_steps=1000)
    runs = ablations.study_runs(study)
    for i, r in enumerate(runs):
        bad = 5 + i  # episodes 0 .. bad-1 time out
        rewards = [-3500.0] * bad + [-100.0 - i] * (30 - bad)
        _fake_run(r.cfg, rewards, [True] * bad + [False] * (30 - bad))
    assert all(r.done for r in ablations.study_runs(study))
    assert "4 of 4 runnable runs finished" in ablations.describe_runs(study)

    def boom(*a, **k):
        raise AssertionError("a finished run was recomputed")

    monkeypatch.setattr("replication.training.parallel.run_many", boom)
    summary = ablations.run_study(study)
    out = ablations.study_dir(study)
    for f in ("study.json", "runs.csv", "summary.csv", "curves.csv", "trend.csv",
              "fig_fake.png"):
        assert (out / f).exists(), f
    per_run = pd.read_csv(out / "runs.csv")
    assert list(per_run.columns) == ablations.RUN_COLUMNS and len(per_run) == 4
    first = per_run.iloc[0]
    assert first["last_timeout_step"] == 500.0 and first["timeouts"] == 5
    assert first["early_reward"] == pytest.approx((5 * -3500 + 5 * -100) / 10)
    assert first["wall_time_s"] == 12.0
    assert summary["variant"].tolist() == ["N=0", "N=2"]
    assert summary["planning_steps"].tolist() == [0, 2]
    row = summary.set_index("variant").loc["N=2"]
    assert row["last_timeout_step_mean"] == pytest.approx((700 + 800) / 2)
    assert row["last_timeout_step_ci_low"] >= 700 and row["last_timeout_step_ci_high"] <= 800
    assert row["seeds_done"] == 2 and row["last_timeout_step_n"] == 2
    assert per_run["timeout_line_marks"].all() and summary["timeout_line_marks"].all()
    info = json.loads((out / "study.json").read_text())
    assert [r["done"] for r in info["runs"]] == [True] * 4
    assert all(r["run_dir"].startswith("runs/") for r in info["runs"])
    # training one variant still summarises the whole study
    only = ablations.run_study(study, only=["N=2"])
    assert only["variant"].tolist() == ["N=0", "N=2"]

    # a fresh clone regenerates the committed tables from the runs, value for value
    status = ablations.regenerate_studies(tmp_path / "again", evaluate=False, names=[study])
    assert status[["study", "runs", "done", "same_as_committed"]].values.tolist() == [
        ["fake", 4, 4, True]]
    stale = pd.read_csv(out / "summary.csv")
    stale.loc[0, "last_timeout_step_mean"] += 1.0
    stale.to_csv(out / "summary.csv", index=False)
    status = ablations.regenerate_studies(tmp_path / "again", evaluate=False, names=[study])
    assert status["same_as_committed"].tolist() == [False]


def test_bootstrap_ci() -> None:
    assert all(math.isnan(v) for v in ablations.bootstrap_ci([]))
    assert ablations.bootstrap_ci([3.0, float("nan")]) == (3.0, 3.0, 3.0)
    mean, lo, hi = ablations.bootstrap_ci([1.0, 2.0, 3.0])
    assert mean == 2.0 and 1.0 <= lo < mean < hi <= 3.0
    assert ablations.bootstrap_ci([1.0, 2.0, 3.0]) == (mean, lo, hi)  # seeded


def test_standing_share() -> None:
    steps = pd.DataFrame({"step": [0, 1, 2, 3, 4], "x_p": [690.0, 699.0, 705.0, 710.0, 720.0],
                          "v_p": [0.0, 0.0, 0.2, 3.0, 0.1]})
    assert ablations.standing_share(steps) == 0.5  # steps 2 and 4 of 1-4; row 0 is no step
    assert ablations.standing_share(steps, x_from=0.0) == 0.75
    assert math.isnan(ablations.standing_share(steps.iloc[:1]))


def test_cost_estimate_and_cli_dry_run(capsys) -> None:
    from replication.__main__ import main

    cfgs = {r.variant: r.cfg for r in ablations.study_runs("planning_steps")}
    assert ablations.estimate_cost_s(cfgs["N=20"]) > ablations.estimate_cost_s(cfgs["N=0"])
    assert main(["study", "planning_steps", "--dry-run", "--seeds", "0", "--steps", "500",
                 "--only", "N=1"]) == 0
    out = capsys.readouterr().out
    assert "N=1" in out and "N=5" not in out and "budget 500" in out and "todo" in out
    assert main(["study", "nope", "--dry-run"]) == 2


@pytest.mark.slow
def test_tiny_real_study_runs_end_to_end_and_reruns_nothing(monkeypatch) -> None:
    short = {"time_limit": 100}  # episodes end within the budget
    study = Study("tiny", "two variants, one seed, 300 real steps on SUMO",
                  (Variant("dqn", "dqn", {"learning_starts": 100}, short),
                   Variant("N=1", "dyna", {"planning_steps": 1, "learning_starts": 100},
                           short)),
                  base_profile="quick", budget=300, seeds=(0,), checkpoint_every=1000,
                  x="planning_steps")
    summary = ablations.run_study(study)
    assert summary["seeds_done"].tolist() == [1, 1]
    runs = ablations.study_runs(study)
    assert all(r.done for r in runs)
    done = {r.run_dir: (r.run_dir / "done.json").read_text() for r in runs}
    per_run = pd.read_csv(ablations.study_dir(study) / "runs.csv")
    assert per_run["steps"].tolist() == [300, 300]
    assert (per_run["episodes"] >= 2).all()
    assert (ablations.study_dir(study) / "fig_tiny.png").exists()

    def boom(*a, **k):
        raise AssertionError("a finished run was recomputed")

    monkeypatch.setattr("replication.training.parallel.run_many", boom)
    again = ablations.run_study(study)
    pd.testing.assert_frame_equal(summary, again)
    assert {r.run_dir: (r.run_dir / "done.json").read_text() for r in runs} == done

    standing = ablations.evaluate_study(study, episodes=[0])
    assert standing["variant"].tolist() == ["dqn", "N=1"]
    ev = pd.read_csv(ablations.study_dir(study) / "evaluation.csv")
    assert list(ev.columns) == ablations.EVAL_COLUMNS and len(ev) == 2
    assert ev["standing_share"].between(0, 1).all() and (ev["steps"] <= 100).all()


def test_rank_trend() -> None:
    per = pd.DataFrame({"N": [0, 0, 0, 1, 1, 1, 5, 5, 5, 10, 10, 10],
                        "m": [3.7, 3.2, 4.0, 3.0, 3.1, 2.9, 2.6, 2.3, 3.1, 2.0, 2.2, 1.9]})
    row = ablations.rank_trend(per, "N", "m")
    assert list(row) == ablations.TREND_COLUMNS
    assert row["rho"] == pytest.approx(-0.91925471974)  # scipy.stats.spearmanr
    assert row["ci_low"] <= row["rho"] <= row["ci_high"] < 0
    assert (row["runs"], row["levels"]) == (12, 4)
    flat = ablations.rank_trend(per.assign(m=1.0), "N", "m")
    assert math.isnan(flat["rho"])  # no trend is defined on a constant metric
    two = ablations.rank_trend(per[per["N"] < 5], "N", "m")
    assert two["levels"] == 2 and math.isnan(two["rho"]) and math.isnan(two["ci_low"])


def test_regenerating_counts_the_runs_of_the_folder_it_reads(tmp_path, monkeypatch) -> None:
    """Under another REPLICATION_DATA the committed runs are read from ``source``, and counted
    there too (notebook 05 showed "0 of 96 done" beside "same as committed", issue 18)."""
    from replication.io import repo_root

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "elsewhere"))
    status = ablations.regenerate_studies(tmp_path / "out", evaluate=False,
                                          source=repo_root() / "data", names=["planning_steps"])
    row = status.iloc[0]
    runs = len(ablations.study_runs("planning_steps"))  # 6 variants, two of them over 10 seeds
    assert runs > 18 and row["runs"] == runs and row["done"] == runs and row["same_as_committed"]
