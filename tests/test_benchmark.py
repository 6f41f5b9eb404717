"""Evaluating any controller in one call or one command (issue 22), with real SUMO.

The quick profile on 2 held-out states: the references' windows are recorded once per
session (then reused), each controller tested adds 2 windows.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import replication
from replication.__main__ import main
from replication.config import ConfigError
from replication.pipeline.experiments import evaluation_env_config
from replication.pipeline.style import SIGN_CONVENTION, comparison_label
from replication.profiles import get_profile
from replication.studies.evaluation import (
    PolicyError,
    evaluate,
    fuel_reduction,
    reference_controllers,
    speed_hold_policy,
    trained_controllers,
)

RUN = Path(__file__).resolve().parents[1] / "data" / "runs" / "dqn-seed0-4037fbafe858"
"""A committed run of the paper profile (its policy drives on the quick profile's road)."""
IDENTITY = ["controller", "method", "algo", "seed", "run_dir"]


def _project(ctrl) -> tuple:
    """What the project's own evaluation records on the quick profile's first 2 states (the
    references and ``ctrl``, if any)."""
    p = get_profile("quick")
    cfg = evaluation_env_config(p)
    extra = [ctrl] if ctrl is not None else []
    metrics = fuel_reduction(evaluate(cfg, [*reference_controllers(p.evaluation), *extra],
                                      [0, 1], p.evaluation, workers=1))
    return metrics, cfg, p


def _csv(df) -> str:
    return df.reset_index(drop=True).to_csv(index=False)


def test_a_run_folder_and_the_same_policy_as_a_callable_equal_the_projects_rows() -> None:
    ctrl = trained_controllers({"dqn-seed0": RUN})[0]
    ours, _, _ = _project(ctrl)
    mine = ours[ours["controller"] == "dqn-seed0"]
    by_path = replication.evaluate_controller(RUN, profile="quick", states=2, workers=1)
    got = by_path.episodes
    assert _csv(got) == _csv(ours)  # the whole table, every controller, to the byte
    # the same policy as a plain callable: simulated again, the same measures to the byte
    from replication.training.train import load_policy

    res = replication.evaluate_controller(load_policy(RUN), profile="quick", states=2,
                                          name="mine", workers=1)
    row = res.episodes[res.episodes["controller"] == "mine"]
    assert list(row["method"]) == ["mine", "mine"]
    assert _csv(row.drop(columns=IDENTITY)) == _csv(mine.drop(columns=IDENTITY))
    assert set(res.summary["method"]) == {"mine", *get_profile("quick").evaluation.references}
    for col in ("fuel_reduction_of_means_pct_ci_low", "tts_vehh_reduction_pct",
                "discharged_diff", "kv_window_L_mean", "fuel_all_L_mean", "timed_out_mean"):
        assert col in res.summary


def test_a_five_line_controller_equals_the_speed_hold_reference() -> None:
    p = get_profile("quick")
    cfg = evaluation_env_config(p)
    hold = speed_hold_policy(cfg, p.evaluation.hold_speed)  # any obs -> action callable
    res = replication.evaluate_controller(hold, profile="quick", states=2, name="hold",
                                          workers=1)
    eps = res.episodes
    ref = eps[eps["controller"] == "speed_hold"].drop(columns=IDENTITY)
    mine = eps[eps["controller"] == "hold"].drop(columns=IDENTITY)
    assert _csv(mine) == _csv(ref)
    assert (eps.loc[eps["controller"] == "hold", "inflow"] == cfg.scenario.inflow).all()


def _nan(obs):
    return float("nan")


def _raises(obs):
    raise RuntimeError("sensor failure")


def _out_of_range(obs):
    return 9


def _two(obs):
    return np.array([1, 2])


@pytest.mark.parametrize(("policy", "why"), [
    (_nan, "returned nan"), (_raises, "raised RuntimeError: sensor failure"),
    (_out_of_range, r"returned action 9, not an integer in \[0, 8\]"),
    (_two, r"returned array\(\[1, 2\]\)"), (lambda obs: 2.5, "returned 2.5")])
def test_a_bad_policy_is_named_with_its_state_before_any_table(policy, why, tmp_path,
                                                               monkeypatch) -> None:
    from replication.pipeline import benchmark

    monkeypatch.setattr(benchmark, "controllers_dir", lambda p: tmp_path / "controllers")
    with pytest.raises(PolicyError, match=f"controller 'bad' on held-out state 0, step 1: "
                                          f"the policy {why}"):
        replication.evaluate_controller(policy, profile="quick", states=2, name="bad",
                                        write=True)
    assert not (tmp_path / "controllers").exists()


def test_actions_of_every_common_type_are_accepted() -> None:
    from replication.studies.evaluation import checked_policy

    for out in (3, np.int64(3), np.array([3]), np.array(3.0), 3.0, np.float32(3)):
        assert checked_policy(lambda obs, o=out: o, "c", 0, 9)(np.zeros(2)) == 3


def test_bad_arguments_are_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"states must be an integer in \[2, 10000\]"):
        replication.evaluate_controller(_nan, profile="quick", states=1)
    with pytest.raises(ConfigError, match="taken by a reference controller"):
        replication.evaluate_controller(_nan, profile="quick", states=2, name="krauss")
    with pytest.raises(ConfigError, match="profile must be one of"):
        replication.evaluate_controller(_nan, profile="huge", states=2)
    with pytest.raises(ConfigError, match="does not exist"):
        replication.evaluate_controller("no/such/run", profile="quick", states=2)
    with pytest.raises(ConfigError, match="callable obs -> action"):
        replication.evaluate_controller(42, profile="quick", states=2)


