"""Config validation: clear errors naming the parameter and its range, before SUMO starts."""

from __future__ import annotations

import dataclasses

import pytest

from replication.config import (
    AgentConfig,
    ConfigError,
    EnvConfig,
    ModelConfig,
    RewardConfig,
    ScenarioConfig,
    TrainConfig,
    config_hash,
    from_dict,
    scenario_variant,
    to_dict,
)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"preheat_length": -1.0}, ["preheat_length", "(0"]),
        ({"main_length": 0.0}, ["main_length"]),
        ({"inflow": -100.0}, ["inflow", "veh/h"]),
        ({"main_lanes": 0}, ["main_lanes", "[2"]),
        ({"preheat_lanes": 0}, ["preheat_lanes"]),
        ({"bottleneck_lanes": 3}, ["bottleneck_lanes", "2]"]),
        ({"dt": 2.0}, ["dt", "dx", "CFL"]),
        ({"dx": 20.0}, ["dx", "CFL"]),
        ({"speed_limit": 30.0}, ["CFL"]),
        ({"main_length": 525.0}, ["main_length", "whole number of cells"]),
        ({"hdv_sigma": 1.5}, ["hdv_sigma", "[0, 1]"]),
        ({"depart_lane": "middle"}, ["depart_lane"]),
        ({"seed": -1}, ["seed"]),
    ],
)
def test_scenario_rejects_bad_values(kwargs: dict, words: list[str]) -> None:
    with pytest.raises(ConfigError) as err:
        ScenarioConfig(**kwargs)
    for w in words:
        assert w in str(err.value)


def test_unknown_variant_and_field() -> None:
    with pytest.raises(ConfigError, match="variant must be one of"):
        scenario_variant("nope")
    with pytest.raises(ConfigError, match="unknown ScenarioConfig field"):
        scenario_variant("paper", lanes=3)
    with pytest.raises(ConfigError, match="unknown environment parameter 'colour'"):
        EnvConfig.from_kwargs(colour="red")


def test_env_config_ranges() -> None:
    with pytest.raises(ConfigError, match="a_min"):
        EnvConfig(a_min=-6)
    with pytest.raises(ConfigError, match="a_max"):
        EnvConfig(a_max=4)
    with pytest.raises(ConfigError, match="time_limit"):
        EnvConfig(time_limit=0)
    with pytest.raises(ConfigError, match="fuel_mode"):
        RewardConfig(fuel_mode="per_vehicle")
    with pytest.raises(ConfigError, match="algo"):
        TrainConfig(algo="ppo")
    with pytest.raises(ConfigError, match="eps_end"):
        AgentConfig(eps_end=2.0)
    with pytest.raises(ConfigError, match="upstream"):
        ModelConfig(upstream="ghost")


def test_paper_defaults() -> None:
    cfg = EnvConfig.from_kwargs(variant="paper")
    sc = cfg.scenario
    assert sc.road_length == 1000.0 and sc.bottleneck_position == 700.0
    assert sc.n_cells == 16 and cfg.scenario.obs_dim == 34
    assert sc.cell_lanes == [3] * 10 + [2] * 6
    assert cfg.n_actions == 9
    assert [cfg.action_to_accel(a) for a in range(9)] == list(range(-5, 4))
    assert sc.inflow == 3600.0 and sc.platoon_length == 30.0 and sc.platoon_depart == 100.0


def test_kwargs_route_to_nested_configs() -> None:
    cfg = EnvConfig.from_kwargs(variant="paper", inflow=3000.0, bonus_cell=2.0, time_limit=50)
    assert cfg.scenario.inflow == 3000.0
    assert cfg.reward.bonus_cell == 2.0
    assert cfg.time_limit == 50
    again = EnvConfig.from_kwargs(base=cfg, inflow=2000.0)
    assert again.scenario.inflow == 2000.0 and again.reward.bonus_cell == 2.0


