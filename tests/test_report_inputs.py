"""Every committed file the report reads outside the run folders is read through a manifest
(issue 33 item 1): the limit's search (``data/results/limit/``) and the evaluated
controllers (``data/results/paper/controllers/*/``). An edited, truncated or deleted file, a
deleted manifest or a missing folder stops the report with the file and the command that
rebuilds it named; no row silently disappears. Nothing here simulates.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from replication.io import ArtifactError, repo_root

RESULTS = repo_root() / "data" / "results"
LIMIT = RESULTS / "limit"
CONTROLLERS = RESULTS / "paper" / "controllers"


@pytest.fixture
def data(tmp_path, monkeypatch) -> Path:
    """A data folder holding copies of the committed limit and controllers, and links to
    everything else of the repository's (runs, the paper profile's tables, the studies)."""
    root = tmp_path / "data"
    src = repo_root() / "data"
    for entry in src.iterdir():
        if entry.name != "results":
            (root / entry.name).parent.mkdir(parents=True, exist_ok=True)
            (root / entry.name).symlink_to(entry)
    for entry in RESULTS.iterdir():
        if entry.name not in ("limit", "paper"):
            (root / "results" / entry.name).parent.mkdir(parents=True, exist_ok=True)
            (root / "results" / entry.name).symlink_to(entry)
    (root / "results" / "paper").mkdir(parents=True)
    for entry in (RESULTS / "paper").iterdir():
        if entry.name != "controllers":
            (root / "results" / "paper" / entry.name).symlink_to(entry)
    shutil.copytree(LIMIT, root / "results" / "limit")
    shutil.copytree(CONTROLLERS, root / "results" / "paper" / "controllers")
    monkeypatch.setenv("REPLICATION_DATA", str(root))
    monkeypatch.setenv("REPLICATION_FIGURES", str(tmp_path / "figures"))
    return root


def _report() -> str:
    from replication.pipeline.report import build_report
    from replication.sim.scenario import data_dir

    return build_report("paper", data_dir() / "results" / "paper")


def _edit_json(path: Path, key: str, value: object) -> None:
    doc = json.loads(path.read_text())
    doc[key] = value
    path.write_text(json.dumps(doc, indent=2))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _edit_csv(path: Path) -> None:  # one digit of the first data row changed
    lines = path.read_text().splitlines(keepends=True)
    row = lines[1]
    i = next(k for k, ch in enumerate(row) if ch.isdigit())
    lines[1] = row[:i] + str((int(row[i]) + 1) % 10) + row[i + 1:]
    path.write_text("".join(lines))


LIMIT_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "search_hash edited": (lambda f: _edit_json(f / "config.json", "search_hash", "0" * 12),
                           "config.json does not match"),
    "state edited": (lambda f: _edit_json(f / "state-003.json", "state", 3.5),
                     "state-003.json does not match"),
    "state deleted": (lambda f: (f / "state-007.json").unlink(), "state-007.json is missing"),
    "summary truncated": (lambda f: _truncate(f / "summary.csv"), "summary.csv does not match"),
    "summary edited": (lambda f: _edit_csv(f / "summary.csv"), "summary.csv does not match"),
    "plans deleted": (lambda f: (f / "plans.csv").unlink(), "plans.csv is missing"),
    "manifest deleted": (lambda f: (f / "manifest.json").unlink(), "manifest.json is missing"),
    "manifest truncated": (lambda f: _truncate(f / "manifest.json"), "manifest.json is damaged"),
    "folder missing": (lambda f: shutil.rmtree(f), "limit is missing"),
}


def test_the_committed_inputs_pass_and_name_their_rows(data) -> None:
    text = _report()
    assert "N-limit" in text and "## Controllers on this benchmark" in text
    assert "sb3_ppo (evaluated)" in text


@pytest.mark.parametrize("case", list(LIMIT_CASES))
def test_a_damaged_or_missing_limit_stops_the_report(data, case) -> None:
    damage, what = LIMIT_CASES[case]
    damage(data / "results" / "limit")
    with pytest.raises(ArtifactError, match=what) as err:
        _report()
    assert "scripts/run_limit_search.py" in str(err.value)  # the command that rebuilds it


CONTROLLER_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "episodes edited": (lambda f: _edit_csv(f / "episodes.csv"), "episodes.csv does not match"),
    "episodes truncated": (lambda f: _truncate(f / "episodes.csv"),
                           "episodes.csv does not match"),
    "episodes deleted": (lambda f: (f / "episodes.csv").unlink(), "episodes.csv is missing"),
    "summary edited": (lambda f: _edit_csv(f / "summary.csv"), "summary.csv does not match"),
    "summary truncated": (lambda f: _truncate(f / "summary.csv"), "summary.csv does not match"),
    "summary deleted": (lambda f: (f / "summary.csv").unlink(), "summary.csv is missing"),
    "controller.json edited": (lambda f: _edit_json(f / "controller.json", "note", "edited"),
                               "controller.json does not match"),
    "manifest deleted": (lambda f: (f / "manifest.json").unlink(), "manifest.json is missing"),
}


@pytest.mark.parametrize("name", ["sb3_ppo", "road_dyna_s1"])
@pytest.mark.parametrize("case", list(CONTROLLER_CASES))
def test_a_damaged_controller_table_stops_the_report(data, case, name) -> None:
    damage, what = CONTROLLER_CASES[case]
    damage(data / "results" / "paper" / "controllers" / name)
    with pytest.raises(ArtifactError, match=what) as err:
        _report()
    assert "python -m replication evaluate --policy data/" in str(err.value)
    assert f"--profile paper --states 64 --name {name}" in str(err.value)


def test_the_readers_take_only_what_their_writers_wrote(tmp_path) -> None:
    """The writers write the manifest the readers check: the limit's tables
    (write_summary) and an evaluated controller's (write_result)."""
    from replication.pipeline.benchmark import read_result, seal_result
    from replication.pipeline.limit_report import read_states, verify_limit, write_summary

    folder = tmp_path / "limit"
    shutil.copytree(LIMIT, folder)
    committed = json.loads((LIMIT / "manifest.json").read_text())
    (folder / "manifest.json").unlink()
    write_summary(folder)  # rewrites the tables from the states: the same bytes
    assert json.loads((folder / "manifest.json").read_text()) == committed
    conf, states = read_states(folder)
    assert len(states) == 16 and verify_limit(folder) == committed["files"]
    ctrl = tmp_path / "sb3_ppo"
    shutil.copytree(CONTROLLERS / "sb3_ppo", ctrl)
    (ctrl / "manifest.json").unlink()
    seal_result(ctrl)
    assert (ctrl / "manifest.json").read_bytes() == (CONTROLLERS / "sb3_ppo"
                                                     / "manifest.json").read_bytes()
    meta, episodes, summary = read_result(ctrl)
    assert meta["name"] == "sb3_ppo" and len(episodes) and "sb3_ppo" in set(summary["method"])