def test_the_command_prints_the_summary_and_writes_the_tables(tmp_path, monkeypatch,
                                                              capsys) -> None:
    (tmp_path / "myctrl.py").write_text(
        "def policy(obs):\n    return 8 if obs[1] < 12 else 5\n\n"
        "def bad(obs):\n    return -1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("myctrl", None)
    assert main(["evaluate", "--policy", "myctrl:policy", "--profile", "quick",
                 "--states", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "krauss" in out and "policy" in out and comparison_label("tts_vehh_reduction_pct") in out
    assert out.startswith(SIGN_CONVENTION)
    folder = Path(out.strip().splitlines()[-1].removeprefix("tables: "))
    assert folder.name == "policy" and folder.parent.name == "controllers"
    assert {f.name for f in folder.iterdir()} == {"episodes.csv", "summary.csv",
                                                  "controller.json", "manifest.json"}
    # the leaderboard: the project's summary (written here from the references) and the
    # controller evaluated on the same states
    from replication.pipeline.benchmark import LEADERBOARD_END, LEADERBOARD_START, write_leaderboard
    from replication.pipeline.experiments import artifacts
    from replication.studies.evaluation import summarise

    refs, _, p = _project(None)
    artifacts(p).write("evaluation_summary", summarise(refs, p.evaluation.confidence))
    page = tmp_path / "benchmark.md"
    page.write_text(f"# hand-written\n\n{LEADERBOARD_START}\nold\n{LEADERBOARD_END}\nend\n")
    write_leaderboard("quick", page)
    text = page.read_text()
    assert text.startswith("# hand-written") and text.endswith(f"{LEADERBOARD_END}\nend\n")
    assert "| policy (evaluated) | 2 |" in text and "| speed_hold | 2 |" in text
    assert "\nold\n" not in text and "| krauss | 2 |" in text
    from replication.pipeline.benchmark import controllers_dir
    from replication.pipeline.report import _controllers_section

    section = "\n".join(_controllers_section(p, controllers_dir(p).parent))
    assert "## Controllers on this benchmark" in section  # the profile's report lists it
    assert "| policy (evaluated) | 2 |" in section
    assert _controllers_section(p, tmp_path / "nothing") == []  # none evaluated: no section
    assert main(["evaluate", "--policy", "myctrl:bad", "--profile", "quick",
                 "--states", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller 'bad' on held-out state 0" in err[0]
    assert main(["evaluate", "--policy", "nosuchmodule:x", "--profile", "quick"]) == 2
    assert "cannot import module 'nosuchmodule'" in capsys.readouterr().err


@pytest.mark.slow
def test_sb3_ppo_trained_in_a_subprocvecenv_is_evaluated_by_the_one_call(tmp_path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "replication:" makes each worker import the package (which registers the id)
    venv = make_vec_env("replication:replication/Platoon-v0", n_envs=2, vec_env_cls=SubprocVecEnv,
                        env_kwargs={"variant": "calibrated", "render_mode": None})
    try:
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu")
        model.learn(total_timesteps=256)
    finally:
        venv.close()
    model.save(tmp_path / "ppo.zip")
    by_file = replication.evaluate_controller(tmp_path / "ppo.zip", profile="quick", states=2,
                                              workers=1)
    by_model = replication.evaluate_controller(model, profile="quick", states=2, name="ppo-obj",
                                               workers=1)
    a = by_file.episodes[by_file.episodes["controller"] == "ppo"]
    b = by_model.episodes[by_model.episodes["controller"] == "ppo-obj"]
    assert len(a) == 2 and a["fuel"].notna().all()
    assert _csv(a.drop(columns=IDENTITY)) == _csv(b.drop(columns=IDENTITY))
    assert "ppo" in set(by_file.summary["method"])


def test_the_help_lists_the_subcommand(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "evaluate" in out and "evaluate --policy" in out
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    assert "docs/benchmark.md" in capsys.readouterr().out


# -- a policy is a guest (issue 33 item 2) ------------------------------------------------

GUESTS = {
    "exits_on_import": ("import sys\nsys.exit(0)\n", "raised SystemExit"),
    "raises_on_import": ("raise RuntimeError('no licence server')\n",
                         "raised RuntimeError: no licence server"),
    "syntax_error": ("def policy(obs)\n    return 1\n", "has a syntax error"),
    "getattr_raises": ("def __getattr__(name):\n    raise OSError('lazy load failed')\n",
                       "raised OSError: lazy load failed"),
}


@pytest.mark.parametrize("module", list(GUESTS))
def test_a_module_that_misbehaves_on_import_is_one_line_naming_it(module, tmp_path,
                                                                   monkeypatch, capsys) -> None:
    source, why = GUESTS[module]
    (tmp_path / f"{module}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop(module, None)
    assert main(["evaluate", "--policy", f"{module}:policy", "--profile", "quick",
                 "--states", "2", "--workers", "1"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and f"module {module!r}" in err[0] and why in err[0], err
    assert "Traceback" not in captured.err and captured.out == ""


def _exits(obs):
    raise SystemExit(0)


def _steps_sumo(obs):
    import libsumo

    libsumo.simulationStep()
    return 4


def _closes_sumo(obs):
    import libsumo

    libsumo.close()
    return 4


def _reloads_sumo(obs):
    import libsumo

    libsumo.simulation.clearPending()
    libsumo.load(["-c", libsumo.simulation.getOption("configuration-file"), "--no-step-log",
                  "true", "--no-warnings", "true"])
    return 4


@pytest.mark.parametrize(("policy", "why"), [
    (_exits, "the policy raised SystemExit: 0"),
    (_steps_sumo, "the policy changed the evaluator's SUMO"),
    (_closes_sumo, "the policy changed the evaluator's SUMO"),
    (_reloads_sumo, "the policy changed the evaluator's SUMO")])
def test_a_policy_that_exits_or_drives_sumo_itself_is_refused(policy, why) -> None:
    with pytest.raises(PolicyError, match=f"controller 'guest' on held-out state 0, step 1: "
                                          f"{why}"):
        replication.evaluate_controller(policy, profile="quick", states=2, name="guest",
                                        workers=1)
    # the evaluator's next call starts its own simulation again and equals the project's
    res = replication.evaluate_controller(speed_hold_policy(evaluation_env_config("quick"),
                                                            get_profile("quick").evaluation
                                                            .hold_speed),
                                          profile="quick", states=2, name="hold", workers=1)
    ours = res.episodes[res.episodes["controller"] == "hold"].drop(columns=IDENTITY)
    ref = res.episodes[res.episodes["controller"] == "speed_hold"].drop(columns=IDENTITY)
    assert _csv(ours) == _csv(ref)


def test_files_that_do_not_load_and_edited_runs_are_one_line(tmp_path, capsys) -> None:
    import shutil

    (tmp_path / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    (tmp_path / "random.zip").write_bytes(np.random.default_rng(1).bytes(4096))
    for path, what in ((tmp_path / "random.pt", "a policy of this project"),
                       (tmp_path / "random.zip", "a Stable-Baselines3 model")):
        assert main(["evaluate", "--policy", str(path), "--profile", "quick",
                     "--states", "2"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"policy {path} cannot be loaded as {what}" in err[0], err
    run = tmp_path / RUN.name  # a run whose policy.pt no longer matches its manifest
    shutil.copytree(RUN, run)
    data = bytearray((run / "policy.pt").read_bytes())
    data[-100] ^= 0x01
    (run / "policy.pt").write_bytes(bytes(data))
    assert main(["evaluate", "--policy", str(run), "--profile", "quick", "--states", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "policy.pt does not match the hash" in err[0], err


def test_names_and_workers_are_checked_before_anything_runs(capsys) -> None:
    import time

    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="name must be 1-64 characters"):
        replication.evaluate_controller(_nan, profile="quick", states=2, name="")
    for workers in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="workers must be an integer >= 1"):
            replication.evaluate_controller(_nan, profile="quick", states=2, workers=workers)
    assert main(["evaluate", "--policy", "x:y", "--profile", "quick", "--name", ""]) == 2
    assert "name must be 1-64 characters" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 5.0  # nothing simulated


def test_policy_paths_take_sb3s_zip_with_or_without_its_extension(tmp_path) -> None:
    import warnings

    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from replication.pipeline.benchmark import as_controller

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # docs/benchmark.md's keyword: no render_mode warning
        venv = make_vec_env("replication:replication/Platoon-v0", n_envs=1,
                            vec_env_cls=DummyVecEnv, env_kwargs={"render_mode": None})
    try:
        PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu").save(
            tmp_path / "ppo2k")  # SB3 writes ppo2k.zip
    finally:
        venv.close()
    with_ext = as_controller(str(tmp_path / "ppo2k.zip"))
    without = as_controller(str(tmp_path / "ppo2k"))
    assert with_ext.name == without.name == "ppo2k" and with_ext.stem == without.stem
    with pytest.raises(ConfigError, match="with or without its extension"):
        as_controller(str(tmp_path / "nothing"))


def test_a_dot_for_the_colon_gets_a_hint(capsys) -> None:
    from replication.pipeline.benchmark import as_controller

    with pytest.raises(ConfigError, match=r"did you mean mypkg\.ctrl:hold_8 "):
        as_controller("mypkg.ctrl.hold_8")
    assert main(["evaluate", "--policy", "mypkg.ctrl.hold_8", "--profile", "quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did you mean mypkg.ctrl:hold_8" in err[0]


def test_the_docs_vec_env_example_asks_for_no_render_mode() -> None:
    from replication.io import repo_root

    text = (repo_root() / "docs" / "benchmark.md").read_text()
    example = text.split("vec_env_cls=SubprocVecEnv", 1)[1].split("\n", 1)[0]
    assert 'env_kwargs={"render_mode": None}' in example


def test_evaluate_refuses_the_sweeps_fields(capsys) -> None:
    with pytest.raises(ConfigError, match=r"--set sweep_inflows: the demand sweep is notebook "
                                          r"04's .* --set inflow=VALUE"):
        replication.evaluate_controller(lambda obs: 5, profile="quick", states=2,
                                        sets={"sweep_inflows": [3000.0]})
    assert main(["evaluate", "--policy", "myctrl:policy", "--profile", "quick", "--set",
                 "sweep_states=4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--set sweep_states" in err[0]


def test_an_override_that_makes_other_runs_says_so() -> None:
    from replication.pipeline.experiments import trained_runs

    with pytest.raises(FileNotFoundError, match=r"the overrides \(inflow=2950.0\) make these "
                                                r"other runs than the quick profile's"):
        trained_runs(get_profile("quick", {"inflow": 2950}))
