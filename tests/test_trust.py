"""Every reused file is read through one verified path (issue 19).

One test per class of the issue: finished runs and the studies built from them, scenario
folders and warm-up states (real SUMO), the paper's numbers, the documented inputs, the
machine's errors, the last silent inputs; and a property test that feeds random bytes into
each reused artifact and asserts a rebuild or a named error, never a traceback and never an
adopted change.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from replication.__main__ import main, probe_ray_address
from replication.config import ConfigError, EnvConfig
from replication.io import (
    ArtifactError,
    StorageError,
    atomic_write_text,
    read_paper_numbers,
)
from replication.training.runfolder import (
    MANIFEST,
    ManifestMismatchError,
    RunFolderError,
    check_finished,
    run_lock,
)

REPO = Path(__file__).resolve().parent.parent
COMMITTED = sorted(p.parent for p in (REPO / "data" / "runs").glob("*/done.json"))
STUDY = "peer_dqn"  # the smallest study: 2 variants x 3 seeds, all committed


def _status(argv: list[str]) -> int:
    """``main``'s exit status (argparse's errors exit through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:"), err
    assert "Traceback" not in err
    return err


# --------------------------------------------------------------------------------------
# Studies from verified runs only
# --------------------------------------------------------------------------------------


@pytest.fixture
def study_data(tmp_path, monkeypatch) -> Path:
    """A data folder holding the committed runs of :data:`STUDY` and every study's tables
    (the verdicts' Holm family spans the studies, so the others' tables are read too)."""
    from replication.pipeline import ablations

    data = tmp_path / "data"
    monkeypatch.setenv("REPLICATION_DATA", str(data))
    for r in ablations.study_runs(STUDY):
        shutil.copytree(REPO / "data" / "runs" / r.run_dir.name, r.run_dir)
    shutil.copytree(REPO / "data" / "results" / "studies", data / "results" / "studies")
    return data


def _edit_metrics(run: Path) -> None:
    text = (run / "metrics.csv").read_text().splitlines()
    cols = text[1].split(",")
    cols[2] = str(float(cols[2]) * 2)  # the first episode's reward, doubled
    (run / "metrics.csv").write_text("\n".join([text[0], ",".join(cols), *text[2:]]) + "\n")


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
def test_study_refuses_an_edited_run_and_adopts_nothing(study_data, tmp_path, capsys) -> None:
    from replication.pipeline import ablations

    run = ablations.study_runs(STUDY)[0].run_dir
    tables = {p.name: p.read_bytes() for p in ablations.study_dir(STUDY).iterdir()}
    _edit_metrics(run)
    assert main(["study", STUDY]) == 2
    err = _one_line_error(capsys)
    assert f"{run / 'metrics.csv'} does not match" in err and "git checkout" in err
    assert {p.name: p.read_bytes() for p in ablations.study_dir(STUDY).iterdir()} == tables
    with pytest.raises(ManifestMismatchError, match="metrics.csv does not match"):
        ablations.regenerate_studies(tmp_path / "out", evaluate=False, names=[STUDY],
                                     source=study_data)
    (run / MANIFEST).unlink()  # taking the manifest away does not make the edit trusted
    with pytest.raises(ManifestMismatchError, match="manifest.json is missing"):
        ablations.summarise_study(STUDY, out_dir=tmp_path / "out2")


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
def test_a_stale_committed_table_names_the_run_and_no_adopting_command(study_data,
                                                                       tmp_path) -> None:
    import pandas as pd

    from replication.pipeline import ablations

    status = ablations.regenerate_studies(tmp_path / "out", evaluate=False, names=[STUDY],
                                          source=study_data)
    assert ablations.stale_message(status) == ""  # the committed tables are their runs'
    committed = ablations.study_dir(STUDY) / "runs.csv"
    table = pd.read_csv(committed)
    name = table.loc[1, "run"]
    table.loc[1, "final_reward"] += 1.0
    table.to_csv(committed, index=False)
    status = ablations.regenerate_studies(tmp_path / "out", evaluate=False, names=[STUDY],
                                          source=study_data)
    msg = ablations.stale_message(status)
    assert f"run {name}" in msg and "git checkout" in msg
    assert "replication study" not in msg  # the command that would write an edit in


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
def test_study_user_errors_are_one_line(study_data, capsys) -> None:
    from replication.pipeline import ablations

    for argv in (["study", STUDY, "--workers", "0"],
                 ["study", STUDY, "--workers", "-3", "--dry-run"],
                 ["study", STUDY, "--steps", "0", "--dry-run"],
                 ["study", "nope"]):
        assert _status(argv) == 2, argv
        _one_line_error(capsys)
    run = ablations.study_runs(STUDY)[0].run_dir
    shutil.rmtree(run)
    run.mkdir()  # an unfinished run another process is training
    with run_lock(run):
        assert main(["study", STUDY]) == 2
        assert "in use by another" in _one_line_error(capsys)
    assert not (run / "metrics.csv").exists()  # nothing trained


