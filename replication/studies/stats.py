"""Verdicts on training comparisons that hold at their sample size.

Every "faster" or "slower" of the training studies comes from here:

- :func:`compare`: an exact permutation test of the difference of means of two independent
  samples (all ``C(n_a + n_b, n_a)`` splits of the pooled runs enumerated, so its level holds
  at any n; a seeded Monte Carlo test beyond :data:`EXACT_LIMIT` splits), the effect (the
  difference of means) with a 95 % stratified bootstrap interval (each arm resampled within
  itself), the probability of improvement with its stratified bootstrap interval, and the
  smallest shift the design could have detected (:func:`min_detectable_shift`);
- :func:`trend`: Spearman's rank correlation with a permutation test (the metric permuted
  over the runs);
- :func:`holm`: the Holm correction over a family of comparisons
  (``statsmodels.stats.multitest.multipletests``);
- :func:`verdict`: **the verdict rule**, the one function the study summaries, the report's
  text and the tests use (:data:`VERDICT_RULE` states it in words);
- :func:`iqm_ci`: the interquartile mean with a bootstrap interval (the field's summary,
  Agarwal et al. 2021; the ``rliable`` package does not import beside pandas 3, whose
  ``deprecate_kwarg`` its dependency ``arch`` 7 calls with an old signature, so the same
  statistics come from scipy).

All metrics here are "lower is better" (the real step of the last timed-out episode, the
number of timed-out episodes, the area under the timed-out share): a negative difference of
``a`` against ``b`` means ``a`` learns faster. numpy, scipy and statsmodels only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from itertools import combinations

import numpy as np

__all__ = ["ALPHA", "CORRECTION", "TEST", "TREND_TEST", "EXACT_LIMIT", "N_BOOT",
           "VERDICT_RULE", "FASTER", "SLOWER", "WORDS", "LESS_STANDING", "MORE_STANDING",
           "Comparison", "verdict", "not_distinguishable",
           "permutation_p", "min_p", "min_detectable_shift", "diff_ci",
           "probability_of_improvement", "iqm", "iqm_ci", "compare", "trend", "holm",
           "apply_holm"]

ALPHA = 0.05
"""Family-wise level of every training verdict."""
CORRECTION = "holm"
"""The multiplicity correction over a family (``multipletests`` method name)."""
TEST = "exact permutation test of the difference of means"
"""The pairwise test, as the tables and the report name it."""
TREND_TEST = "permutation test of Spearman's rho"
"""The trend test, as the tables and the report name it."""
EXACT_LIMIT = 1_000_000
"""Splits of the pooled runs enumerated exactly (10 vs 10: 184 756); beyond, a seeded Monte
Carlo permutation test with :data:`N_PERM` resamples, p = (b + 1) / (R + 1)."""
N_PERM = 100_000
"""Resamples of a Monte Carlo permutation test (beyond :data:`EXACT_LIMIT`, and trends)."""
N_BOOT = 10_000
"""Bootstrap resamples of every interval (seeded)."""
FASTER, SLOWER = "faster", "slower"
WORDS = (FASTER, SLOWER)
"""What a negative and a positive effect are called, for learning speed."""
LESS_STANDING, MORE_STANDING = "stands less", "stands more"
"""The words of a standing comparison (higher share: more standing)."""

VERDICT_RULE = (f"'{FASTER}' ('{SLOWER}') only where the Holm-corrected p over the family "
                f"is below {ALPHA:g} and the difference of means (the rank correlation for a "
                f"trend) is negative (positive); otherwise 'not distinguishable at n = k'")
"""The verdict rule (:func:`verdict`) in words, for tables, docs and the report."""


def not_distinguishable(n_a: int, n_b: int | None = None) -> str:
    """``not distinguishable at n = 3`` (equal arms), ``... at n = 3 vs 5``, or, for a trend
    over ``n_a`` runs, ``... at n = 18`` (``n_b`` None)."""
    n = f"{n_a}" if n_b is None or n_b == n_a else f"{n_a} vs {n_b}"
    return f"not distinguishable at n = {n}"


def verdict(p_corrected: float, effect: float, n_a: int, n_b: int | None = None,
            alpha: float = ALPHA, words: tuple[str, str] = WORDS,
            min_effect: float = 0.0) -> str:
    """The verdict rule: :data:`FASTER`, :data:`SLOWER` or "not distinguishable at n = k".

    Args:
        p_corrected: the comparison's p-value after the family's correction (Holm).
        effect: difference of means of a lower-is-better metric, ``a - b`` (or a trend's rank
            correlation): negative means ``a`` learns faster.
        n_a, n_b: runs per arm (``n_b`` None for a trend over ``n_a`` runs).
        alpha: family-wise level.
        words: what a negative and a positive effect are called (other measures than
            learning speed, e.g. ``("stands less", "stands more")``).
        min_effect: the smallest effect worth a word beside the test (0: any), e.g. one
            percentage point of standing.
    """
    if (np.isfinite(p_corrected) and np.isfinite(effect) and p_corrected < alpha
            and abs(effect) >= min_effect):
        if effect < 0:
            return words[0]
        if effect > 0:
            return words[1]
    return not_distinguishable(n_a, n_b)


# --------------------------------------------------------------------------------------
# The exact permutation test and what it can detect
# --------------------------------------------------------------------------------------


def _finite(x: Sequence[float]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


@lru_cache(maxsize=16)
def _splits(n_a: int, n_b: int) -> tuple[np.ndarray, np.ndarray]:
    """Every way to pick ``n_a`` of the ``n_a + n_b`` pooled runs: an index array
    (C, n_a) and, per split, how many of the picked runs come from arm a, shape (C,)."""
    idx = np.fromiter((i for c in combinations(range(n_a + n_b), n_a) for i in c),
                      dtype=np.int32).reshape(-1, n_a)
    idx.setflags(write=False)
    k = (idx < n_a).sum(axis=1)
    k.setflags(write=False)
    return idx, k


def _two_sided(null: np.ndarray, observed: float, adjust: int = 0, scale: float = 0.0
               ) -> float:
    """scipy.stats.permutation_test's two-sided p from a null distribution; ``adjust`` 1 for
    a Monte Carlo null (the observed split counted). Float ties: scipy's tolerance, 100
    machine epsilons relative to the observed value or to ``scale`` (the data's magnitude,
    so that an observed 0 still matches its rounding-level twins)."""
    gamma = max(abs(observed), scale) * np.finfo(np.float64).eps * 100
    less = (np.count_nonzero(null <= observed + gamma) + adjust) / (null.size + adjust)
    greater = (np.count_nonzero(null >= observed - gamma) + adjust) / (null.size + adjust)
    return float(min(1.0, 2.0 * min(less, greater)))


def _exact(a: np.ndarray, b: np.ndarray) -> bool:
    return math.comb(a.size + b.size, a.size) <= EXACT_LIMIT


def _null_sums(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the picked runs' values (C,) and picked runs from a (C,), every split."""
    idx, k = _splits(a.size, b.size)
    return np.concatenate([a, b])[idx].sum(axis=1), k


