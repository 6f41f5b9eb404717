"""The last timeout as a time-to-event (issue 36): censoring, Kaplan-Meier, log-rank.

"Real steps until the last timeout" of a training run is the time until the run stops timing
out; a run still timing out in the last tenth of its budget has not been seen to stop and is
censored at the budget (:func:`censor`, :data:`replication.studies.plan.CENSOR_TAIL`). The
estimates come from statsmodels' ``statsmodels.duration`` (the Kaplan-Meier estimate and its
Greenwood standard error, ``SurvfuncRight``; the median's interval; the log-rank test,
``survdiff``), with the band of the exponential Greenwood (log-log) form; :func:`logrank`
adds the sign (observed minus expected events of arm a) that a one-sided reading needs, and a
test checks that statsmodels' statistic is the hand-written one. (lifelines, the first
choice, pins pandas below 3; docs/assumptions.md A-36.)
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
    from statsmodels.duration.survfunc import SurvfuncRight

    return SurvfuncRight(time, event.astype(float))


def _band(S: np.ndarray, se: np.ndarray, z: float = 1.959963984540054
          ) -> tuple[np.ndarray, np.ndarray]:
    """The exponential Greenwood (log-log) 95 % band of a Kaplan-Meier curve ``S`` with
    Greenwood standard errors ``se``: ``S ** exp(+-z sqrt(V))``, ``V = (se / S)^2 /
    log(S)^2``; where ``S`` is 0 or 1 the band is ``S``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.sqrt((se / S) ** 2 / np.log(S) ** 2)
        lo, hi = S ** np.exp(z * v), S ** np.exp(-z * v)
    inner = (S > 0) & (S < 1) & np.isfinite(v)
    return np.where(inner, lo, S), np.where(inner, hi, S)


def kaplan_meier(time: Sequence[float], event: Sequence[bool], label: str = "") -> pd.DataFrame:
    """The Kaplan-Meier curve of "still timing out" with its 95 % band (statsmodels' estimate,
    the log-log band of :func:`_band`): step 0 and one row per distinct stopping time
    (columns :data:`KM_COLUMNS`; ``at_risk`` the runs still timing out just before it)."""
    t, e = np.asarray(time, dtype=float), np.asarray(event, dtype=bool)
    if t.size == 0 or not e.any():
        return pd.DataFrame({"variant": label, "step": [0.0], "still_timing_out": [1.0],
                             "ci_low": [1.0], "ci_high": [1.0], "at_risk": [t.size]},
                            columns=KM_COLUMNS) if t.size else pd.DataFrame(columns=KM_COLUMNS)
    k = _fitter(t, e)
    S, se = np.asarray(k.surv_prob, dtype=float), np.asarray(k.surv_prob_se, dtype=float)
    lo, hi = _band(S, se)
    return pd.DataFrame({"variant": label,
                         "step": np.r_[0.0, np.asarray(k.surv_times, dtype=float)],
                         "still_timing_out": np.r_[1.0, S], "ci_low": np.r_[1.0, lo],
                         "ci_high": np.r_[1.0, hi],
                         "at_risk": np.r_[t.size, np.asarray(k.n_risk)].astype(int)},
                        columns=KM_COLUMNS)


def median_ci(time: Sequence[float], event: Sequence[bool]) -> tuple[float, float, float]:
    """Median time to the last timeout, the first time the Kaplan-Meier curve reaches one
    half, with its 95 % interval (statsmodels' ``quantile_ci``, log-log); inf where it does
    not within the budget (more than half the runs censored)."""
    t, e = np.asarray(time, dtype=float), np.asarray(event, dtype=bool)
    if t.size == 0:
        return (math.nan, math.nan, math.nan)
    if not e.any():
        return (math.inf, math.inf, math.inf)
    k = _fitter(t, e)
    S = np.asarray(k.surv_prob, dtype=float)
    reached = np.flatnonzero(S <= 0.5)
    med = float(np.asarray(k.surv_times)[reached[0]]) if reached.size else math.inf
    with np.errstate(divide="ignore", invalid="ignore"):  # log(-log S) at S = 0 or 1: NaN
        lo, hi = k.quantile_ci(0.5)
    return (med, float(lo), float(hi))


@dataclass(frozen=True)
class LogRank:
    """The log-rank test of two arms (:func:`logrank`)."""

    statistic: float
    """The chi-square statistic, ``(O - E)^2 / V`` (one degree of freedom; statsmodels'
    ``survdiff``)."""
    p: float
    """Two-sided p (chi-square)."""
    observed_minus_expected: float
    """Events of arm a minus those expected under the null: positive, arm a stops timing out
    sooner."""
    p_one_sided: float
    """One-sided p of "arm a stops sooner": the normal tail of ``(O - E) / sqrt(V)``."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def logrank(ta: Sequence[float], ea: Sequence[bool], tb: Sequence[float], eb: Sequence[bool]
            ) -> LogRank:
    """The log-rank test of arm a against arm b (statsmodels' ``survdiff``), with the sign
    of arm a's observed minus expected events and the one-sided p it gives."""
    from scipy.stats import norm
    from statsmodels.duration.survfunc import survdiff

    ta, tb = np.asarray(ta, dtype=float), np.asarray(tb, dtype=float)
    ea, eb = np.asarray(ea, dtype=bool), np.asarray(eb, dtype=bool)
    if ta.size == 0 or tb.size == 0 or not (ea.any() or eb.any()):
        return LogRank(math.nan, math.nan, math.nan, math.nan)
    stat, p = survdiff(np.r_[ta, tb], np.r_[ea, eb].astype(float),
                       np.r_[np.zeros(ta.size), np.ones(tb.size)])
    o_e, var = observed_minus_expected(ta, ea, tb, eb)
    z = o_e / math.sqrt(var) if var > 0 else math.nan
    return LogRank(float(stat), float(p), o_e,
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
