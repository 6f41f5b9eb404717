"""The scripts the docs tell users to run behave like the command line (issue 33 item 4):
a bad argument or a ConfigError is one line and exit status 2, before anything is written.
Each script is loaded from ``scripts/`` and run through its ``__main__`` path
(:func:`replication.__main__.run_script`); nothing here simulates."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys

import pytest

from replication.io import repo_root

SCRIPTS = sorted((repo_root() / "scripts").glob("*.py"))
DOCUMENTED = sorted({m for text in [(repo_root() / "README.md").read_text(),
                                    *(p.read_text() for p in (repo_root() / "docs").glob("*.md"))]
                     for m in re.findall(r"scripts/([a-z_0-9]+\.py)", text)})


def _load(name: str):
    path = repo_root() / "scripts" / name
    spec = importlib.util.spec_from_file_location(f"script_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    return err[0]


def test_every_script_the_docs_name_exists_and_ends_through_run_script() -> None:
    assert DOCUMENTED and {p.name for p in SCRIPTS} >= set(DOCUMENTED)
    for path in SCRIPTS:
        text = path.read_text()
        assert "sys.exit(run_script(main))" in text or "sys.exit(main())" in text, path.name
        assert "argparse.ArgumentParser(" not in text, path.name  # script_parser: one line


@pytest.mark.parametrize("name", [p.name for p in SCRIPTS])
def test_an_unknown_option_is_one_line_and_status_2(name, capsys) -> None:
    from replication.__main__ import run_script

    module = _load(name)
    try:
        status = run_script(module.main, ["--no-such-option"])
    except SystemExit as exit_:  # argparse's error (script_parser: one line)
        status = exit_.code
    assert status == 2
    err = _one_line(capsys)
    assert "--no-such-option" in err or "required" in err, err


COUNTS = [("bench_agents.py", ["--rounds", "0"]), ("bench_batched.py", ["--steps", "-5"]),
          ("bench_env.py", ["--steps", "0"]), ("bench_eval.py", ["--rounds", "0"]),
          ("bench_evaluate.py", ["--states", "0"]), ("bench_model.py", ["--repeats", "0"]),
          ("bench_policy_eval.py", ["--runs", "x", "--episodes", "0"]),
          ("bench_study_cost.py", ["--steps", "0"]), ("bench_subnormal.py", ["--steps", "0"]),
          ("bench_trips.py", ["--states", "0"]), ("calibrate.py", ["--seeds", "-1"]),
          ("train_sb3_ppo.py", ["--seed", "-1"]),
          ("train_study_seeds.py", ["a:b", "--seeds", "-1"])]


@pytest.mark.parametrize(("name", "argv"), COUNTS)
def test_a_count_out_of_range_is_one_line_and_status_2(name, argv, capsys) -> None:
    from replication.__main__ import run_script

    with pytest.raises(SystemExit) as exit_:
        run_script(_load(name).main, argv)
    assert exit_.value.code == 2
    assert "must be an integer >=" in _one_line(capsys)


@pytest.mark.parametrize("name", ["bench_eval.py", "bench_evaluate.py", "bench_study_cost.py",
                                  "bench_trips.py", "train_sb3_ppo.py"])
def test_a_config_error_is_one_line_and_status_2_writing_nothing(name, tmp_path, monkeypatch,
                                                                 capsys) -> None:
    from replication.__main__ import run_script

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "data"))
    assert run_script(_load(name).main, ["--profile", "huge"]) == 2
    assert "profile must be one of" in _one_line(capsys)
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").rglob("*.csv"))


def test_a_script_run_as_documented_exits_2_without_a_traceback(tmp_path) -> None:
    done = subprocess.run([sys.executable, str(repo_root() / "scripts" / "bench_trips.py"),
                           "--profile", "huge"], capture_output=True, text=True,
                          env={"PYTHONPATH": str(repo_root()), "PATH": "/usr/bin:/bin",
                               "REPLICATION_DATA": str(tmp_path / "data")})
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1


@pytest.mark.parametrize(("name", "argv", "what"), [
    ("bench_policy_eval.py", ["--runs", "nosuchrun"], "is not a finished run folder"),
    ("bench_greedy.py", ["--run", "/nonexistent"], "is not a run folder"),
    ("bench_subnormal.py", ["--checkpoint", "/nonexistent"], "is not a file"),
    ("retrain_check.py", ["/nonexistent"], "is not a finished run folder")])
def test_a_missing_input_is_named_before_anything_runs(name, argv, what, tmp_path,
                                                       monkeypatch, capsys) -> None:
    from replication.__main__ import run_script

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "data"))
    with pytest.raises(SystemExit) as exit_:
        run_script(_load(name).main, argv)
    assert exit_.value.code == 2 and what in _one_line(capsys)
    assert not (tmp_path / "data").exists()