def _own(path: Path) -> Path:
    """``path`` (a link of the fixture's folder) replaced by a copy of what it links to."""
    target = path.resolve()
    path.unlink()
    shutil.copyfile(target, path)
    return path


TABLE_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "summary edited": (lambda f: _edit_csv(_own(f / "evaluation_summary.csv")),
                       "evaluation_summary.csv does not match"),
    "summary truncated": (lambda f: _truncate(_own(f / "evaluation_summary.csv")),
                          "evaluation_summary.csv does not match"),
    "table1 edited": (lambda f: _edit_csv(_own(f / "table1_policy.csv")),
                      "table1_policy.csv does not match"),
    "manifest deleted": (lambda f: (f / "manifest.json").unlink(), "manifest.json is missing"),
    "manifest truncated": (lambda f: _truncate(_own(f / "manifest.json")),
                           "manifest.json is damaged"),
}


@pytest.mark.parametrize("case", list(TABLE_CASES))
def test_a_damaged_profile_table_stops_the_report(data, case) -> None:
    """The paper profile's own tables (``data/results/paper/*.csv``, what ``reproduce --only
    06`` reads without computing them again) are read through their manifest too."""
    damage, what = TABLE_CASES[case]
    damage(data / "results" / "paper")
    with pytest.raises(ArtifactError, match=what) as err:
        _report()
    assert "python -m replication reproduce --profile" in str(err.value)


def test_a_written_table_is_recorded_and_read_through_the_manifest(tmp_path) -> None:
    import pandas as pd

    from replication.pipeline.artifacts import Artifacts

    art = Artifacts(results=tmp_path, figures=tmp_path / "figs")
    art.write("evaluation_summary", pd.DataFrame({"method": ["krauss"], "n": [2]}))
    art.write("curves", pd.DataFrame({"step": [1]}), algo="dqn")
    assert sorted(json.loads((tmp_path / "manifest.json").read_text())["files"]) == [
        "curves_dqn.csv", "evaluation_summary.csv"]
    assert art.read("evaluation_summary")["n"].tolist() == [2]
    (tmp_path / "curves_dqn.csv").write_text("step\n2\n")
    with pytest.raises(ArtifactError, match="curves_dqn.csv does not match.*--only 03"):
        art.read("curves", algo="dqn")
