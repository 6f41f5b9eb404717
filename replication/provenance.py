"""Which code computed a result: the commit (and whether the code had uncommitted changes)
and the time. Imports nothing from the package, so every layer can record it."""

from __future__ import annotations

import subprocess
from datetime import UTC, datetime
from pathlib import Path

__all__ = ["code_commit", "now"]


def code_commit() -> str:
    """The short commit of the repository, with a note if the code or notebooks differ from
    it (the outputs a run writes itself, figures/, data/ and REPORT.md, do not count)."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                                capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                "replication", "notebooks", ":!notebooks/executed",
                                "pyproject.toml"],
                               cwd=root, check=True, capture_output=True, text=True).stdout
        return commit + (" (with uncommitted changes to the code)" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def now() -> str:
    """The time in UTC, to the minute."""
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
