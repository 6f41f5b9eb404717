"""Typed inputs at every entrance: one validation path, named errors, nothing silently changed.

The entrances: config constructors and JSON (``from_dict``), ``EnvConfig.from_kwargs`` /
``gymnasium.make`` keywords, the command line (``--set``/``--agent``), profile overrides and
notebook parameters. A property-based test feeds random garbage to every config field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import replication  # noqa: F401  (registers replication/Platoon-v0)
from replication.__main__ import main
from replication.config import (
    AgentConfig,
    ConfigError,
    EnvConfig,
    EvalConfig,
    ModelConfig,
    RewardConfig,
    ScenarioConfig,
    TrainConfig,
    config_hash,
    from_dict,
    to_json,
)
from replication.params import (
    agent_config,
    check_notebook_parameters,
    env_config,
    parse_sets,
)
from replication.profiles import get_profile
from replication.training.train import default_run_dir

REPO = Path(__file__).resolve().parent.parent
COMMITTED_RUNS = sorted((REPO / "data" / "runs").glob("*/config.json"))


# --------------------------------------------------------------------------------------
# The committed runs keep their folder names
# --------------------------------------------------------------------------------------


@pytest.mark.skipif(not COMMITTED_RUNS, reason="no committed runs in data/runs")
@pytest.mark.parametrize("path", COMMITTED_RUNS, ids=lambda p: p.parent.name)
def test_committed_run_config_hash_is_its_folder_name(path: Path) -> None:
    data = json.loads(path.read_text())
    cfg = from_dict(TrainConfig, data)
    assert default_run_dir(cfg).name == path.parent.name
    assert path.parent.name.endswith("-" + config_hash(cfg))
    assert json.loads(to_json(cfg)) == data  # the canonical form is the committed one


def test_numbers_are_normalised_before_hashing() -> None:
    a = TrainConfig(env=EnvConfig.from_kwargs(inflow=3600, time_limit=400.0))
    b = TrainConfig(env=EnvConfig.from_kwargs(inflow=3600.0, time_limit=400))
    c = TrainConfig(env=EnvConfig.from_kwargs(inflow=np.float32(3600), time_limit=np.int64(400)))
    assert a == b == c and config_hash(a) == config_hash(b) == config_hash(c)
    assert type(a.env.scenario.inflow) is float and type(c.env.time_limit) is int
    assert ModelConfig(V_bounds=[1, 30]).V_bounds == (1.0, 30.0)
    assert get_profile("quick", {"inflow": 3300}).key == get_profile("quick",
                                                                     {"inflow": 3300.0}).key
    # the committed literal-variant study keeps its results folder
    assert get_profile("short", {"variant": "paper"}).key == "short-4a57b15a"


# --------------------------------------------------------------------------------------
# Named errors for wrong types, at each entrance
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("cls", "kwargs", "words"), [
    (AgentConfig, {"double_q": "False"}, ["double_q", "bool", "'False'"]),
    (AgentConfig, {"double_q": 0}, ["double_q", "bool"]),
    (AgentConfig, {"hidden": 64}, ["hidden", "list", "64"]),
    (AgentConfig, {"hidden": (64.5,)}, ["hidden[0]", "integer"]),
    (AgentConfig, {"batch_size": 3.5}, ["batch_size", "integer", "3.5"]),
    (AgentConfig, {"lr": "0.1"}, ["lr", "number", "'0.1'"]),
    (ScenarioConfig, {"inflow": True}, ["inflow", "number", "True"]),
    (ScenarioConfig, {"inflow": math.inf}, ["inflow", "finite"]),
    (ScenarioConfig, {"inflow": 10**400}, ["inflow", "finite"]),
    (ScenarioConfig, {"depart_lane": 1}, ["depart_lane", "string"]),
    (ScenarioConfig, {"variant": "../x"}, ["variant", "'paper'"]),
    (EnvConfig, {"count_platoon": "False"}, ["count_platoon", "bool"]),
    (EnvConfig, {"scenario": 3}, ["scenario", "nested config", "ScenarioConfig"]),
    (ModelConfig, {"V_bounds": 5}, ["V_bounds", "list of 2 numbers"]),
    (ModelConfig, {"R_bounds": (1.0, 2.0, 3.0)}, ["R_bounds", "list of 2"]),
    (TrainConfig, {"agent": {"lr": 0.1}}, ["agent", "nested config", "AgentConfig"]),
])
def test_wrong_types_are_named(cls, kwargs, words) -> None:
    with pytest.raises(ConfigError) as err:
        cls(**kwargs)
    for w in words:
        assert w in str(err.value)


def test_json_entrance_is_typed() -> None:
    data = json.loads(to_json(TrainConfig()))
    data["agent"]["double_q"] = "false"
    with pytest.raises(ConfigError, match="double_q must be a bool"):
        from_dict(TrainConfig, data)
    data["agent"]["double_q"] = False
    data["env"]["scenario"]["inflow"] = [3600]
    with pytest.raises(ConfigError, match="inflow must be a number"):
        from_dict(TrainConfig, data)
    with pytest.raises(ConfigError, match="JSON object"):
        from_dict(TrainConfig, [1, 2])
    data["env"]["scenario"]["inflow"] = 3600
    assert config_hash(from_dict(TrainConfig, data)) == config_hash(TrainConfig())


def test_flat_keywords_and_gymnasium_make_are_typed() -> None:
    for bad in ({"scenario": 0}, {"reward": {}}, {"count_platoon": "False"},
                {"time_limit": "300"}):
        with pytest.raises(ConfigError):
            EnvConfig.from_kwargs(**bad)
    with pytest.raises(ConfigError, match="count_platoon must be a bool"):
        gym.make("replication/Platoon-v0", variant="paper", count_platoon="False")
    with pytest.raises(ConfigError, match="config must be an EnvConfig"):
        gym.make("replication/Platoon-v0", config={"inflow": 3000})
    e = gym.make("replication/Platoon-v0", variant="paper", inflow=np.int64(3000),
                 count_platoon=np.bool_(True))
    try:
        assert e.unwrapped.config.scenario.inflow == 3000.0
        assert e.unwrapped.config.count_platoon is True
        for index in ("1", 1.0, True, 99):  # checked before SUMO starts
            with pytest.raises(ConfigError, match="warmup_index must be an integer in"):
                e.reset(options={"warmup_index": index})
    finally:
        e.close()


def test_command_line_values() -> None:
    # the reported bug: the string "False" was stored, which is true
    assert agent_config(parse_sets(["double_q=False"], "--agent")).double_q is False
    assert agent_config(parse_sets(["double_q=false"], "--agent")).double_q is False
    assert agent_config(parse_sets(["double_q=true"], "--agent")).double_q is True
    assert agent_config(parse_sets(["hidden=[64, 64]"], "--agent")).hidden == (64, 64)
    cfg = env_config("calibrated", parse_sets(["inflow=3300", "depart_lane=first",
                                               "variant=paper"]))
    assert cfg.scenario.inflow == 3300.0 and cfg.scenario.depart_lane == "first"
    assert cfg.scenario.variant == "paper" and cfg.scenario.hdv_tau == 1.0
    with pytest.raises(ConfigError, match="double_q must be a bool.*'no'"):
        agent_config(parse_sets(["double_q=no"], "--agent"))
    with pytest.raises(ConfigError, match="given twice"):
        parse_sets(["inflow=1", "inflow=2"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_sets(["inflow"])
    with pytest.raises(ConfigError, match="unknown agent parameter 'planing'"):
        get_profile("quick", None, {"planing": 3})
    with pytest.raises(ConfigError, match="agent parameter, not an environment one"):
        get_profile("quick", {"planning_steps": 3})


@pytest.mark.parametrize(("argv", "words"), [
    (["train", "--agent", "double_q=no"], ["double_q", "bool", "'no'"]),
    (["train", "--agent", "hidden=64"], ["hidden", "64"]),
    (["train", "--agent", "planing_steps=3"], ["planing_steps", "allowed"]),
    (["train", "--set", "scenario=3"], ["scenario", "nested config"]),
    (["train", "--set", "inflow=abc"], ["inflow", "number", "'abc'"]),
    (["train", "--steps", "0"], ["--steps", ">= 1", "'0'"]),
    (["train", "--algo", "ppo"], ["--algo", "'ppo'", "dqn"]),
    (["train", "--seed", "x"], ["--seed", "'x'"]),
    (["baseline", "--episodes", "-1"], ["--episodes", ">= 1"]),
    (["reproduce", "--only", "99"], ["--only", "'99'", "01_scenario.ipynb"]),
    (["reproduce", "--workers", "0"], ["--workers", ">= 1"]),
    (["reproduce", "--profile", "huge"], ["--profile", "'huge'"]),
    (["reproduce", "--set", "inflow=-5"], ["inflow", "[0, 20000]", "-5"]),
    (["scenario", "--set", "inflow=1", "--set", "inflow=2"], ["inflow", "twice"]),
    (["nope"], ["invalid choice", "'nope'"]),
])
def test_command_line_user_errors_are_one_line(argv, words, capsys) -> None:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's errors exit from inside main
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("error: ")
    for w in words:
        assert w in err


def test_help_shows_defaults(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "(default: 200000)" in out and "(default: dyna)" in out


def test_ctrl_c_prints_the_resume_command(monkeypatch, capsys) -> None:
    import replication.__main__ as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_train", interrupted)
    assert main(["train", "--algo", "dqn", "--seed", "2", "--agent", "lr=0.001"]) == 130
    err = capsys.readouterr().err
    assert "resume with: python -m replication train --algo dqn --seed 2 --agent lr=0.001" \
        in err and "Traceback" not in err


def test_relative_data_paths_are_resolved_once(monkeypatch, tmp_path) -> None:
    from replication.pipeline.reproduce import resolve_data_paths

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("REPLICATION_DATA", "mydata")
    monkeypatch.setenv("REPLICATION_FIGURES", str(tmp_path / "abs"))
    resolve_data_paths()
    import os

    assert os.environ["REPLICATION_DATA"] == str(tmp_path / "mydata")
    assert os.environ["REPLICATION_FIGURES"] == str(tmp_path / "abs")


# --------------------------------------------------------------------------------------
# Notebook parameters
# --------------------------------------------------------------------------------------

_DECLARED = ("profile", "env_overrides", "agent_overrides")


def _namespace(injected: str | None = None, **values) -> dict:
    ns = {"profile": "quick", "env_overrides": {}, "agent_overrides": {}, **values}
    ns["In"] = ["", 'profile = "quick"\nenv_overrides = {}\nagent_overrides = {}\n']
    if injected is not None:
        ns["In"].append("# Parameters\n" + injected)
    return ns


def test_notebook_parameters_are_checked() -> None:
    check_notebook_parameters(_namespace(), *_DECLARED)  # the defaults (nbval, no papermill)
    check_notebook_parameters(_namespace('profile = "paper"\n', profile="paper"), *_DECLARED)
    with pytest.raises(ConfigError, match="unknown notebook parameter.*'profil'.*profile"):
        check_notebook_parameters(_namespace('profil = "paper"\n', profil="paper"), *_DECLARED)
    with pytest.raises(ConfigError, match="env_overrides must be a dict.*'inflow=3300'"):
        check_notebook_parameters(_namespace(env_overrides="inflow=3300"), *_DECLARED)
    with pytest.raises(ConfigError, match="inflow must be a number"):
        check_notebook_parameters(_namespace(env_overrides={"inflow": "3300"}), *_DECLARED)
    with pytest.raises(ConfigError, match="n_workers must be an integer >= 1"):
        check_notebook_parameters(_namespace(n_workers=True), *_DECLARED, "n_workers")
    # a variable made by a later cell, in an interactive session, is no parameter
    check_notebook_parameters({**_namespace(), "cfg": object()}, *_DECLARED)


@pytest.mark.slow
def test_papermill_with_a_misspelt_parameter_fails_before_anything_runs(tmp_path) -> None:
    import papermill as pm

    from replication.pipeline.reproduce import notebooks_dir

    nb = notebooks_dir() / "01_scenario.ipynb"
    with pytest.raises(pm.PapermillExecutionError) as err:
        pm.execute_notebook(str(nb), str(tmp_path / "out.ipynb"), parameters={"profil": "paper"},
                            kernel_name="python3", cwd=str(nb.parent), progress_bar=False)
    assert err.value.ename == "ConfigError" and "'profil'" in err.value.evalue
    assert err.value.exec_count is not None and err.value.exec_count <= 3  # the first cells


# --------------------------------------------------------------------------------------
# Property: random garbage in every field gives a named error or a valid, unchanged config
# --------------------------------------------------------------------------------------

_CLASSES = (ScenarioConfig, RewardConfig, EnvConfig, ModelConfig, AgentConfig, TrainConfig,
            EvalConfig)
_CHOICES = ("paper", "calibrated", "free", "first", "best", "poisson", "uniform", "platoon",
            "vehicles", "network_mean", "zero", "speed_limit", "krauss", "agent", "huber",
            "mse", "dqn", "dyna", "inflow", "zero_gradient", "all", "nonempty", "",
            "no_platoon", "max_accel", "speed_hold", "random")

_garbage = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=0.0, max_value=100.0),
    st.sampled_from(_CHOICES),
    st.text(max_size=8),
    st.lists(st.one_of(st.integers(-3, 300), st.floats(0.5, 50.0), st.text(max_size=2)),
             max_size=3),
    st.tuples(st.floats(0.0, 70.0), st.floats(0.0, 70.0)),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.builds(np.float32, st.floats(width=32, allow_nan=True)),
    st.builds(np.float64, st.floats(0.0, 1.0)),
    st.builds(np.int64, st.integers(-(2**40), 2**40)),
    st.builds(np.bool_, st.booleans()),
    st.sampled_from([ScenarioConfig(), RewardConfig(), EnvConfig(), AgentConfig(),
                     ModelConfig()]),
)


_EVERY_FIELD = [(cls, f.name) for cls in _CLASSES for f in dataclasses.fields(cls)]


def _unchanged(got, value) -> bool:
    if isinstance(got, bool):
        return type(value) in (bool, np.bool_) and got == bool(value)
    if isinstance(got, tuple):
        return isinstance(value, (list, tuple)) and len(got) == len(value) and all(
            _unchanged(g, v) for g, v in zip(got, value, strict=True))
    if dataclasses.is_dataclass(got):
        return got is value
    return type(value) not in (bool, np.bool_) and got == value


@pytest.mark.parametrize(("cls", "name"), _EVERY_FIELD,
                         ids=[f"{c.__name__}.{n}" for c, n in _EVERY_FIELD])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=_garbage)
def test_garbage_in_any_field_is_named_or_kept(cls, name, value) -> None:
    try:
        cfg = cls(**{name: value})
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    got = getattr(cfg, name)
    assert _unchanged(got, value), f"{cls.__name__}.{name}: {value!r} became {got!r}"
    back = from_dict(cls, json.loads(to_json(cfg)))
    assert back == cfg and config_hash(back) == config_hash(cfg)


_ENV_FIELDS = sorted({f.name for c in (EnvConfig, ScenarioConfig, RewardConfig)
                      for f in dataclasses.fields(c)})


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(_ENV_FIELDS + [f.name for f in dataclasses.fields(AgentConfig)]),
       text=st.one_of(st.text(max_size=12), st.sampled_from(
           ["True", "False", "None", "true", "1e400", "NaN", "-Infinity", "[1, 2]", "[]",
            "{}", '"free"', "3600", "3600.0", "0", "-1", "2.5", "[64, 64]"])))
def test_garbage_on_the_command_line_is_named_or_valid(name, text) -> None:
    agent = name in {f.name for f in dataclasses.fields(AgentConfig)} and name not in \
        _ENV_FIELDS
    try:
        overrides = parse_sets([f"{name}={text}"], "--agent" if agent else "--set")
        cfg = agent_config(overrides) if agent else env_config("calibrated", overrides)
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert isinstance(cfg, AgentConfig if agent else EnvConfig)
