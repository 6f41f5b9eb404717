"""The main command is idempotent (issue 33 item 6): on a fresh data folder, a second
``reproduce --profile quick`` writes exactly the files the first wrote, with the same bytes,
except the lines that record when and how long (named in :data:`VOLATILE`).

A first run once lacked five of notebook 02's tables (the policies' predictor tables, which
need the trained policies of notebook 03); notebook 04 writes them now. This is the README's
main command twice, in fresh processes, on the quick profile (about 4 + 1 minutes here).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from replication.io import repo_root

VOLATILE_JSON = {
    "provenance.json": ("date", "wall time of the notebooks"),
    "study.json": ("date",),  # its "provenance": the commit and date of its writing
    "timings.json": None,  # every value is a notebook's wall time
}
"""JSON files whose named keys, at any depth (None: every value), record a time: compared
without them."""
VOLATILE_LINES = {
    "report.md": (re.compile(r"^- \*\*(date|wall time of the notebooks)\*\*: "),),
    "index.md": (re.compile(r"^\| "),),  # a folder's row carries its report's date: its
    # other cells are compared below through profile.json and the report itself
}
"""Text files whose matching lines record a time: compared without them."""
VOLATILE = (*VOLATILE_JSON, *VOLATILE_LINES)


def _run(root: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(repo_root()), REPLICATION_DATA=str(root / "data"),
               REPLICATION_FIGURES=str(root / "figures"), MPLBACKEND="Agg")
    code = ("import sys\nfrom pathlib import Path\n"
            "from replication.pipeline.reproduce import reproduce\n"
            f"reproduce('quick', out_dir=Path({str(root / 'executed')!r}))\n")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _files(root: Path) -> dict[str, bytes]:
    """Every file the command wrote under the data and figures folders, by relative path
    (the executed notebooks carry cell timings and progress bars: their outputs are the
    tables and figures compared here)."""
    out = {}
    for base in ("data", "figures"):
        for path in sorted((root / base).rglob("*")):
            if path.is_file() and not path.name.startswith("."):
                out[str(path.relative_to(root))] = path.read_bytes()
    return out


def _stable(name: str, data: bytes) -> object:
    base = Path(name).name
    if base in VOLATILE_JSON:
        doc = json.loads(data)
        keys = VOLATILE_JSON[base]
        return sorted(doc) if keys is None else _without(doc, keys)
    if base in VOLATILE_LINES:
        pats = VOLATILE_LINES[base]
        return [x for x in data.decode().splitlines() if not any(p.match(x) for p in pats)]
    return data


def _without(doc: object, keys: tuple[str, ...]) -> object:
    if isinstance(doc, dict):
        return {k: _without(v, keys) for k, v in doc.items() if k not in keys}
    if isinstance(doc, list):
        return [_without(v, keys) for v in doc]
    return doc


def _diff(name: str, a: bytes, b: bytes) -> str:
    import difflib

    try:
        lines = difflib.unified_diff(a.decode().splitlines(), b.decode().splitlines(),
                                     "first", "second", lineterm="", n=0)
        return f"{name}:\n" + "\n".join(list(lines)[:12])
    except UnicodeDecodeError:
        return f"{name}: binary, {len(a)} and {len(b)} bytes"


@pytest.mark.slow
def test_two_runs_of_the_quick_profile_write_the_same_files(tmp_path) -> None:
    said = _run(tmp_path)
    first = _files(tmp_path)
    assert any(n.endswith("predictors_policy.csv") for n in first)  # once only on a rerun
    # the run ends with its floor (issue 34): what it simulated, bare SUMO's speed here
    last = said.strip().splitlines()[-1]
    assert re.search(r"floor [0-9.]+ min \([1-9][0-9]* windows, [1-9][0-9]* SUMO steps x "
                     r"[1-9][0-9]* us .* on .+\); ratio [0-9.]+$", last), last
    said = _run(tmp_path)
    assert "no SUMO window simulated in this run" in said.strip().splitlines()[-1], said
    second = _files(tmp_path)
    assert sorted(second) == sorted(first), (sorted(set(second) ^ set(first)))
    differ = [n for n in first if _stable(n, first[n]) != _stable(n, second[n])]
    assert differ == [], "\n".join(_diff(n, first[n], second[n]) for n in differ)
