"""The committed executed notebooks read as documents (issue 32, item 6): no machine paths, no
warnings, progress bars in their final state (text, not a widget saved at 0 %), every profile's
set complete, and a computed "what it shows" sentence under every figure and table of
notebooks 04 and 05."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from replication.io import repo_root
from replication.pipeline.reproduce import list_notebooks, relative_paths

EXECUTED = repo_root() / "notebooks" / "executed"


def _committed_sets() -> list[Path]:
    """The executed sets the repository carries (``git ls-files``): the named profiles'; a
    study's or the quick profile's, which this machine may hold, are ignored by git."""
    import subprocess

    try:
        out = subprocess.run(["git", "ls-files", "notebooks/executed"], cwd=repo_root(),
                             capture_output=True, check=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return sorted(d for d in EXECUTED.iterdir() if d.is_dir())
    return sorted({repo_root() / Path(f).parent for f in out.split()})


SETS = _committed_sets()
NOTEBOOKS = sorted(nb for d in SETS for nb in d.glob("*.ipynb"))

_MACHINE_PATH = re.compile(r"(?<![\w.<])(/work/|/home/|/Users/|/tmp/|/root/|[A-Z]:\\\\)")
_WARNING = re.compile(r"\b\w*Warning\b|\bWARN\b")


def _outputs(nb: dict) -> list[tuple[int, dict]]:
    return [(i, o) for i, c in enumerate(nb["cells"]) for o in c.get("outputs", [])]


def _text(o: dict) -> str:
    if "text" in o:
        return "".join(o["text"])
    return "".join("".join(v) if isinstance(v, list) else str(v)
                   for k, v in o.get("data", {}).items() if k.startswith("text/"))


def test_there_are_executed_notebooks() -> None:
    assert len(NOTEBOOKS) >= 6


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_no_machine_path_and_no_warning(path: Path) -> None:
    text = path.read_text()
    assert _MACHINE_PATH.findall(text) == [], f"{path}: rewrite with relative_paths"
    nb = json.loads(text)
    warned = [i for i, o in _outputs(nb)
              if o.get("name") == "stderr" and _WARNING.search(_text(o))]
    assert warned == [], f"{path}: warnings in cells {warned}"
    widgets = [i for i, o in _outputs(nb)
               if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert widgets == [], f"{path}: progress widgets (saved at their first state) in {widgets}"


def test_every_profiles_executed_set_is_complete() -> None:
    names = {nb.name for nb in list_notebooks()}
    assert {d.name for d in SETS} >= {"paper", "short"}
    for folder in SETS:
        assert {p.name for p in folder.glob("*.ipynb")} == names, folder


@pytest.mark.parametrize("name", ["04_evaluation.ipynb", "05_studies.ipynb"])
def test_every_figure_and_table_says_what_it_shows(name: str) -> None:
    for folder in SETS:
        nb = json.loads((folder / name).read_text())
        for i, cell in enumerate(nb["cells"]):
            outs = cell.get("outputs", [])
            shown = [k for k, o in enumerate(outs)
                     if {"image/png", "text/html"} & set(o.get("data", {}))]
            for k in shown:
                after = [_text(o) for o in outs[k + 1:] if "text/markdown" in o.get("data", {})]
                assert any("What it shows" in t for t in after), (folder.name, name, i, k)


def test_relative_paths_rewrites_the_machines_paths(tmp_path: Path) -> None:
    import sys

    root = tmp_path / "repo"
    nb = {"cells": [{"cell_type": "code", "source": ["x = 1"], "outputs": [
        {"name": "stderr", "output_type": "stream",
         "text": [f"{sys.prefix}/lib/x.py:1: note\n", f"tables: {root}/data/results/paper\n"]}],
        "metadata": {}, "execution_count": 1}],
        "metadata": {"papermill": {"input_path": f"{root}/notebooks/04.ipynb",
                                   "parameters": {"report_out": f"{root}/REPORT.md"}}},
        "nbformat": 4, "nbformat_minor": 5}
    path = tmp_path / "nb.ipynb"
    path.write_text(json.dumps(nb, indent=1))
    relative_paths(path, root)
    out = json.loads(path.read_text())
    assert out["metadata"]["papermill"]["input_path"] == "notebooks/04.ipynb"
    assert out["metadata"]["papermill"]["parameters"]["report_out"] == "REPORT.md"
    assert out["cells"][0]["outputs"][0]["text"] == ["<python>/lib/x.py:1: note\n",
                                                     "tables: data/results/paper\n"]
