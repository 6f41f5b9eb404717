"""How the report writes numbers: means with spreads, intervals, savings, changes against
Krauss, the controllers' display names and order, clipped cells; and the readable column
names of the notebooks' tables. Shared by every family of rows and by the rendering.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context
from replication.pipeline.style import COMPARISONS, METHOD_ORDER, METHODS


def _fmt(mean: float, std: float | None = None, digits: int = 2, unit: str = "") -> str:
    if mean is None or (isinstance(mean, float) and np.isnan(mean)):
        return "n/a"
    s = f"{mean:.{digits}f}"
    if std is not None and np.isfinite(std):
        s += f" ± {std:.{digits}f}"
    return s + (f" {unit}" if unit else "")


def _ci(row: dict[str, Any], key: str) -> str:
    lo, hi = row.get(f"{key}_ci_low", float("nan")), row.get(f"{key}_ci_high", float("nan"))
    return "" if not np.isfinite(lo) else f" [95 % CI {lo:.1f}, {hi:.1f}]"


def _less(pct: float) -> str:
    """``9.3 % less`` for a saving, ``14.5 % more`` for a loss."""
    if pct is None or not np.isfinite(pct):
        return "n/a"
    return f"{pct:.1f} % less" if pct >= 0 else f"{-pct:.1f} % more"


def _words(diff: float, lo: float, hi: float, unit: str = "", digits: int = 1,
           words: tuple[str, str] = ("less", "more"), ci: str = "95 % CI ") -> str:
    """A paired difference ``x - Krauss`` (with its interval) in words, never a sign:
    ``0.0090 L/s less [95 % CI 0.0078, 0.0102]`` or ``2.4 pp more [95 % CI 1.3, 3.5]``; the
    interval is of the amount named (``words``: what a negative and a positive difference
    are)."""
    if diff is None or not np.isfinite(diff):
        return "n/a"
    u = f" {unit}" if unit else ""
    if diff <= 0:
        a, b, word = -hi, -lo, words[0]
    else:
        a, b, word = lo, hi, words[1]
    amount = f"{abs(diff):.{digits}f}{u} {word}"
    if lo is None or not np.isfinite(lo):
        return amount
    return f"{amount} [{ci}{a:.{digits}f}, {b:.{digits}f}]"


def _k(steps: float) -> str:
    return f"{steps / 1000:.0f}k"


def clip(text: str, limit: int = 240) -> str:
    """``text`` if it is at most ``limit`` characters, else its first clauses (split at
    ``; ``) that fit, with `` ...`` (the whole text is in the row's section)."""
    if len(text) <= limit:
        return text
    out = ""
    for part in text.split("; "):
        cand = f"{out}; {part}" if out else part
        if len(cand) > limit - 4:
            break
        out = cand
    return (out or text[:limit - 4].rsplit(" ", 1)[0]) + " ..."


_LABELS = {k: v.name for k, v in METHODS.items()}
"""The controllers' display names, as every figure names them (pipeline/style.py)."""


_ORDER = METHOD_ORDER


def _finite(r: dict[str, Any] | None, key: str) -> bool:
    return bool(r) and key in r and r[key] is not None and np.isfinite(r[key])


def _change(r: dict[str, Any], key: str) -> str:
    """``2.1 % less [95 % CI 0.3, 3.9]`` or ``1.7 % more [95 % CI 0.6, 2.7]`` of a reduction
    column (the interval is of the saving, or of the increase)."""
    pct, lo, hi = r[key], r.get(f"{key}_ci_low"), r.get(f"{key}_ci_high")
    if pct >= 0 or lo is None or not np.isfinite(lo):
        return _less(pct) + _ci(r, key)
    return f"{-pct:.1f} % more [95 % CI {-hi:.1f}, {-lo:.1f}]"


def vs_krauss(r: dict[str, Any] | pd.Series, key: str) -> str:
    """A comparison column (positive = better) of one summary row in words, with its
    interval: ``2.1 % less [95 % CI -3.8, 7.6]``; what the notebooks' sentences use."""
    return _change(dict(r), key)


def _methods(ctx: Context) -> list[tuple[str, dict[str, Any]]]:
    """(method, summary row) of every method but Krauss, in the report's order."""
    out = []
    for m in _ORDER:
        r = ctx.method("evaluation_summary", m)
        if r is not None:
            out.append((m, r))
    return out


def _per_method(ctx: Context, key: str) -> list[str]:
    """``Dyna-Q 4.7 % more [...]`` for every method with a finite ``key``, in order."""
    return [f"{_LABELS[m]} {_change(r, key)}" for m, r in _methods(ctx) if _finite(r, key)]


COLUMNS: dict[str, str] = {
    "method": "controller", "n": "episodes", "run": "run", "episodes": "episodes",
    "reward_mean": "reward (mean)", "fuel_mean": "episode fuel (L, mean)",
    "fuel_reduction_pct_mean": "per-episode fuel: reduction vs Krauss (%, mean)",
    "steps_mean": "episode steps (mean)", "timed_out_mean": "timed-out share",
    "dfuel_mean": "episode fuel saved: reduction vs Krauss (L)",
    "dfuel_length_mean": "of which length (L)", "dfuel_rate_mean": "of which rate (L)",
    "stand_three_mean": "standing before drop (steps)",
    "stand_two_mean": "standing past drop (steps)", "tts_vehh_mean": "total time spent (veh h)",
    **{k: v for key, label in COMPARISONS.items()
       for k, v in ((key, label), (f"{key}_ci_low", f"{label}: 95 % CI low"),
                    (f"{key}_ci_high", f"{label}: 95 % CI high"))},
    "inflow": "demand (veh/h)", "timeout_free_step": "timeout-free from (step)",
    "final_timeout_share": "timed-out share, last tenth",
}
"""Readable names (with units) of the result tables' columns, for the notebooks' tables; the
comparisons with Krauss carry the shared headers of
:data:`replication.pipeline.style.COMPARISONS` (positive = better)."""

NEGATED: frozenset[str] = frozenset({"dfuel_mean", "dfuel_length_mean", "dfuel_rate_mean"})
"""Columns stored as ``x - Krauss`` (positive = worse) that :func:`readable` shows negated,
as savings, so that every table a reader sees has one sign convention."""


def readable(df: pd.DataFrame, digits: int = 2) -> pd.DataFrame:
    """``df`` rounded, with :data:`COLUMNS`' names and the controllers' display names; the
    columns of :data:`NEGATED` as savings (positive = better)."""
    out = df.round(digits)
    for col in NEGATED & set(out.columns):
        out[col] = -out[col]
    if "method" in out:
        out = out.assign(method=[_LABELS.get(m, m) for m in out["method"]])
    return out.rename(columns=COLUMNS)