# --------------------------------------------------------------------------------------
# Scenario folders and warm-up states (real SUMO)
# --------------------------------------------------------------------------------------

KW = {"variant": "paper", "time_limit": 20, "n_warmup_states": 2}


def _episode(env, index: int, n: int = 4) -> np.ndarray:
    obs, _ = env.reset(options={"warmup_index": index})
    return np.array([obs] + [env.step(5)[0] for _ in range(n)])


def test_warmup_states_cut_off_or_of_another_seed_are_simulated_again() -> None:
    from replication.sim.caches import _binding, warmup_ok, warmup_sidecar
    from replication.sim.env import PlatoonEnv

    env = PlatoonEnv(**KW)
    try:
        ref = [_episode(env, i) for i in (0, 1)]
        s0, s1 = env.warmup_state(0), env.warmup_state(1)
        assert s0.read_bytes() != s1.read_bytes()
        # another seed's state copied in with its hash file: refused, simulated again
        shutil.copy(s0, s1)
        shutil.copy(warmup_sidecar(s0), warmup_sidecar(s1))
        assert not warmup_ok(s1) and not s1.exists()
        np.testing.assert_array_equal(_episode(env, 1), ref[1])
        # a state whose XML is cut off, recompressed, with a hash file made for it: refused
        xml = gzip.decompress(s0.read_bytes())
        s0.write_bytes(gzip.compress(xml[: len(xml) // 2]))
        sha = __import__("hashlib").sha256(s0.read_bytes()).hexdigest()
        warmup_sidecar(s0).write_text(json.dumps(_binding(sha, s0), sort_keys=True))
        assert not warmup_ok(s0) and not s0.exists()
        np.testing.assert_array_equal(_episode(env, 0), ref[0])
        # a state without its hash file: simulated again, never adopted
        warmup_sidecar(s0).unlink()
        assert not warmup_ok(s0)
        np.testing.assert_array_equal(_episode(env, 0), ref[0])
    finally:
        env.close()


def test_scenario_without_hashes_is_rebuilt_with_its_demand() -> None:
    from replication.config import scenario_variant
    from replication.sim.scenario import build_scenario

    sc = scenario_variant("paper")
    files = build_scenario(sc, 20)
    routes = files.routes.read_bytes()
    files.routes.write_bytes(routes.replace(b'vehsPerHour="', b'vehsPerHour="9'))
    (files.folder / "hashes.json").unlink()
    assert build_scenario(sc, 20).routes.read_bytes() == routes


# --------------------------------------------------------------------------------------
# The paper's numbers
# --------------------------------------------------------------------------------------


def test_paper_numbers_are_verified_and_name_themselves(tmp_path) -> None:
    assert "R-fuel" in read_paper_numbers()
    paper = tmp_path / "paper"
    shutil.copytree(REPO / "data" / "paper", paper)
    path = paper / "numbers.json"
    path.write_text(path.read_text().replace("440.12", "450.12"))  # a changed paper value
    with pytest.raises(ArtifactError, match=rf"{path}.*does not match.*git checkout"):
        read_paper_numbers(path)
    (paper / MANIFEST).unlink()
    with pytest.raises(ArtifactError, match=r"manifest\.json is missing"):
        read_paper_numbers(path)


# --------------------------------------------------------------------------------------
# Documented inputs
# --------------------------------------------------------------------------------------


def _readme_overrides() -> list[str]:
    """The evaluation overrides README.md shows, as written there."""
    import re

    text = (REPO / "README.md").read_text()
    found = re.findall(r"`--set ('?[a-z_]+=[^`]+)`", text)
    return [f.strip("'") for f in found if f.split("=")[0].strip("'") in
            ("window", "eval_states", "references")]


def _declared(nb: Path) -> tuple[str, ...]:
    import re

    cells = json.loads(nb.read_text())["cells"]
    src = next("".join(c["source"]) for c in cells if c["cell_type"] == "code"
               and "check_notebook_parameters(globals()" in "".join(c["source"]))
    call = re.search(r"check_notebook_parameters\(globals\(\), ([^)]*)\)", src).group(1)
    return tuple(a.strip().strip('"') for a in call.split(","))


def test_every_readme_evaluation_override_passes_every_notebook_and_takes_effect() -> None:
    from replication.params import check_notebook_parameters, parse_sets
    from replication.pipeline.reproduce import list_notebooks
    from replication.profiles import get_profile

    items = _readme_overrides()
    assert {i.split("=")[0] for i in items} == {"window", "eval_states", "references"}
    for item in items:
        overrides = parse_sets([item])
        p = get_profile("quick", overrides)
        (key, value), = overrides.items()
        got = p.eval_states if key == "eval_states" else getattr(p.evaluation, key)
        assert got == (tuple(value) if isinstance(value, list) else value)
        assert p.custom and p.key != "quick"
        for nb in list_notebooks():
            names = _declared(nb)
            ns = {"profile": "quick", "env_overrides": overrides, "agent_overrides": {}}
            check_notebook_parameters({k: v for k, v in ns.items() if k in names}, *names)


@pytest.mark.parametrize("sets, words", [
    (["eval_states=20000"], ["eval_states", "<= 10000"]),
    (["eval_states=1"], ["eval_states"]),
    (['references=["krauss","random","random"]'], ["references", "once"]),
    (["window=10"], ["window"]),
])
def test_evaluation_ranges_fail_before_the_first_notebook(sets, words, capsys,
                                                          monkeypatch) -> None:
    import papermill

    def never(*a, **k):
        raise AssertionError("a notebook ran")

    monkeypatch.setattr(papermill, "execute_notebook", never)
    argv = ["reproduce", "--profile", "quick"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = _one_line_error(capsys)
    assert all(w in err for w in words), err


@pytest.mark.slow
def test_readme_evaluation_overrides_run_end_to_end_on_the_quick_profile() -> None:
    """README's overrides through ``reproduce`` (notebooks 03 and 04; eval_states 3 instead of
    32 to stay cheap: its parsing and range are the fast test's above)."""
    import pandas as pd

    from replication.pipeline.experiments import results_dir
    from replication.pipeline.reproduce import reproduce
    from replication.profiles import get_profile

    overrides = {"window": 900, "eval_states": 3, "references": ["krauss", "random"]}
    reproduce("quick", only=["03", "04"], env_overrides=overrides)
    p = get_profile("quick", overrides)
    eps = pd.read_csv(results_dir(p) / "evaluation_episodes.csv")
    assert sorted(eps["episode"].unique()) == [0, 1, 2]
    assert {"krauss", "random"} <= set(eps["controller"])
    assert not {"no_platoon", "max_accel", "speed_hold"} & set(eps["controller"])
    from replication.sim.scenario import data_dir

    assert list(data_dir().glob("evaluation/*/krauss-w900-ep2.npz"))


# --------------------------------------------------------------------------------------
# The machine's errors
# --------------------------------------------------------------------------------------


def test_ray_address_is_refused_without_ray_and_an_unreachable_one_is_named(capsys) -> None:
    assert main(["reproduce", "--ray-address", "127.0.0.1:1"]) == 2
    assert "--backend ray" in _one_line_error(capsys)
    assert main(["reproduce", "--backend", "ray", "--ray-address", "127.0.0.1:1"]) == 2
    assert "no Ray cluster answers at 127.0.0.1:1" in _one_line_error(capsys)
    with pytest.raises(ConfigError, match="HOST:PORT"):
        probe_ray_address("nonsense")


def _server(reply: bytes | None):
    """A local TCP server that accepts one connection and answers ``reply`` (None: never)."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def serve() -> None:
        conn, _ = srv.accept()
        conn.recv(64)
        if reply is not None:
            conn.sendall(reply)
        threading.Event().wait(1.0)
        conn.close()
        srv.close()

    threading.Thread(target=serve, daemon=True).start()
    return f"127.0.0.1:{srv.getsockname()[1]}"


def test_ray_probe_times_out_on_a_silent_address_and_accepts_a_grpc_server() -> None:
    import time

    address = _server(None)  # accepts the connection, then says nothing (Ray would hang)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"no Ray cluster answers at {address} "
                                          rf"\(timed out"):
        probe_ray_address(address, timeout_s=0.5)
    assert time.perf_counter() - t0 < 5
    probe_ray_address(_server(b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"), timeout_s=2)


def test_run_many_on_a_silent_ray_address_names_it_instead_of_hanging(monkeypatch) -> None:
    """The Python API probes the address too (not only the command line)."""
    pytest.importorskip("ray")
    from replication.config import TrainConfig
    from replication.training import parallel

    monkeypatch.setattr(parallel, "RAY_CONNECT_TIMEOUT_S", 0.5)
    address = _server(None)
    with pytest.raises(ConfigError, match=rf"no Ray cluster answers at {address}"):
        parallel.run_many([TrainConfig(total_steps=1000)], backend="ray", ray_address=address)


def test_data_folder_that_is_a_file_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    f = tmp_path / "data"
    f.write_text("")
    monkeypatch.setenv("REPLICATION_DATA", str(f))
    assert main(["scenario"]) == 1
    assert f"REPLICATION_DATA={f} is a file" in _one_line_error(capsys)


def test_replay_memory_the_machine_cannot_hold_is_one_line(capsys) -> None:
    for value in ("1000000000000", "1e12"):
        assert main(["train", "--algo", "dqn", "--steps", "5", "--no-progress",
                     "--agent", f"buffer_size={value}"]) == 2
        assert "buffer_size" in _one_line_error(capsys)


def test_seed_counts_are_bounded_before_any_list_is_built(capsys) -> None:
    """Issue 33 item 7: a seed count beyond MAX_SEEDS is one line naming it, at once (the
    seed list of --batch-seeds 10^20 was built first and ended in a MemoryError)."""
    import time

    from replication.config import MAX_SEEDS
    from replication.pipeline.ablations import get_study

    huge = str(10**20)
    for argv in (["train", "--algo", "dqn", "--steps", "5", "--no-progress",
                  "--batch-seeds", huge],
                 ["study", "planning_steps", "--dry-run", "--batch-seeds", huge],
                 ["train", "--algo", "dqn", "--steps", "5", "--no-progress", "--seeds",
                  *map(str, range(MAX_SEEDS + 1))]):
        t0 = time.perf_counter()
        assert main(argv) == 2
        err = _one_line_error(capsys)
        assert f"[1, {MAX_SEEDS}]" in err and ("--batch-seeds" in err or "--seeds" in err), err
        assert time.perf_counter() - t0 < 5.0
    with pytest.raises(ConfigError, match=rf"the number of seeds must be .*\[1, {MAX_SEEDS}\]"):
        get_study("planning_steps", seeds=range(MAX_SEEDS + 1))


def _tmpfs(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                          capture_output=True, check=False)
    return proc.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def test_full_disk_is_named_and_leaves_no_temporary_file(tmp_path, monkeypatch,
                                                         capsys) -> None:
    disk = tmp_path / "full"
    if not _tmpfs(disk, "size=64k"):
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        with pytest.raises(StorageError, match=rf"cannot write {disk / 'big.txt'}: the disk "
                                               rf"is full"):
            atomic_write_text(disk / "big.txt", "x" * 200_000)
        assert list(disk.iterdir()) == []  # the temporary file is gone
        import torch

        from replication.io import atomic_path

        with pytest.raises(StorageError, match="disk is full"):
            with atomic_path(disk / "policy.pt") as tmp:
                torch.save({"w": torch.zeros(100_000)}, tmp)
        assert list(disk.iterdir()) == []
        with pytest.raises(OSError), open(disk / "filler", "wb") as fh:  # full to the end
            while True:
                fh.write(b"\0" * 4096)
                fh.flush()
        monkeypatch.setenv("REPLICATION_DATA", str(disk / "data"))
        assert main(["scenario"]) == 1
        assert "disk is full" in _one_line_error(capsys)
    finally:
        _umount(disk)


def test_a_checkpoint_on_a_full_disk_names_the_file(tmp_path) -> None:
    """torch's "enforce fail" on a full disk is one line naming the checkpoint and the cause
    (issue 33 item 7), and no temporary file is left."""
    import numpy as np

    from replication.training.runfolder import save_checkpoint

    disk = tmp_path / "full"
    if not _tmpfs(disk, "size=64k"):
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        path = disk / "checkpoint.pt"
        with pytest.raises(StorageError, match=rf"cannot write {path}: the disk is full"):
            save_checkpoint({"memory": np.zeros(100_000)}, path)
        assert [p.name for p in disk.iterdir()] == []
    finally:
        _umount(disk)


def test_read_only_data_folder_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    ro = tmp_path / "ro"
    if not _tmpfs(ro, "ro,size=64k"):
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        monkeypatch.setenv("REPLICATION_DATA", str(ro))
        assert main(["scenario"]) == 1
        err = _one_line_error(capsys)
        assert "read-only" in err and str(ro) in err
    finally:
        _umount(ro)


def test_temporaries_in_the_data_folder_are_removed_by_the_next_command(
        tmp_path, monkeypatch) -> None:
    data = tmp_path / "data"
    half = data / "scenarios" / ".calibrated-0123456789ab-abcd_123"  # build_scenario's
    half.mkdir(parents=True)
    (half / "road.nod.xml").write_text("<nod")
    rec = data / "evaluation" / "x" / ".krauss-w600-ep0.csv.abcd_123.tmp.csv"  # atomic_path's
    rec.parent.mkdir(parents=True)
    rec.write_text("step,")
    for p in (half, rec):
        os.utime(p, (1, 1))
    monkeypatch.setenv("REPLICATION_DATA", str(data))
    assert main(["scenario", "--variant", "paper"]) == 0
    assert not half.exists() and not rec.exists()


def test_temporary_files_of_an_interrupted_write_are_removed_on_the_next_start(
        tmp_path) -> None:
    """As a kill -9 during a checkpoint write leaves them (simulated: the files are made as
    save_checkpoint and atomic_path name them, by a process that no longer runs)."""
    from toy_envs import make_chain_env, make_chain_model

    from replication.config import AgentConfig, TrainConfig
    from replication.training.train import run_training

    proc = subprocess.Popen(["true"])  # a process that has exited: its pid names no writer
    proc.wait()
    run = tmp_path / "run"
    run.mkdir()
    left = [run / f".checkpoint.pt.tmp{proc.pid}", run / ".metrics.csv.abc123_x.tmp.csv"]
    for p in left:
        p.write_bytes(b"half a file")
    cfg = TrainConfig(algo="dqn", seed=0, total_steps=60, checkpoint_every=30,
                      agent=AgentConfig(hidden=(8,), buffer_size=100, batch_size=8,
                                        learning_starts=10, eps_decay_steps=20,
                                        target_update=10))
    run_training(cfg, run, env_fn=make_chain_env, model_fn=make_chain_model, progress=False)
    assert not any(p.exists() for p in left)
    assert check_finished(run)
    # in a cache folder, the command line removes them once they are old
    from replication.io import remove_stale_temporaries

    cache = tmp_path / "cache"
    cache.mkdir()
    old = cache / ".x.csv.abcdefgh.tmp.csv"
    old.write_text("half")
    os.utime(old, (1, 1))
    young = cache / ".y.csv.abcdefgh.tmp.csv"
    young.write_text("under way")
    assert remove_stale_temporaries(cache, min_age_s=600) == [old] and young.exists()


# --------------------------------------------------------------------------------------
# The last silent ones
# --------------------------------------------------------------------------------------


def test_config_with_variant_is_refused() -> None:
    import gymnasium as gym

    import replication  # noqa: F401
    from replication.sim.env import PlatoonEnv

    with pytest.raises(ConfigError, match="variant='paper' and config= both given"):
        PlatoonEnv(config=EnvConfig(), variant="paper")
    with pytest.raises(ConfigError, match="both given"):
        gym.make("replication/Platoon-v0", config=EnvConfig(), variant="paper")
    merged = PlatoonEnv(config=EnvConfig(), inflow=3000.0)  # keywords still override config
    assert merged.config.scenario.inflow == 3000.0


def test_boolean_action_is_refused() -> None:
    from replication.sim.env import PlatoonEnv

    env = PlatoonEnv(**KW)
    try:
        env.reset(seed=0)
        for action in (True, np.bool_(False), np.array(True)):
            with pytest.raises(ValueError, match="action must be an integer"):
                env.step(action)
        env.step(np.int64(5))  # integers still are actions
    finally:
        env.close()


def test_duplicate_references_are_refused() -> None:
    from replication.config import EvalConfig

    with pytest.raises(ConfigError, match="'random' more than once"):
        EvalConfig(references=("krauss", "random", "random"))


# --------------------------------------------------------------------------------------
# Random bytes into every reused artifact: a rebuild or a named error, nothing adopted
# --------------------------------------------------------------------------------------

_FUZZ = settings(max_examples=25, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])
_BYTES = st.binary(min_size=0, max_size=400)


@pytest.fixture(scope="module")
def fuzz_run(tmp_path_factory) -> Path:
    src = next(p for p in COMMITTED if (p / "model_params.npz").exists())
    run = tmp_path_factory.mktemp("fuzz") / src.name
    shutil.copytree(src, run)
    return run


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
@_FUZZ
@given(name=st.sampled_from(["metrics.csv", "done.json", "config.json", "policy.pt",
                             "model_params.npz", MANIFEST]), data=_BYTES)
def test_random_bytes_in_a_run_folder_are_named(fuzz_run, name, data) -> None:
    from replication.pipeline.ablations import run_metrics
    from replication.training.train import load_policy

    path = fuzz_run / name
    original = path.read_bytes()
    if data == original:
        return
    path.write_bytes(data)
    try:
        for read in (check_finished, run_metrics, load_policy):
            with pytest.raises(RunFolderError) as err:
                read(fuzz_run)
            assert str(fuzz_run) in str(err.value)
    finally:
        path.write_bytes(original)
    assert check_finished(fuzz_run)


@pytest.fixture(scope="module")
def fuzz_scenario(tmp_path_factory):
    from replication.config import scenario_variant
    from replication.sim.scenario import build_scenario

    root = tmp_path_factory.mktemp("scen")
    return build_scenario(scenario_variant("paper"), 20, root=root), root


@_FUZZ
@given(name=st.sampled_from(["road.nod.xml", "road.edg.xml", "road.rou.xml", "road.net.xml",
                             "road.sumocfg", "scenario.json", "hashes.json"]), data=_BYTES)
def test_random_bytes_in_a_scenario_folder_mean_a_rebuild(fuzz_scenario, name, data) -> None:
    from replication.config import scenario_variant, to_json
    from replication.sim.caches import scenario_ok

    files, _ = fuzz_scenario
    path = files.folder / name
    original = path.read_bytes()
    if data == original:
        return
    path.write_bytes(data)
    try:
        assert not scenario_ok(files.folder, to_json(scenario_variant("paper")))
    finally:
        path.write_bytes(original)
    assert scenario_ok(files.folder, to_json(scenario_variant("paper")))


@pytest.fixture(scope="module")
def fuzz_state(tmp_path_factory) -> tuple[Path, bytes, bytes]:
    from replication.sim.caches import warmup_sidecar
    from replication.sim.env import PlatoonEnv

    env = PlatoonEnv(**KW)
    try:
        path = env.warmup_state(0)
    finally:
        env.close()
    return path, path.read_bytes(), warmup_sidecar(path).read_bytes()


@_FUZZ
@given(sidecar=st.booleans(), data=_BYTES)
def test_random_bytes_in_a_warmup_state_mean_a_rebuild(fuzz_state, sidecar, data) -> None:
    from replication.sim.caches import warmup_ok, warmup_sidecar

    path, state, side = fuzz_state
    if data == (side if sidecar else state):
        return
    (warmup_sidecar(path) if sidecar else path).write_bytes(data)
    try:
        assert not warmup_ok(path)
        assert not path.exists() and not warmup_sidecar(path).exists()  # to be simulated
    finally:
        path.write_bytes(state)
        warmup_sidecar(path).write_bytes(side)
    assert warmup_ok(path)


@_FUZZ
@given(name=st.sampled_from(["numbers.json", MANIFEST]), data=_BYTES)
def test_random_bytes_in_the_paper_numbers_are_named(tmp_path_factory, name, data) -> None:
    paper = tmp_path_factory.mktemp("paper")
    for f in ("numbers.json", MANIFEST):
        shutil.copy(REPO / "data" / "paper" / f, paper / f)
    if data == (paper / name).read_bytes():
        return
    (paper / name).write_bytes(data)
    with pytest.raises(ArtifactError) as err:
        read_paper_numbers(paper / "numbers.json")
    assert str(paper) in str(err.value)


@pytest.mark.skipif(not COMMITTED, reason="no committed runs")
@_FUZZ
@given(name=st.sampled_from(["runs.csv", "summary.csv", "curves.csv"]), data=_BYTES)
def test_random_bytes_in_a_committed_study_table_are_named(tmp_path_factory, name,
                                                           data) -> None:
    from replication.pipeline import ablations

    committed = REPO / "data" / "results" / "studies" / STUDY
    copy = tmp_path_factory.mktemp("study")
    for f in ablations.REGENERATED:
        if (committed / f).exists():
            shutil.copy(committed / f, copy / f)
    if data == (copy / name).read_bytes():
        return
    (copy / name).write_bytes(data)
    assert not ablations._same_table(committed / name, copy / name)
    assert ablations._what_differs(committed, copy)  # names what differs, no traceback


def test_dataclass_replace_keeps_config_merge_documented() -> None:
    """``config=`` with scenario keywords merges (documented in PlatoonEnv's Args)."""
    from replication.sim.env import PlatoonEnv

    base = dataclasses.replace(EnvConfig(), time_limit=50)
    env = PlatoonEnv(config=base, inflow=2500.0)
    assert env.config.time_limit == 50 and env.config.scenario.inflow == 2500.0
