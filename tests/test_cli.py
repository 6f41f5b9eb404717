"""The command line and the papermill pipeline's error reporting."""

from __future__ import annotations

import nbformat
import pytest

from replication.__main__ import main
from replication.pipeline.reproduce import NotebookFailed, reproduce


def test_scenario_command_prints_sumocfg(capsys) -> None:
    assert main(["scenario", "--variant", "paper", "--set", "inflow=3000"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.endswith("road.sumocfg") and "paper-" in out


@pytest.mark.parametrize("argv, words", [
    (["scenario", "--set", "inflow=-5"], ["inflow", "[0, 20000]"]),
    (["scenario", "--variant", "nope"], ["variant"]),
    (["scenario", "--set", "lanes=3"], ["unknown environment parameter 'lanes'"]),
    (["train", "--algo", "dqn", "--set", "time_limit=0"], ["time_limit"]),
])
def test_bad_input_fails_before_sumo(argv, words, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def _notebook(path, cells) -> None:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    params = nbformat.v4.new_code_cell('profile = "quick"')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params] + [nbformat.v4.new_code_cell(c) for c in cells]
    nbformat.write(nb, path)


@pytest.mark.slow
def test_failing_notebook_names_notebook_and_cell(tmp_path) -> None:
    _notebook(tmp_path / "01_ok.ipynb", ["x = 1"])
    _notebook(tmp_path / "02_broken.ipynb", ["y = 2", "raise ValueError('boom')"])
    _notebook(tmp_path / "03_never.ipynb", ["z = 3"])
    out = tmp_path / "out"
    with pytest.raises(NotebookFailed) as err:
        reproduce("quick", folder=tmp_path, out_dir=out)
    msg = str(err.value)
    assert "02_broken.ipynb" in msg and "ValueError: boom" in msg and "cell" in msg
    assert (out / "01_ok.ipynb").exists() and not (out / "03_never.ipynb").exists()


def test_reproduce_validates_before_running(tmp_path) -> None:
    with pytest.raises(ValueError, match="profile"):
        reproduce("huge", folder=tmp_path)
    with pytest.raises(ValueError, match="n_workers"):
        reproduce("quick", folder=tmp_path, n_workers=0)


def test_profile_overrides_are_validated_and_keyed() -> None:
    from replication.config import ConfigError
    from replication.pipeline.experiments import env_config, results_dir, train_configs
    from replication.profiles import get_profile

    base = get_profile("quick")
    study = get_profile("quick", {"inflow": 3300.0}, {"planning_steps": 2})
    assert study.custom and study.key.startswith("quick-") and base.key == "quick"
    assert env_config(study).scenario.inflow == 3300.0
    assert all(c.agent.planning_steps == 2 for c in train_configs(study))
    assert results_dir(study).name == study.key
    assert get_profile("quick", {"inflow": 3300.0}, {"planning_steps": 2}).key == study.key
    literal = get_profile("quick", {"variant": "paper"})
    assert env_config(literal).scenario.variant == "paper"
    assert env_config(literal).scenario.hdv_tau == 1.0  # the literal drivers, not calibrated
    from replication.pipeline.experiments import sweep_scenario  # the capacity diagram draws both
    both = get_profile("quick", {"variant": "paper", "inflow": 3300.0})
    assert sweep_scenario(both, "calibrated").hdv_tau == 1.5
    assert sweep_scenario(both, "calibrated").inflow == 3300.0
    with pytest.raises(ConfigError, match="inflow"):
        get_profile("quick", {"inflow": -1.0})
    with pytest.raises(ConfigError, match="unknown agent parameter"):
        get_profile("quick", None, {"planing": 3})


def test_help_lists_the_notebooks_the_studies_and_examples(capsys) -> None:
    from replication import __version__
    from replication.pipeline.ablations import STUDIES

    for argv, words in ((["reproduce", "--help"], ["06_report", "examples:",
                                                   "replication/config.py", "default: paper"]),
                        (["study", "--help"], list(STUDIES)),
                        (["--version"], [__version__])):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        out = capsys.readouterr().out
        assert exc.value.code == 0 and all(w in out for w in words), (argv, out)


def test_a_bad_boolean_variable_is_one_line_before_the_command_runs(monkeypatch, capsys
                                                                    ) -> None:
    monkeypatch.setenv("REPLICATION_FULL_TRACES", "maybe")
    assert main(["scenario", "--variant", "paper"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "REPLICATION_FULL_TRACES='maybe'" in err
