"""The last timeout as a time-to-event (issue 36): censoring, Kaplan-Meier, log-rank.

"Real steps until the last timeout" of a training run is the time until the run stops timing
out; a run still timing out in the last tenth of its budget has not been seen to stop and is
censored at the budget (:func:`censor`, :data:`replication.studies.plan.CENSOR_TAIL`). The
estimates come from lifelines (Kaplan-Meier with Greenwood's exponential bands, the median
with its interval, the log-rank test); :func:`logrank` adds the sign (observed minus expected
events of arm a) that a one-sided reading needs, and a test checks that its statistic is
lifelines'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from replication.studies.plan import CENSOR_TAIL

__all__ = ["censor", "censored_values", "kaplan_meier", "median_ci", "LogRank", "logrank",
           "KM_COLUMNS"]

KM_COLUMNS = ["variant", "step", "still_timing_out", "ci_low", "ci_high", "at_risk"]
"""Columns of a Kaplan-Meier table (:func:`kaplan_meier`): the share of runs that have not
yet stopped timing out at each step, with its 95 % band and the runs at risk."""


def censor(last_timeout: Sequence[float], budget: Sequence[float] | float,
           tail: float = CENSOR_TAIL) -> tuple[np.ndarray, np.ndarray]:
    """Times and event flags of the time-to-event "steps until the last timeout".

    Args:
        last_timeout: each run's ``last_timeout_step`` (0: no episode timed out), shape (n,).
        budget: each run's real steps (or one for all).
        tail: the share of the budget at its end in which a timeout censors the run.

    Returns:
        ``(time, event)``: ``time`` the last timeout, or the budget where it falls after
        ``(1 - tail) * budget`` (then ``event`` False: the run has not been seen to stop).
    """
    t = np.asarray(last_timeout, dtype=np.float64).ravel()
    b = np.broadcast_to(np.asarray(budget, dtype=np.float64), t.shape)
    event = t <= (1.0 - tail) * b
    return np.where(event, t, b), event


def censored_values(df: pd.DataFrame, metric: str = "last_timeout_step") -> np.ndarray:
    """A ``runs.csv`` table's censored times (:func:`censor` with its ``steps`` column)."""
    return censor(df[metric].to_numpy(dtype=float), df["steps"].to_numpy(dtype=float))[0]


def _fitter(time: np.ndarray, event: np.ndarray):  # noqa: ANN202
    from lifelines import KaplanMeierFitter

    return KaplanMeierFitter(alpha=0.05).fit(time, event_observed=event)


def kaplan_meier(time: Sequence[float], event: Sequence[bool], label: str = "") -> pd.DataFrame:
    """The Kaplan-Meier curve of "still timing out" with its 95 % band (lifelines), one row per
    step of the timeline (columns :data:`KM_COLUMNS`)."""
    t, e = np.asarray(time, dtype=float), np.asarray(event, dtype=bool)
    if t.size == 0:
        return pd.DataFrame(columns=KM_COLUMNS)
    k = _fitter(t, e)
    sf = k.survival_function_.iloc[:, 0]
    ci = k.confidence_interval_survival_function_
    at_risk = k.event_table["at_risk"].reindex(sf.index).fillna(0)
    return pd.DataFrame({"variant": label, "step": sf.index.to_numpy(dtype=float),
                         "still_timing_out": sf.to_numpy(), "ci_low": ci.iloc[:, 0].to_numpy(),
                         "ci_high": ci.iloc[:, 1].to_numpy(),
                         "at_risk": at_risk.to_numpy(dtype=int)}, columns=KM_COLUMNS)


def median_ci(time: Sequence[float], event: Sequence[bool]) -> tuple[float, float, float]:
    """Median time to the last timeout with its 95 % interval (lifelines: where the
    Kaplan-Meier curve and its band cross one half); inf where it does not within the
    budget (more than half the runs censored)."""
    from lifelines.utils import median_survival_times

    t, e = np.asarray(time, dtype=float), np.asarray(event, dtype=bool)
    if t.size == 0:
        return (math.nan, math.nan, math.nan)
    k = _fitter(t, e)
    ci = median_survival_times(k.confidence_interval_)
    return (float(k.median_survival_time_), float(ci.iloc[0, 0]), float(ci.iloc[0, 1]))


@dataclass(frozen=True)
class LogRank:
    """The log-rank test of two arms (:func:`logrank`)."""

    statistic: float
    """lifelines' chi-square statistic, ``(O - E)^2 / V`` (one degree of freedom)."""
    p: float
    """Two-sided p (lifelines, chi-square)."""
    observed_minus_expected: float
    """Events of arm a minus those expected under the null: positive, arm a stops timing out
    sooner."""
    p_one_sided: float
    """One-sided p of "arm a stops sooner": the normal tail of ``(O - E) / sqrt(V)``."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def logrank(ta: Sequence[float], ea: Sequence[bool], tb: Sequence[float], eb: Sequence[bool]
            ) -> LogRank:
    """The log-rank test of arm a against arm b (lifelines' ``logrank_test``), with the sign
    of arm a's observed minus expected events and the one-sided p it gives."""
    from lifelines.statistics import logrank_test
    from scipy.stats import norm

    ta, tb = np.asarray(ta, dtype=float), np.asarray(tb, dtype=float)
    ea, eb = np.asarray(ea, dtype=bool), np.asarray(eb, dtype=bool)
    if ta.size == 0 or tb.size == 0 or not (ea.any() or eb.any()):
        return LogRank(math.nan, math.nan, math.nan, math.nan)
    res = logrank_test(ta, tb, event_observed_A=ea, event_observed_B=eb)
    o_e, var = observed_minus_expected(ta, ea, tb, eb)
    z = o_e / math.sqrt(var) if var > 0 else math.nan
    return LogRank(float(res.test_statistic), float(res.p_value), o_e,
                   float(norm.sf(z)) if np.isfinite(z) else math.nan)


def observed_minus_expected(ta: np.ndarray, ea: np.ndarray, tb: np.ndarray, eb: np.ndarray
                            ) -> tuple[float, float]:
    """Arm a's observed minus expected events over the distinct event times, and the
    hypergeometric variance (the log-rank's numerator and denominator)."""
    t = np.concatenate([ta, tb])
    e = np.concatenate([ea, eb])
    in_a = np.concatenate([np.ones(ta.size, bool), np.zeros(tb.size, bool)])
    o_e = var = 0.0
    for s in np.unique(t[e]):
        risk = t >= s
        n, n_a = int(risk.sum()), int((risk & in_a).sum())
        d = int(((t == s) & e).sum())
        d_a = int(((t == s) & e & in_a).sum())
        o_e += d_a - d * n_a / n
        if n > 1:
            var += d * (n_a / n) * (1 - n_a / n) * (n - d) / (n - 1)
    return float(o_e), float(var)
