"""How the report writes numbers: means with spreads, intervals, savings, changes against
Krauss, the controllers' display names and order, clipped cells; and the readable column
names of the notebooks' tables. Shared by every family of rows and by the rendering.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from replication.pipeline.report.base import Context
from replication.pipeline.style import METHOD_ORDER, METHODS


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
    "fuel_reduction_of_means_pct": "fuel saved vs Krauss (%)",
    "fuel_reduction_of_means_pct_ci_low": "fuel saved: 95 % CI low",
    "fuel_reduction_of_means_pct_ci_high": "fuel saved: 95 % CI high",
    "fuel_reduction_pct_mean": "per-episode fuel saved (%, mean)",
    "steps_mean": "episode steps (mean)", "timed_out_mean": "timed-out share",
    "dfuel_mean": "fuel - Krauss (L)", "dfuel_length_mean": "of which length (L)",
    "dfuel_rate_mean": "of which rate (L)", "stand_three_mean": "standing before drop (steps)",
    "stand_two_mean": "standing past drop (steps)", "tts_vehh_mean": "total time spent (veh h)",
    "tts_vehh_reduction_pct": "time saved vs Krauss (%)",
    "tts_vehh_reduction_pct_ci_low": "time saved: 95 % CI low",
    "tts_vehh_reduction_pct_ci_high": "time saved: 95 % CI high",
    "fuel_all_L_reduction_pct": "road fuel saved (%)",
    "fuel_all_L_reduction_pct_ci_low": "road fuel saved: CI low",
    "fuel_all_L_reduction_pct_ci_high": "road fuel saved: CI high",
    "fuel_all_backlog_L_reduction_pct": "road fuel with backlog saved (%)",
    "kv_window_L_reduction_pct": "road k(v) fuel saved (%)",
    "discharged_diff": "discharged - Krauss (veh)",
    "discharged_diff_ci_low": "discharged: CI low",
    "discharged_diff_ci_high": "discharged: CI high",
    "inflow": "demand (veh/h)", "timeout_free_step": "timeout-free from (step)",
    "final_timeout_share": "timed-out share, last tenth",
}
"""Readable names (with units) of the result tables' columns, for the notebooks' tables."""


def readable(df: pd.DataFrame, digits: int = 2) -> pd.DataFrame:
    """``df`` rounded, with :data:`COLUMNS`' names and the controllers' display names."""
    out = df.round(digits)
    if "method" in out:
        out = out.assign(method=[_LABELS.get(m, m) for m in out["method"]])
    return out.rename(columns=COLUMNS)