def test_variant_with_base_is_refused() -> None:
    """A variant next to a base would be silently ignored (the base's scenario is the start)."""
    base = EnvConfig.from_kwargs(variant="paper")
    with pytest.raises(ConfigError, match="variant='calibrated' and base"):
        EnvConfig.from_kwargs(variant="calibrated", base=base, inflow=3000.0)
    assert EnvConfig.from_kwargs().scenario == EnvConfig.from_kwargs(variant="calibrated").scenario


def test_json_round_trip_and_hash() -> None:
    cfg = TrainConfig(algo="dqn", seed=3)
    back = from_dict(TrainConfig, to_dict(cfg))
    assert back == cfg
    assert config_hash(back) == config_hash(cfg)
    other = dataclasses.replace(cfg, seed=4)
    assert config_hash(other) != config_hash(cfg)


# -- boolean environment variables and one-name lists (issue 33 item 7) ---------------------

@pytest.mark.parametrize(("value", "expected"), [
    ("", False), ("0", False), ("1", True), ("true", True), ("FALSE", False),
    ("Yes", True), ("no", False), (" 1 ", True), (None, False)])
def test_boolean_variables_are_parsed_strictly(monkeypatch, value, expected) -> None:
    from replication.config import BOOLEAN_VARIABLES, env_flag
    from replication.studies.evaluation import full_traces

    assert "REPLICATION_FULL_TRACES" in BOOLEAN_VARIABLES
    if value is None:
        monkeypatch.delenv("REPLICATION_FULL_TRACES", raising=False)
    else:
        monkeypatch.setenv("REPLICATION_FULL_TRACES", value)
    assert env_flag("REPLICATION_FULL_TRACES") is expected
    assert full_traces() is expected


@pytest.mark.parametrize("value", ["maybe", "2", "on", "-1", "truee"])
def test_a_boolean_variable_of_another_value_is_refused_naming_it(monkeypatch, value) -> None:
    """``REPLICATION_FULL_TRACES=false`` turned full traces on (any value but 0 did)."""
    from replication.config import check_env_flags
    from replication.studies.evaluation import full_traces

    monkeypatch.setenv("REPLICATION_FULL_TRACES", value)
    for check in (full_traces, check_env_flags):
        with pytest.raises(ConfigError, match=r"REPLICATION_FULL_TRACES=.*not a boolean.*"
                                              r"1, true or yes.*0, false or no"):
            check()


def test_false_turns_full_traces_off(monkeypatch) -> None:
    from replication.studies.evaluation import full_traces

    monkeypatch.setenv("REPLICATION_FULL_TRACES", "false")
    assert full_traces() is False


def test_references_take_one_name_or_a_list() -> None:
    """``--set references=krauss`` is a list of one name (it was refused as "a list of one
    or more numbers"); a list is as before; a bad name is named."""
    from replication.config import EvalConfig, normalise_field
    from replication.params import parse_sets, split_evaluation

    _, ev = split_evaluation(parse_sets(["references=krauss"]))
    assert ev["references"] == ("krauss",)
    _, ev = split_evaluation(parse_sets(['references=["krauss", "random"]']))
    assert ev["references"] == ("krauss", "random")
    from replication.profiles import get_profile

    one = get_profile("quick", parse_sets(["references=krauss"]))  # as the commands build it
    assert one.evaluation.references == ("krauss",)
    assert one == get_profile("quick", parse_sets(['references=["krauss"]']))
    _, ev = split_evaluation({"trip_references": "stand_entry"})  # env_overrides alike
    assert ev["trip_references"] == ("stand_entry",)
    with pytest.raises(ConfigError, match="trip_references must be a list of one or more"):
        EvalConfig(trip_references="stand_entry")  # the Python API stays strict in its types
    with pytest.raises(ConfigError, match="references must be a list of one or more names"):
        normalise_field(EvalConfig, "references", 3)
    with pytest.raises(ConfigError, match="references"):
        split_evaluation(parse_sets(["references=nope"]))
