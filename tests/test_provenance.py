"""Which code computed a result (replication.provenance)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from replication import provenance

ROOT = Path(provenance.__file__).resolve().parent.parent


def test_now_is_utc_to_the_minute() -> None:
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2} UTC", provenance.now())


def test_code_commit_is_the_checkout_head() -> None:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    got = provenance.code_commit()
    assert got.split(" ")[0] == head
    assert got in (head, head + " (with uncommitted changes to the code)")


def test_code_commit_outside_a_repository_is_unknown(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(provenance, "__file__", str(tmp_path / "pkg" / "provenance.py"))
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    assert provenance.code_commit() == "unknown"
