"""The road's limit (issue 21, item 3): the plan family, its tracker, the search and the
committed results (real SUMO on the quick profile's held-out states)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from replication.config import ConfigError
from replication.io import repo_root
from replication.pipeline.experiments import evaluation_env_config
from replication.sim.env import PlatoonEnv
from replication.sim.rollout import window_rollout
from replication.studies.limit import (
    Plan,
    SearchConfig,
    full_speed_plan,
    perturb_plan,
    plan_policy,
    reference_policy,
    search_state,
    stand_plan,
    window_measures,
)

COMMITTED = repo_root() / "data" / "results" / "limit"


@pytest.fixture(scope="module")
def cfg():
    return dataclasses.replace(evaluation_env_config("quick"), platoon_control="agent")


def _run(env: PlatoonEnv, policy, steps: int = 400) -> pd.DataFrame:
    return window_rollout(env, policy, steps, 0, seed=0)


@pytest.mark.slow
def test_a_plan_replays_exactly_and_the_family_holds_its_extremes(cfg) -> None:
    """The same plan twice gives the same actions and measures; the full-speed plan commands
    what max_accel commands, step for step; standing at the entry stands until the timeout."""
    plan = Plan((200.0, 450.0, 700.0, 1000.0), (9.0, 6.0, 12.0, 15.0), ((500.0, 30.0),))
    env = PlatoonEnv(cfg)
    try:
        a, b = _run(env, plan_policy(plan, cfg)), _run(env, plan_policy(plan, cfg))
        full, maxa = _run(env, plan_policy(full_speed_plan(cfg), cfg)), _run(env, lambda o: 8)
        stand = _run(env, plan_policy(stand_plan(cfg, 200.0), cfg))
    finally:
        env.close()
    pd.testing.assert_frame_equal(a, b)
    assert window_measures(a, cfg, (400,)) == window_measures(b, cfg, (400,))
    ep = a[a["in_episode"]]
    stood = ep[(ep["x_p"] > 495.0) & (ep["x_p"] < 510.0) & (ep["v_p"] < 0.1)]
    assert len(stood) >= 25  # the stop at 500 m was held (about 30 s)
    assert np.array_equal(full["speed_cmd"].to_numpy(), maxa["speed_cmd"].to_numpy(),
                          equal_nan=True)
    assert window_measures(full, cfg, (400,)) == window_measures(maxa, cfg, (400,))
    sep = stand[stand["in_episode"]]
    assert bool(sep["truncated"].iloc[-1]) and len(sep) == cfg.time_limit
    assert sep["x_p"].max() < 230.0 and (sep["v_p"].iloc[20:] < 0.1).all()


def test_a_reference_plan_is_a_fresh_tracker_per_episode(cfg) -> None:
    p1, p2 = reference_policy("stand_entry", cfg), reference_policy("stand_entry", cfg)
    assert p1 is not p2
    with pytest.raises(ConfigError, match="reference plan must be one of"):
        reference_policy("nowhere", cfg)


@pytest.mark.parametrize("plan, match", [
    (Plan((200.0, 1000.0), (-1.0, 15.0)), r"knot_speeds must be in \[0, 15\] m/s, got -1"),
    (Plan((200.0, 1000.0), (10.0, 15.0), ((1200.0, 10.0),)),
     r"stop position must be in \[200, 1000\) m, got 1200"),
    (Plan((200.0, 1000.0), (10.0, 15.0), ((500.0, -5.0),)),
     r"stop duration must be in \[0, inf\] s, got -5"),
    (Plan((100.0, 1000.0), (10.0, 15.0)), r"knot_positions must be in \[200, 1000\] m"),
    (Plan((700.0, 500.0), (10.0, 15.0)), r"knot_positions must be strictly increasing"),
    (Plan((200.0, 1000.0), (10.0,)), r"knot_speeds must be a tuple of 2 speeds"),
])
def test_a_bad_plan_is_refused_before_anything_runs(cfg, plan, match) -> None:
    with pytest.raises(ConfigError, match=match):
        plan_policy(plan, cfg)


@pytest.mark.parametrize("search, match", [
    (SearchConfig(trials=0), r"trials \(the search budget per state\) must be in \[1, inf\]"),
    (SearchConfig(perturbations=-1), r"perturbations must be in \[0, inf\]"),
    (SearchConfig(window=300.0), r"window must be in \[400, inf\] s"),
    (SearchConfig(speed_range=(-2.0, 15.0)), r"speed_range low must be in \[0, 15\] m/s"),
    (SearchConfig(knots=(200.0, 1500.0)), r"knot_positions must be in \[200, 1000\] m"),
])
def test_bad_search_settings_are_refused_before_sumo(cfg, search, match) -> None:
    with pytest.raises(ConfigError, match=match):
        search_state(cfg, 0, search)


def test_perturbations_stay_in_the_family(cfg) -> None:
    rng = np.random.default_rng(0)
    search = SearchConfig()
    for plan in (stand_plan(cfg, 200.0), Plan((200.0, 1000.0), (0.0, 15.0), ((990.0, 5.0),))):
        for _ in range(50):
            p = perturb_plan(plan, search, cfg, rng)  # checks itself
            assert p.knot_positions == plan.knot_positions
            assert len(p.stops) == len(plan.stops)
    entry = [perturb_plan(stand_plan(cfg, 200.0), search, cfg, rng).stops[0] for _ in range(5)]
    assert all(s[1] == 400.0 for s in entry) and len({s[0] for s in entry}) == 5


@pytest.mark.slow
def test_a_tiny_search_is_seeded_and_no_worse_than_the_krauss_like_plan(cfg) -> None:
    """Seven plans on one quick state over 400 s (five seed plans and two of TPE's): the best
    is no worse than the full-speed plan, and a second search gives the same plans."""
    search = SearchConfig(trials=7, perturbations=1, window=400.0, report_windows=(),
                          idle_rate_ml_s=0.66)
    a = search_state(cfg, 0, search)
    b = search_state(cfg, 0, search)
    assert [t["plan"] for t in a["trials"]] == [t["plan"] for t in b["trials"]]
    assert a["best"] == b["best"]
    env = PlatoonEnv(cfg)
    try:
        krauss_like = window_measures(_run(env, plan_policy(full_speed_plan(cfg), cfg)), cfg,
                                      (400,))["400"]["tts_vehh"]
    finally:
        env.close()
    assert a["best"]["measures"]["400"]["tts_vehh"] <= krauss_like
    assert len(a["best"]["perturbed"]) == 1
    assert len({json.dumps(t["plan"]) for t in a["trials"]}) == 7


@pytest.mark.slow
@pytest.mark.skipif(not (COMMITTED / "config.json").is_file(), reason="no committed limit")
def test_the_committed_limit_regenerates_its_tables_and_row() -> None:
    """summary.csv is what the per-state files give; the references were measured as the
    evaluation measures them (Krauss over the first 600 s = the committed evaluation)."""
    from replication.pipeline.limit_report import read_states, row_text, summary_table

    conf, states = read_states(COMMITTED)
    assert len(states) >= 16
    fresh = summary_table(COMMITTED)
    stored = pd.read_csv(COMMITTED / "summary.csv")
    pd.testing.assert_frame_equal(fresh.reset_index(drop=True), stored, check_dtype=False,
                                  rtol=1e-12)
    ev = pd.read_csv(repo_root() / "data" / "results" / conf["profile"]
                     / "evaluation_episodes.csv")
    for doc in states:
        for ctrl in ("krauss", "no_platoon"):
            row = ev[(ev["controller"] == ctrl) & (ev["episode"] == doc["state"])].iloc[0]
            ours = doc["references"][ctrl]["600"]
            assert ours["tts_vehh"] == pytest.approx(row["tts_vehh"], rel=1e-12)
            assert ours["fuel_all_L"] == pytest.approx(row["fuel_all_L"], rel=1e-12)
    text = row_text(COMMITTED)
    assert text is not None and f"{len(states)} held-out states" in text["ours"]
    plans = pd.read_csv(COMMITTED / "plans.csv")
    assert len(plans) == 2 * len(states) and plans["describe"].notna().all()


def test_road_reward_runs_are_measured_against_the_limit_on_its_states(tmp_path) -> None:
    """Issue 21 item 4: each road-reward run's reduction of the road's time against Krauss on
    the limit's states, over seeds, beside the searched limit's gain (committed search)."""
    import pandas as pd

    from replication.pipeline.limit_report import road_reward_text

    folder = COMMITTED
    assert road_reward_text(folder, tmp_path) is None  # nothing evaluated: no sentence
    from replication.pipeline import limit_report

    st = limit_report.state_table(folder)
    k = st[(st["window"] == 600.0) & (st["controller"] == "krauss")]
    for seed, factor in ((0, 0.99), (1, 1.01)):  # 1 % less and 1 % more time than Krauss
        name = f"road_dqn_s{seed}"
        rows = [{"controller": "krauss", "episode": int(r.state), "tts_vehh": r.tts_vehh}
                for r in k.itertuples()]
        rows += [{"controller": name, "episode": int(r.state), "tts_vehh": r.tts_vehh * factor}
                 for r in k.itertuples()]
        from replication.pipeline.benchmark import BenchmarkResult, write_result

        write_result(BenchmarkResult(name=name, profile="paper", states=16,
                                     episodes=pd.DataFrame(rows),
                                     summary=pd.DataFrame({"method": [name]})),
                     tmp_path / name)  # with its manifest, as the command writes it
    text = road_reward_text(folder, tmp_path)
    assert text is not None and "on the same 16 states over 600 s" in text
    assert ("DQN +0.0 % (seeds -1.0 to +1.0; 2 seeds, 0 % of the searched limit's gain)"
            in text)


def test_one_backlog_fuel_formula_for_the_limit_and_the_evaluation() -> None:
    """The limit's corrected fuel and the evaluation's backlog fuel are one formula: 100
    vehicle-seconds at 0.5 ml/s add 0.05 L; a backlog of 2 vehicles for 50 steps of the
    scenario's dt is the same idling at the measured rate."""
    from replication.config import EnvConfig
    from replication.studies.evaluation import backlog_fuel_L, idle_rate, idling_fuel_L
    from replication.studies.limit import corrected_fuel

    assert corrected_fuel(2.0, 100.0, 0.5) == pytest.approx(2.05, abs=1e-12)
    cfg = EnvConfig.from_kwargs(variant="calibrated")
    n = np.full(50, 2)
    vs = 100 * cfg.scenario.dt
    assert backlog_fuel_L(n, cfg) == idling_fuel_L(vs, idle_rate(cfg)) > 0
    assert corrected_fuel(1.0, vs, idle_rate(cfg)) == 1.0 + backlog_fuel_L(n, cfg)


# -- scripts/run_limit_search.py behaves like the command line (issue 33 item 4) ------------

SCRIPT = repo_root() / "scripts" / "run_limit_search.py"


def _script(args: list[str], data) -> subprocess.CompletedProcess[str]:
    """The script run in a child process on the worktree's code and the data folder ``data``."""
    env = {**os.environ, "PYTHONPATH": str(repo_root()), "REPLICATION_DATA": str(data)}
    return subprocess.run([sys.executable, str(SCRIPT), *args], env=env, capture_output=True,
                          text=True, timeout=300)


def _load_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_limit_search", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(("args", "words"), [
    (["--states", "0"], "--states must be in [1, 64]"),
    (["--states", "65"], "--states must be in [1, 64]"),
    (["--trials", "0"], "trials"),
    (["--perturbations", "-1"], "perturbations"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--window", "100"], "window must be in [400, inf] s"),
    (["--window", "nan"], "--window must be a finite number"),
    (["--idle-rate", "-1"], "idle_rate_ml_s"),
    (["--seed", "-1"], "seed"),
    (["--profile", "nope"], "profile must be one of"),
    (["--states", "many"], "invalid int value"),
    (["--out", str(SCRIPT)], "is a file, not a folder"),
    (["--no-trained", "--profile", "quick"], "--states must be in [1, 8]"),
    ([], "is not finished"),  # the trained policies missing: refused before config.json
])
def test_the_limit_script_refuses_bad_input_in_one_line_writing_nothing(tmp_path, args,
                                                                        words) -> None:
    """Each bad input is one line on stderr and exit status 2 (they were tracebacks), and
    nothing is written: ``--states 0`` left a ``config.json`` behind."""
    data, out = tmp_path / "data", tmp_path / "out"
    given = ["--idle-rate", "0.6646"] if "--idle-rate" not in args else []
    if "--out" not in args:
        given += ["--out", str(out)]
    proc = _script([*given, *args], data)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], lines
    assert not out.exists()
    assert not data.exists() or not any(data.rglob("*")), sorted(data.rglob("*"))


