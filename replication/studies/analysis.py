"""Learning-curve analysis of training runs (Fig. 4): pure pandas/numpy, reads metrics only."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["learning_curve", "curves_over_seeds", "timeout_free_step", "line_marks_timeouts",
           "marked_timeout_free_step", "TIMEOUT_LINE", "last_timeout_step", "timeout_count",
           "timeout_share_curve", "timeout_share_auc"]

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


def last_timeout_step(metrics: pd.DataFrame) -> float:
    """The real step at the end of the last timed-out episode (0 if none timed out): from
    there on every training episode arrives, whatever the reward.

    Args:
        metrics: one row per episode with columns ``step`` and ``timed_out``.
    """
    timed_out = metrics["timed_out"].astype(bool)
    return float(metrics.loc[timed_out, "step"].max()) if timed_out.any() else 0.0


def timeout_count(metrics: pd.DataFrame) -> int:
    """The number of timed-out training episodes of a run.

    Args:
        metrics: one row per episode with a column ``timed_out``.
    """
    return int(metrics["timed_out"].astype(bool).sum())


def _rolling_share(metrics: pd.DataFrame, window: int) -> tuple[np.ndarray, np.ndarray]:
    m = metrics.sort_values("step")
    share = m["timed_out"].astype(float).rolling(window, min_periods=1).mean().to_numpy()
    return m["step"].to_numpy(dtype=np.float64), share


def timeout_share_curve(metrics: pd.DataFrame, grid: np.ndarray, window: int = 10
                        ) -> np.ndarray:
    """The timed-out share of the last ``window`` training episodes against real steps.

    Args:
        metrics: one run's per-episode metrics (columns ``step``, ``timed_out``).
        grid: real steps to sample at, shape (G,).
        window: episodes in the trailing share.

    Returns:
        The share after the last episode finished at or before each grid step, shape (G,);
        nan before the first episode ends.
    """
    steps, share = _rolling_share(metrics, window)
    idx = np.searchsorted(steps, grid, side="right") - 1
    return np.where(idx >= 0, share[np.clip(idx, 0, None)], np.nan).astype(np.float64)


def timeout_share_auc(metrics: pd.DataFrame, budget: float, window: int = 10) -> float:
    """Area under the timed-out-share curve over the budget, divided by the budget.

    The curve is :func:`timeout_share_curve` (the share of the last ``window`` episodes that
    timed out, a step function of real steps that changes at each episode end), integrated
    exactly from step 0 to ``budget``; before the first episode ends it takes the first
    episode's value. Divided by the budget it is the mean timed-out share over training: 0
    for a run that never times out, 1 for one that always does; unlike the last timeout it
    counts every timeout and how long the share stays up (a relapse raises it).

    Args:
        metrics: one run's per-episode metrics (columns ``step``, ``timed_out``).
        budget: the run's real steps (the integral's upper end), > 0.
        window: episodes in the trailing share.

    Returns:
        The normalised area in [0, 1]; nan for a run without episodes.
    """
    if budget <= 0:
        raise ValueError(f"budget must be > 0, got {budget!r}")
    steps, share = _rolling_share(metrics, window)
    keep = steps <= budget
    steps, share = steps[keep], share[keep]
    if steps.size == 0:
        return float("nan")
    # share[i] holds from episode i's end to the next one's (the last one's to the budget)
    held = np.diff(np.concatenate([steps, [float(budget)]]))
    area = share[0] * steps[0] + float(np.sum(share * held))
    return float(area / budget)