def _mean_diff_from_sums(s: np.ndarray, total: float, n_a: int, n_b: int) -> np.ndarray:
    return s / n_a - (total - s) / n_b


def permutation_p(a: Sequence[float], b: Sequence[float], seed: int = 0) -> float:
    """Two-sided p of the difference of means, exact over every split of the pooled runs.

    The same value as ``scipy.stats.permutation_test(..., permutation_type="independent",
    n_resamples=np.inf)`` (tested), computed from the splits' sums so that 10 vs 10 (184 756
    splits) takes milliseconds. Beyond :data:`EXACT_LIMIT` splits: scipy's seeded Monte
    Carlo test with :data:`N_PERM` resamples.

    Args:
        a, b: the arms' run values (non-finite ones dropped), shapes (n_a,), (n_b,).

    Returns:
        The p-value; nan if an arm has no finite value.
    """
    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return math.nan
    if not _exact(a, b):
        from scipy.stats import permutation_test

        res = permutation_test((a, b), _diff_stat, permutation_type="independent",
                               vectorized=True, n_resamples=N_PERM, alternative="two-sided",
                               rng=np.random.default_rng(seed))
        return float(res.pvalue)
    s, _ = _null_sums(a, b)
    total = float(a.sum() + b.sum())
    null = _mean_diff_from_sums(s, total, a.size, b.size)
    observed = float(_mean_diff_from_sums(a.sum(), total, a.size, b.size))
    return _two_sided(null, observed, scale=_scale(a, b))


def _scale(a: np.ndarray, b: np.ndarray) -> float:
    return float(max(np.abs(a).max(), np.abs(b).max()))


