"""Learning-curve analysis of training runs (Fig. 4): pure pandas/numpy, reads metrics only."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["learning_curve", "curves_over_seeds", "timeout_free_step", "line_marks_timeouts",
           "marked_timeout_free_step", "TIMEOUT_LINE"]

TIMEOUT_LINE = -3000.0
"""Sec. 4.4: episode rewards below -3000 mean the platoon timed out."""


def learning_curve(metrics: pd.DataFrame, grid: np.ndarray, window: int = 10) -> np.ndarray:
    """Episode reward against training steps, smoothed and sampled on a step grid.

    Args:
        metrics: per-episode metrics of one run (columns ``step``, ``reward``).
        grid: training steps to sample at, shape (G,).
        window: episodes in the trailing rolling mean.

    Returns:
        The rolling-mean reward of the last episode finished at or before each grid step,
        shape (G,); nan before the first episode ends.
    """
    m = metrics.sort_values("step")
    smooth = m["reward"].rolling(window, min_periods=1).mean().to_numpy()
    steps = m["step"].to_numpy()
    idx = np.searchsorted(steps, grid, side="right") - 1
    out = np.where(idx >= 0, smooth[np.clip(idx, 0, None)], np.nan)
    return out.astype(np.float64)


def curves_over_seeds(runs: Sequence[pd.DataFrame], total_steps: int, points: int = 200,
                      window: int = 10) -> pd.DataFrame:
    """Mean and spread over seeds of the learning curves of one method.

    Args:
        runs: per-episode metrics of each seed.
        total_steps: the training budget, steps.
        points: grid points.
        window: episodes in the rolling mean.

    Returns:
        Columns step, mean, std, min, max, n (seeds with a value at that step).
    """
    grid = np.linspace(total_steps / points, total_steps, points)
    curves = np.vstack([learning_curve(m, grid, window) for m in runs])
    import warnings

    with np.errstate(all="ignore"), warnings.catch_warnings():
        # a grid point no seed has reached yet is NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        return pd.DataFrame({"step": grid, "mean": np.nanmean(curves, axis=0),
                             "std": np.nanstd(curves, axis=0),
                             "min": np.nanmin(curves, axis=0),
                             "max": np.nanmax(curves, axis=0),
                             "n": np.isfinite(curves).sum(axis=0)})


def line_marks_timeouts(metrics: pd.DataFrame, line: float = TIMEOUT_LINE) -> bool:
    """Whether the reward ``line`` tells this run's timeouts from its arrivals.

    True when every timed-out episode's reward is at or below ``line`` and every arriving
    episode's reward above it (Sec. 4.4's reading of Fig. 4). A smaller timeout penalty
    puts timeouts above the line; ``fuel_mode="vehicles"`` puts arrivals below it; then
    :func:`timeout_free_step` measures the reward's scale, not timeouts.

    Args:
        metrics: one row per episode with columns ``reward`` and ``timed_out``.
        line: the reward line.
    """
    timed_out = metrics["timed_out"].astype(bool).to_numpy()
    reward = metrics["reward"].to_numpy(dtype=float)
    return bool(np.all(reward[timed_out] <= line) and np.all(reward[~timed_out] > line))


def timeout_free_step(metrics: pd.DataFrame, window: int = 10,
                      line: float = TIMEOUT_LINE) -> float:
    """The training step from which the rolling-mean episode reward stays above ``line``.

    Returns:
        The step at the end of the first episode after which the ``window``-episode rolling
        mean reward never falls to ``line`` or below again; nan if it never gets there.
    """
    m = metrics.sort_values("step")
    smooth = m["reward"].rolling(window, min_periods=1).mean().to_numpy()
    bad = np.flatnonzero(smooth <= line)
    if bad.size == 0:
        return float(m["step"].iloc[0]) if len(m) else float("nan")
    last_bad = int(bad[-1])
    if last_bad + 1 >= len(m):
        return float("nan")
    return float(m["step"].iloc[last_bad + 1])


def marked_timeout_free_step(metrics: pd.DataFrame, window: int = 10,
                             line: float = TIMEOUT_LINE) -> tuple[float, bool]:
    """:func:`timeout_free_step` where ``line`` marks the run's timeouts, and whether it does.

    Returns:
        (step, marks): the timeout-free step (nan if it never gets there, and nan where the
        line does not split the timed-out episodes from the arrivals) and
        :func:`line_marks_timeouts`.
    """
    marks = line_marks_timeouts(metrics, line)
    return (timeout_free_step(metrics, window, line) if marks else float("nan")), marks
