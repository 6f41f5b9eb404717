"""Paired intervals of the evaluation: the fuel reduction's two definitions and the mean
difference, each with a paired percentile bootstrap over the held-out states
(``scipy.stats.bootstrap``). Re-exported by :mod:`replication.studies.evaluation`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["reduction_intervals"]


def _reduction_of_means(fuel: np.ndarray, base: np.ndarray, axis: int = -1) -> np.ndarray:
    """``100 * (1 - mean(fuel) / mean(base))``: the paper's 1 - 395.60 / 440.12 = 10.11 %."""
    return 100.0 * (1.0 - np.mean(fuel, axis=axis) / np.mean(base, axis=axis))


def _mean_of_reductions(fuel: np.ndarray, base: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean over episodes of each episode's own ``100 * (base - fuel) / base``."""
    return np.mean(100.0 * (base - fuel) / base, axis=axis)


def _mean_difference(x: np.ndarray, base: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean over pairs of ``x - base``."""
    return np.mean(x - base, axis=axis)


def _bootstrap(stat: Callable, x: np.ndarray, base: np.ndarray, confidence: float,
               seed: int) -> tuple[float, float, float]:
    """The statistic and its paired percentile bootstrap interval (9999 resamples)."""
    from scipy.stats import bootstrap

    value = float(stat(x, base))
    if x.size < 2 or np.allclose(x, base):
        return value, value, value
    res = bootstrap((x, base), stat, paired=True, vectorized=True, confidence_level=confidence,
                    method="percentile", rng=np.random.default_rng(seed))
    return value, float(res.confidence_interval.low), float(res.confidence_interval.high)


def reduction_intervals(fuel: np.ndarray, base: np.ndarray, confidence: float = 0.95,
                        seed: int = 0) -> dict[str, float]:
    """Both definitions of the fuel reduction with paired bootstrap confidence intervals.

    Each policy-episode is paired with the baseline episode that starts from the same
    warm-up state; the pairs are resampled together (``scipy.stats.bootstrap``, percentile
    method, 9999 resamples, seeded) so the interval reflects the spread over evaluation
    episodes and training seeds (docs/assumptions.md, A16).

    Args:
        fuel: shape (n,), the controller's fuel per episode.
        base: shape (n,), the baseline's fuel on the same episodes.
        confidence: the interval's confidence level.
        seed: seed of the bootstrap's generator.

    Returns:
        ``of_means``, ``of_means_ci_low``, ``of_means_ci_high``, ``mean_of``,
        ``mean_of_ci_low``, ``mean_of_ci_high`` in %.
    """
    fuel, base = np.asarray(fuel, dtype=float), np.asarray(base, dtype=float)
    out: dict[str, float] = {}
    for key, stat in (("of_means", _reduction_of_means), ("mean_of", _mean_of_reductions)):
        out[key], out[f"{key}_ci_low"], out[f"{key}_ci_high"] = _bootstrap(
            stat, fuel, base, confidence, seed)
    return out