def test_the_limit_script_takes_any_window_from_the_time_limit_on() -> None:
    """``--window 600`` (documented as allowed) was refused: the default report windows
    (600, 900 s) did not fit under it; the committed search keeps its windows (its hash)."""
    mod = _load_script()
    assert mod.report_windows(SearchConfig.window) == SearchConfig.report_windows
    assert mod.report_windows(900.0) == (600.0,)
    assert mod.report_windows(600.0) == (600.0,)
    assert mod.report_windows(400.0) == (400.0,)
    for window in ("400", "600", "900", "1200", "1500"):
        args = mod._parser().parse_args(["--window", window, "--no-trained", "--idle-rate",
                                         "0.6646"])
        search, cfg = mod._check(args)  # checked against the paper profile, nothing run
        assert search.window == float(window) and max(search.report_windows) <= search.window
    default = mod._check(mod._parser().parse_args(["--no-trained", "--idle-rate", "0"]))[0]
    assert default == SearchConfig()


@pytest.mark.slow
def test_the_limit_script_searches_a_600_s_window(tmp_path) -> None:
    """``--window 600`` end to end (real SUMO, one state, one plan): it was a traceback
    (report_windows must be in [400, 600] s, got 900.0)."""
    out = tmp_path / "out"
    proc = _script(["--profile", "quick", "--states", "1", "--trials", "1", "--perturbations",
                    "0", "--window", "600", "--idle-rate", "0.6646", "--no-trained", "--out",
                    str(out)], tmp_path / "data")
    assert proc.returncode == 0, proc.stderr
    search = json.loads((out / "config.json").read_text())["search"]
    assert search["window"] == 600.0 and search["report_windows"] == [600.0]
    assert (out / "summary.csv").is_file() and (out / "state-000.json").is_file()
