"""The studies' summary statistics over seeds: the bootstrap interval of a mean and the rank
trend of a run metric with a variant's field (``trend.csv``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["bootstrap_ci", "rank_trend", "TREND_COLUMNS"]


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 10_000,
                 seed: int = 0) -> tuple[float, float, float]:
    """Mean and percentile bootstrap interval of the mean over the finite ``values``.

    Returns:
        ``(mean, low, high)``; all nan without finite values, ``low == high == mean`` with
        one value.
    """
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return (math.nan, math.nan, math.nan)
    mean = float(x.mean())
    if x.size == 1:
        return (mean, mean, mean)
    rng = np.random.default_rng(seed)
    boots = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    return (mean, float(np.quantile(boots, alpha)), float(np.quantile(boots, 1.0 - alpha)))


TREND_COLUMNS = ["x", "metric", "runs", "levels", "rho", "ci_low", "ci_high"]
"""Columns of ``trend.csv``: the x field, the run metric, finished runs with a finite value,
distinct x values, Spearman's rank correlation and its 95 % bootstrap interval."""


def _spearman(rx: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of ranks ``rx`` with ``y`` (average ranks for ties,
    ``scipy.stats.rankdata``); nan if either is constant."""
    from scipy.stats import rankdata

    ry = rankdata(y)
    if rx.std() == 0 or ry.std() == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])


def rank_trend(per_run: pd.DataFrame, x: str, metric: str = "last_timeout_step",
               n_boot: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """Does ``metric`` fall or rise with ``x`` (e.g. the last timeout with N)?

    Spearman's rank correlation between ``x`` and ``metric`` over the runs, with a 95 %
    bootstrap interval that resamples the seeds within each value of ``x`` (the design's
    levels stay; seeded).

    Args:
        per_run: one row per finished run (``runs.csv``), with columns ``x`` and ``metric``.
        x: the column the variants differ in.
        metric: the run metric.

    Returns:
        A row of :data:`TREND_COLUMNS`; rho and interval nan with fewer than 3 levels.
    """
    d = per_run[[x, metric]].astype(float).dropna()
    levels = sorted(d[x].unique())
    row = {"x": x, "metric": metric, "runs": len(d), "levels": len(levels),
           "rho": math.nan, "ci_low": math.nan, "ci_high": math.nan}
    if len(levels) < 3:
        return row
    from scipy.stats import rankdata

    row["rho"] = _spearman(rankdata(d[x].to_numpy()), d[metric].to_numpy())
    groups = [d.loc[d[x] == v, metric].to_numpy() for v in levels]
    # the resampled design keeps every level's size, so its x ranks are fixed
    rx = rankdata(np.repeat(levels, [g.size for g in groups]))
    rng = np.random.default_rng(seed)
    boots = np.empty(n_boot)
    for b in range(n_boot):
        ys = [g[rng.integers(0, g.size, g.size)] for g in groups]
        boots[b] = _spearman(rx, np.concatenate(ys))
    boots = boots[np.isfinite(boots)]
    if boots.size:
        row["ci_low"], row["ci_high"] = (float(np.quantile(boots, 0.025)),
                                         float(np.quantile(boots, 0.975)))
    return row
