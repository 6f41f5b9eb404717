"""One SUMO simulation per process, enforced; caches that repair themselves; SUMO's messages.

Real SUMO through libsumo throughout.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import replication  # noqa: F401  (registers replication/Platoon-v0)
from replication.config import scenario_variant
from replication.sim.caches import warmup_sidecar
from replication.sim.env import PlatoonEnv
from replication.sim.scenario import build_scenario
from replication.sim.simslot import SimulationInUseError
from replication.sim.sumo_sim import Simulation, SumoError

KW = {"variant": "paper", "time_limit": 20, "n_warmup_states": 2}


def _steps(env, seed: int, n: int = 5) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n):
        out.append(env.step(5)[0])
    return np.array(out)


def test_second_open_env_is_refused_and_a_closed_one_does_not_block() -> None:
    a, b = PlatoonEnv(**KW), PlatoonEnv(**KW)
    try:
        first = list(_steps(a, 0, n=3))
        with pytest.raises(SimulationInUseError, match="vectorization_mode='async'"):
            b.reset(seed=0)
        ref = np.array(first + [a.step(5)[0] for _ in range(2)])  # a went on undisturbed
        a.close()
        np.testing.assert_array_equal(_steps(b, 0), ref)  # b now owns SUMO: the same episode
    finally:
        a.close()
        b.close()
    # sequential envs, each closed (as the evaluation does), and a dropped one
    for _ in range(2):
        e = PlatoonEnv(**KW)
        np.testing.assert_array_equal(_steps(e, 0), ref)
        e.close()
    e = PlatoonEnv(**KW)
    e.reset(seed=0)
    del e  # garbage-collected without close: nobody can step it, so it blocks nothing
    e = PlatoonEnv(**KW)
    np.testing.assert_array_equal(_steps(e, 0), ref)
    # a bare Simulation cannot start under an open environment either
    sim = Simulation(e.files, e.config.scenario)
    with pytest.raises(SimulationInUseError, match="held by a PlatoonEnv"):
        sim.start(seed=0)
    e.close()


def test_sync_vector_env_is_refused_with_how_to_run_several() -> None:
    venv = gym.make_vec("replication/Platoon-v0", num_envs=2, vectorization_mode="sync", **KW)
    try:
        with pytest.raises(SimulationInUseError,
                           match="in its own freshly started process: Stable-Baselines3's "
                                 "SubprocVecEnv.*context': 'spawn'.*AsyncVectorEnv"):
            venv.reset(seed=0)
    finally:
        venv.close()


@pytest.mark.slow
def test_async_vector_env_runs_one_sumo_per_process_with_an_env_open_here() -> None:
    single = PlatoonEnv(**KW)
    try:
        refs = [_steps(single, s) for s in (0, 1)]
        # the parent's environment stays open (reset, not closed): the spawned workers
        # start fresh, so it blocks none of them (what the error message recommends)
        venv = gym.make_vec("replication/Platoon-v0", num_envs=2, vectorization_mode="async",
                            vector_kwargs={"context": "spawn"}, **KW)
        try:
            obs, _ = venv.reset(seed=0)  # sub-environments get seeds 0 and 1
            out = [obs]
            for _ in range(5):
                out.append(venv.step(np.array([5, 5]))[0])
        finally:
            venv.close()
        after = single.step(5)[0]  # the parent's SUMO went on undisturbed
    finally:
        single.close()
    got = np.array(out)  # (steps, env, obs)
    for i in (0, 1):
        np.testing.assert_array_equal(got[:, i], refs[i])
    assert after.shape == refs[1][0].shape


@pytest.mark.filterwarnings("ignore::UserWarning")  # gymnasium reports the worker's error
def test_forked_workers_of_a_process_holding_an_env_are_told_to_spawn() -> None:
    single = PlatoonEnv(**KW)
    try:
        single.reset(seed=0)
        venv = gym.make_vec("replication/Platoon-v0", num_envs=1, vectorization_mode="async",
                            vector_kwargs={"context": "fork"}, **KW)
        try:
            with pytest.raises(SimulationInUseError, match="this process was forked from one "
                                                           "that holds it.*'spawn'"):
                venv.reset(seed=0)
        finally:
            venv.close(terminate=True)
    finally:
        single.close()


def test_damaged_scenario_cache_is_rebuilt() -> None:
    def body(path):  # netconvert's header comment holds the time it ran
        return path.read_bytes().split(b"-->", 1)[1]

    sc = scenario_variant("paper")
    files = build_scenario(sc, 20)
    net = body(files.net)
    files.net.write_bytes(files.net.read_bytes()[:2000])  # truncated
    assert body(build_scenario(sc, 20).net) == net
    files.routes.unlink()  # missing
    assert build_scenario(sc, 20).routes.exists()
    (files.folder / "hashes.json").unlink()  # no record: rebuilt, never adopted
    files.routes.write_text(files.routes.read_text().replace('vehsPerHour="', 'vehsPerHour="1'))
    routes = files.routes.read_bytes()
    assert body(build_scenario(sc, 20).net) == net
    assert (files.folder / "hashes.json").exists() and files.routes.read_bytes() != routes
    files.sumocfg.write_text(files.sumocfg.read_text() + "<")  # damaged, no hash to tell
    (files.folder / "hashes.json").unlink()
    build_scenario(sc, 20)
    sim = Simulation(files, sc)
    sim.start(seed=0)
    sim.step()
    sim.close()


def test_damaged_warmup_state_is_simulated_again() -> None:
    e = PlatoonEnv(**KW)
    try:
        ref = _steps(e, 0)
        index = e.reset(seed=0)[1]["warmup_index"]
        path = e.warmup_state(index)
        e.close()
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
        e = PlatoonEnv(**KW)
        np.testing.assert_array_equal(_steps(e, 0), ref)
        e.close()
        warmup_sidecar(path).unlink()  # without its hash: simulated again, never adopted
        path.write_bytes(bytes(data[: len(data) // 3]))
        e = PlatoonEnv(**KW)
        np.testing.assert_array_equal(_steps(e, 0), ref)
        assert warmup_sidecar(path).exists()
    finally:
        e.close()


def test_sumo_start_failure_carries_sumos_message(tmp_path) -> None:
    import shutil

    sc = scenario_variant("paper")
    files = build_scenario(sc, 20, root=tmp_path)
    folder = tmp_path / "copy"
    shutil.copytree(files.folder, folder)
    (folder / "road.net.xml").write_text("<net")
    broken = type(files)(folder=folder, sumocfg=folder / "road.sumocfg",
                         net=folder / "road.net.xml", routes=folder / "road.rou.xml",
                         config_json=folder / "scenario.json")
    sim = Simulation(broken, sc)
    with pytest.raises(SumoError, match=r"unexpected end of input.*road\.net\.xml"):
        sim.start(seed=0)
    assert not sim.running
    ok = Simulation(files, sc)  # the failed start left nothing behind
    ok.start(seed=0)
    ok.step()
    ok.close()
