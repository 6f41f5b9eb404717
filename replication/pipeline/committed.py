"""Whether the studies' regenerated tables equal the committed ones, value for value, and the
message that names what differs (:func:`replication.pipeline.ablations.regenerate_studies`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

__all__ = ["REGENERATED", "stale_message"]


REGENERATED = ("runs.csv", "summary.csv", "curves.csv", "trend.csv", "verdicts.csv",
               "policy_curves.csv", "survival.csv", "primary.csv")
"""The tables :func:`regenerate_studies` compares with the committed ones (``study.json``
carries the commit and date of its writing, the figure's bytes depend on the renderer)."""


def stale_message(status: pd.DataFrame) -> str:
    """The message for studies whose committed tables differ from their (verified) runs:
    which run's row and which table changed, and a command that adopts no edit.

    Every run was checked against its manifest while the tables were regenerated (an edited
    run stops :func:`regenerate_studies` with the file named), so a difference is in the
    committed tables or in the code that computes them.
    """
    stale = status[status["same_as_committed"] == False]  # noqa: E712 (None under paper)
    if stale.empty:
        return ""
    parts = [f"{r.study} ({r.differs})" for r in stale.itertuples()]
    folders = " ".join(f"data/results/studies/{name}" for name in stale["study"])
    return (f"the committed tables of {'; '.join(parts)} differ from the tables computed "
            f"from their runs, which match their manifests: the committed tables or the code "
            f"that computes them changed. Restore the tables (git checkout -- {folders}) or, "
            f"for a deliberate change of the code, write them from the verified runs with "
            f"python -m replication reproduce --profile paper --only 05")


def _read_table(path: Path) -> pd.DataFrame | None:
    """A CSV table, or None when its bytes are not one (damaged)."""
    try:
        return pd.read_csv(path)
    except (ValueError, UnicodeDecodeError, OSError, pd.errors.ParserError,
            pd.errors.EmptyDataError):
        return None


def _what_differs(out: Path, committed: Path) -> str:
    """Which runs' rows of ``runs.csv`` differ (by run folder name), else which tables."""
    a, b = out / "runs.csv", committed / "runs.csv"
    names: list[str] = []
    x, y = _read_table(a), _read_table(b)
    if x is not None and y is not None:
        if "run" in x.columns and "run" in y.columns:
            xs = {str(k): g for k, g in x.groupby("run")}
            ys = {str(k): g for k, g in y.groupby("run")}
            for run in sorted(set(xs) | set(ys)):
                if run not in xs or run not in ys or not _same_rows(xs[run], ys[run]):
                    names.append(f"run {run}")
    tables = [f + (" (unreadable)" if (committed / f).exists()
                   and _read_table(committed / f) is None else "")
              for f in REGENERATED if not _same_table(out / f, committed / f)]
    return ", ".join(names) if names else "tables " + ", ".join(tables)


def _same_rows(x: pd.DataFrame, y: pd.DataFrame) -> bool:
    if list(x.columns) != list(y.columns) or len(x) != len(y):
        return False
    try:
        pd.testing.assert_frame_equal(x.reset_index(drop=True), y.reset_index(drop=True),
                                      check_exact=False, rtol=1e-12, atol=0.0)
    except AssertionError:
        return False
    return True


def _same_table(a: Path, b: Path) -> bool:
    """Whether two CSV tables hold the same values (float round trip tolerated); two
    missing tables are the same (a study without an ``x`` has no ``trend.csv``)."""
    if not (a.exists() and b.exists()):
        return not (a.exists() or b.exists())
    x, y = _read_table(a), _read_table(b)
    if x is None or y is None:  # an unreadable table differs (and is named as such)
        return False
    if list(x.columns) != list(y.columns) or len(x) != len(y):
        return False
    try:
        pd.testing.assert_frame_equal(x, y, check_exact=False, rtol=1e-12, atol=0.0)
    except AssertionError:
        return False
    return True