def _diff_stat(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def min_p(n_a: int, n_b: int) -> float:
    """The smallest two-sided p an exact two-sample permutation (or rank) test can give at
    ``n_a`` vs ``n_b`` runs: complete separation, ``2 / C(n_a + n_b, n_a)`` (3 vs 3: 0.1)."""
    return min(1.0, 2.0 / math.comb(n_a + n_b, n_a))


def min_detectable_shift(a: Sequence[float], b: Sequence[float], level: float = ALPHA,
                         sign: float = 1.0, rel_tol: float = 1e-4) -> float:
    """The smallest shift of the means that the exact test at this n could call at ``level``.

    The observed spread is kept: each arm is centred on its mean (residuals ``a - mean(a)``,
    ``b - mean(b)``), arm a is shifted by ``d`` (in the direction ``sign``) and the exact
    two-sided p of :func:`permutation_p` computed; the result is the smallest ``d >= 0`` with
    p below ``level``, found by bisection (p falls as the arms separate). Where even complete
    separation cannot reach ``level`` (:func:`min_p` >= level, e.g. 3 vs 3 at 0.05), no shift
    can: ``inf``.

    Args:
        a, b: the arms' run values, shapes (n_a,), (n_b,).
        level: the p-value to reach (the family's level, or Holm's first step alpha / m).
        sign: +1 shifts a up, -1 down (the direction of the observed difference).
        rel_tol: bisection tolerance relative to the spread.

    Returns:
        The shift in the metric's unit; nan without finite values; inf where none reaches.
    """
    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return math.nan
    if min_p(a.size, b.size) >= level:
        return math.inf
    ra, rb = a - a.mean(), b - b.mean()
    sign = -1.0 if sign < 0 else 1.0
    if _exact(ra, rb):
        s0, k = _null_sums(ra, rb)

        def p_at(d: float) -> float:
            s = s0 + sign * d * k
            total = float(ra.sum() + rb.sum() + sign * d * ra.size)
            null = _mean_diff_from_sums(s, total, ra.size, rb.size)
            observed = _mean_diff_from_sums(float(ra.sum() + sign * d * ra.size), total,
                                            ra.size, rb.size)
            return _two_sided(null, float(observed), scale=_scale(ra + sign * d, rb))
    else:
        def p_at(d: float) -> float:
            return permutation_p(ra + sign * d, rb)
    spread = float(max(np.ptp(np.concatenate([ra, rb])), 1e-12))
    lo, hi = 0.0, 2.0 * spread + 1e-12  # beyond the sum of both ranges: complete separation
    while p_at(hi) >= level:  # ties can keep p up a little longer
        hi *= 2.0
        if hi > 1e6 * spread:
            return math.inf
    if p_at(lo) < level:
        return 0.0
    while hi - lo > rel_tol * spread:
        mid = 0.5 * (lo + hi)
        if p_at(mid) < level:
            hi = mid
        else:
            lo = mid
    return float(hi)


# --------------------------------------------------------------------------------------
# Intervals: stratified bootstrap (each arm resampled within itself)
# --------------------------------------------------------------------------------------


def _boot_idx(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    return rng.integers(0, n, size=(n_boot, n))


def diff_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95,
            n_boot: int = N_BOOT, seed: int = 0) -> tuple[float, float, float]:
    """Difference of means ``mean(a) - mean(b)`` with a stratified percentile bootstrap
    interval (each arm resampled with replacement within itself, seeded).

    At 3 runs an arm has only 10 distinct resamples, so the interval is narrower than the
    real uncertainty: it describes the effect, the test decides (:func:`verdict`).

    Returns:
        ``(effect, low, high)``; nan without finite values in an arm.
    """
    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    boots = (a[_boot_idx(rng, a.size, n_boot)].mean(axis=1)
             - b[_boot_idx(rng, b.size, n_boot)].mean(axis=1))
    q = (1.0 - level) / 2.0
    return (float(a.mean() - b.mean()), float(np.quantile(boots, q)),
            float(np.quantile(boots, 1.0 - q)))


def _poi(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """P(a run of a is lower than one of b) + half the ties, per row of (R, n) arrays."""
    lt = (a[:, :, None] < b[:, None, :]).mean(axis=(1, 2))
    eq = (a[:, :, None] == b[:, None, :]).mean(axis=(1, 2))
    return lt + 0.5 * eq


def probability_of_improvement(a: Sequence[float], b: Sequence[float], level: float = 0.95,
                               n_boot: int = N_BOOT, seed: int = 0
                               ) -> tuple[float, float, float]:
    """Probability that a run of ``a`` has a lower (better) value than a run of ``b`` (ties
    count half: the Mann-Whitney U / (n_a n_b)), with a stratified percentile bootstrap
    interval (Agarwal et al. 2021's "probability of improvement").

    Returns:
        ``(poi, low, high)``; nan without finite values in an arm.
    """
    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    boots = _poi(a[_boot_idx(rng, a.size, n_boot)], b[_boot_idx(rng, b.size, n_boot)])
    q = (1.0 - level) / 2.0
    return (float(_poi(a[None], b[None])[0]), float(np.quantile(boots, q)),
            float(np.quantile(boots, 1.0 - q)))


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: ``scipy.stats.trim_mean(x, 0.25)`` (rliable's definition; below 4
    runs nothing is trimmed, it is the mean)."""
    from scipy.stats import trim_mean

    v = _finite(x)
    return float(trim_mean(v, 0.25)) if v.size else math.nan


def iqm_ci(x: Sequence[float], level: float = 0.95, n_boot: int = N_BOOT, seed: int = 0
           ) -> tuple[float, float, float]:
    """Interquartile mean with a percentile bootstrap interval over the runs (seeded).

    Returns:
        ``(iqm, low, high)``; nan without finite values, ``low == high == iqm`` with one.
    """
    from scipy.stats import trim_mean

    v = _finite(x)
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    if v.size == 1:
        return (float(v[0]),) * 3
    rng = np.random.default_rng(seed)
    boots = trim_mean(v[_boot_idx(rng, v.size, n_boot)], 0.25, axis=1)
    q = (1.0 - level) / 2.0
    return (iqm(v), float(np.quantile(boots, q)), float(np.quantile(boots, 1.0 - q)))


# --------------------------------------------------------------------------------------
# A comparison, a trend, a family
# --------------------------------------------------------------------------------------


@dataclass
class Comparison:
    """One row of a verdict table (:func:`compare`, :func:`trend`; Holm by :func:`apply_holm`)."""

    n_a: int
    """Runs of arm a with a finite value (for a trend: runs)."""
    n_b: int
    """Runs of arm b (0 for a trend)."""
    test: str
    """:data:`TEST` or :data:`TREND_TEST`."""
    p: float
    """Raw two-sided p."""
    effect: float
    """``mean(a) - mean(b)`` (a trend: Spearman's rho)."""
    ci_low: float
    """95 % stratified bootstrap interval of the effect."""
    ci_high: float
    poi: float = math.nan
    """Probability that a run of a is better (lower) than one of b."""
    poi_ci_low: float = math.nan
    poi_ci_high: float = math.nan
    min_p: float = math.nan
    """The smallest p the exact test can give at this n (:func:`min_p`)."""
    mde: float = math.nan
    """Smallest shift the exact test at this n could call at :data:`ALPHA` given the observed
    spread (:func:`min_detectable_shift`; inf where no shift can): no smaller difference
    could have been called, whatever the rest of the family."""
    mde_family: float = math.nan
    """The same at Holm's first step, ``ALPHA / m``: a shift this large is called whatever
    the rest of the family (set by :func:`apply_holm`)."""
    p_holm: float = math.nan
    """p after the Holm correction over the family (set by :func:`apply_holm`)."""
    family: int = 0
    """Comparisons in the family (set by :func:`apply_holm`)."""
    verdict: str = ""
    """:func:`verdict` of ``p_holm`` (set by :func:`apply_holm`)."""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def compare(a: Sequence[float], b: Sequence[float], seed: int = 0) -> Comparison:
    """Arm ``a`` against arm ``b`` on a lower-is-better run metric (uncorrected; see
    :func:`apply_holm`): exact permutation p, difference of means with its stratified bootstrap
    interval, probability of improvement, the smallest p and the smallest detectable shift
    at :data:`ALPHA`."""
    fa, fb = _finite(a), _finite(b)
    effect, lo, hi = diff_ci(fa, fb, seed=seed)
    poi, plo, phi = probability_of_improvement(fa, fb, seed=seed)
    sign = -1.0 if effect < 0 else 1.0
    return Comparison(
        n_a=int(fa.size), n_b=int(fb.size), test=TEST, p=permutation_p(fa, fb, seed),
        effect=effect, ci_low=lo, ci_high=hi, poi=poi, poi_ci_low=plo, poi_ci_high=phi,
        min_p=min_p(fa.size, fb.size) if fa.size and fb.size else math.nan,
        mde=min_detectable_shift(fa, fb, ALPHA, sign))


def _spearman_rows(rx: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """Pearson correlation of ranks ``rx`` (n,) with each row of ``ry`` (R, n)."""
    cx = rx - rx.mean()
    cy = ry - ry.mean(axis=-1, keepdims=True)
    den = np.sqrt((cx**2).sum() * (cy**2).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (cy @ cx) / den


def trend(x: Sequence[float], y: Sequence[float], n_perm: int = N_PERM, n_boot: int = N_BOOT,
          seed: int = 0) -> Comparison:
    """Does ``y`` (lower is better) fall or rise with ``x`` (e.g. the last timeout with N)?

    Spearman's rank correlation (average ranks for ties) with a permutation test: y's ranks
    permuted over the runs (exchangeable when y does not depend on x), a seeded Monte Carlo
    test with ``n_perm`` resamples, p = (b + 1) / (R + 1), two-sided; the interval is a
    percentile bootstrap that resamples the runs within each value of x (stratified by the
    design's levels).

    Args:
        x, y: one value per run, shapes (n,); runs with a non-finite value are dropped.

    Returns:
        A :class:`Comparison` with ``n_a`` the runs, ``n_b`` 0, ``effect`` rho; rho, p and
        interval nan with fewer than 3 distinct x or a constant y.
    """
    from scipy.stats import rankdata

    xv, yv = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xv) & np.isfinite(yv)
    xv, yv = xv[ok], yv[ok]
    row = Comparison(n_a=int(xv.size), n_b=0, test=TREND_TEST, p=math.nan, effect=math.nan,
                     ci_low=math.nan, ci_high=math.nan)
    levels = np.unique(xv)
    if levels.size < 3 or np.ptp(yv) == 0:
        return row
    order = np.argsort(xv, kind="stable")
    xv, yv = xv[order], yv[order]
    rx, ry = rankdata(xv), rankdata(yv)
    rho = float(_spearman_rows(rx, ry[None])[0])
    rng = np.random.default_rng(seed)
    perms = np.argsort(rng.random((n_perm, ry.size)), axis=1)
    null = _spearman_rows(rx, ry[perms])
    row.p = _two_sided(null, rho, adjust=1)
    row.effect = rho
    groups = [np.flatnonzero(xv == v) for v in levels]
    picks = np.concatenate([g[rng.integers(0, g.size, size=(n_boot, g.size))]
                            for g in groups], axis=1)  # x's ranks stay those of the design
    boots = _spearman_rows(rx, rankdata(yv[picks], axis=1))
    boots = boots[np.isfinite(boots)]
    if boots.size:
        row.ci_low, row.ci_high = (float(np.quantile(boots, 0.025)),
                                   float(np.quantile(boots, 0.975)))
    return row


def holm(ps: Sequence[float], alpha: float = ALPHA) -> np.ndarray:
    """Holm-corrected p-values over a family (``statsmodels.stats.multitest.multipletests``);
    nan entries stay nan and do not count in the family.

    Args:
        ps: raw p-values, shape (m,).

    Returns:
        Corrected p-values, shape (m,).
    """
    from statsmodels.stats.multitest import multipletests

    p = np.asarray(ps, dtype=np.float64)
    out = np.full(p.shape, math.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = multipletests(p[ok], alpha=alpha, method=CORRECTION)[1]
    return out


def apply_holm(family: Sequence[Comparison], alpha: float = ALPHA,
               samples: Sequence[tuple[Sequence[float], Sequence[float]] | None] | None = None,
               words: tuple[str, str] = WORDS, min_effect: float = 0.0
               ) -> list[Comparison]:
    """Correct a family in place and give each comparison its :func:`verdict`.

    Args:
        family: the comparisons (pairwise and trends), corrected together.
        samples: per comparison, the two arms' values (None for a trend), to compute the
            smallest shift detectable at Holm's first step (``alpha / m``).
        words, min_effect: as for :func:`verdict`.

    Returns:
        ``family``, each with ``p_holm``, ``family`` (m), ``mde_family`` and ``verdict``.
    """
    family = list(family)
    p_holm = holm([c.p for c in family], alpha)
    m = int(np.isfinite([c.p for c in family]).sum())
    for i, c in enumerate(family):
        c.p_holm, c.family = float(p_holm[i]), m
        c.verdict = verdict(c.p_holm, c.effect, c.n_a, c.n_b if c.n_b else None, alpha,
                            words, min_effect)
        if samples is not None and samples[i] is not None and m:
            a, b = samples[i]
            c.mde_family = min_detectable_shift(a, b, alpha / m, -1.0 if c.effect < 0 else 1.0)
    return family


# --------------------------------------------------------------------------------------
# Power by simulation (issue 36)
# --------------------------------------------------------------------------------------

POWER = 0.8
"""The power at which every comparison's detectable shift is stated (issue 36)."""
N_SIM = 200
"""Simulated experiments of :func:`power_shift` (seeded)."""


@dataclass(frozen=True)
class PowerShift:
    """What a test at a given n and level detects with :data:`POWER` (:func:`power_shift`)."""

    shift: float
    """The shift of the means detected with probability :data:`POWER` (inf: no shift can
    pass at this n and level; nan: no finite values)."""
    low: float
    """Monte Carlo 95 % interval of ``shift`` (order statistics of the simulated
    experiments' detectable shifts, binomial)."""
    high: float
    level: float
    """The level of the test (two-sided p below it; a one-sided test at alpha is the
    two-sided at 2 alpha)."""
    n_a: int
    n_b: int
    n_sim: int


def power_shift(a: Sequence[float], b: Sequence[float], level: float,
                n_a: int | None = None, n_b: int | None = None, power: float = POWER,
                n_sim: int = N_SIM, seed: int = 0, rel_tol: float = 1e-3) -> PowerShift:
    """The shift of the means the exact permutation test detects with probability ``power``.

    Simulated experiments keep the observed spreads: each draws ``n_a`` residuals of arm a
    (``a - mean(a)``) and ``n_b`` of arm b with replacement (seeded); for each, the smallest
    shift of arm a that the exact test calls at ``level`` (:func:`min_detectable_shift`;
    p falls monotonically as the arms separate) is its detection threshold, so the power at
    a shift d is the share of experiments whose threshold is at most d, and the shift
    detected with probability ``power`` is that quantile of the thresholds. Where even
    complete separation cannot reach ``level`` at this n (:func:`min_p`), no shift can:
    inf.

    Args:
        a, b: the observed arms (their spreads), shapes (k_a,), (k_b,).
        level: the two-sided p to reach (the comparison's own alpha: its family's
            ``ALPHA / m`` at Holm's first step; ``2 alpha`` for a one-sided test at alpha).
        n_a, n_b: the runs per arm of the design (default: the observed).
        power: the probability of detection.
        n_sim: simulated experiments.
        seed: the simulation's seed.
        rel_tol: bisection tolerance of each threshold relative to the spread.

    Returns:
        A :class:`PowerShift`.
    """
    fa, fb = _finite(a), _finite(b)
    n_a = int(n_a if n_a is not None else fa.size)
    n_b = int(n_b if n_b is not None else fb.size)
    if fa.size == 0 or fb.size == 0 or n_a < 1 or n_b < 1:
        return PowerShift(math.nan, math.nan, math.nan, level, n_a, n_b, n_sim)
    if min_p(n_a, n_b) >= level:
        return PowerShift(math.inf, math.inf, math.inf, level, n_a, n_b, n_sim)
    ra, rb = fa - fa.mean(), fb - fb.mean()
    rng = np.random.default_rng(seed)
    thr = np.empty(n_sim)
    for i in range(n_sim):
        xa = ra[rng.integers(0, ra.size, n_a)]
        xb = rb[rng.integers(0, rb.size, n_b)]
        thr[i] = min_detectable_shift(xa, xb, level, sign=-1.0, rel_tol=rel_tol)
    thr.sort()
    from scipy.stats import binom

    k = int(math.ceil(power * n_sim)) - 1  # the quantile's order statistic (0-based)
    lo_k = int(binom.ppf(0.025, n_sim, power)) - 1
    hi_k = int(binom.ppf(0.975, n_sim, power))
    clip = lambda j: thr[min(max(j, 0), n_sim - 1)]  # noqa: E731
    return PowerShift(float(thr[k]), float(clip(lo_k)), float(clip(hi_k)), level, n_a, n_b,
                      n_sim)
