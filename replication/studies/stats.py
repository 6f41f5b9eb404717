"""Verdicts on training comparisons that hold at their sample size.

Every "faster" or "slower" of the training studies comes from here:

- :func:`compare`: an exact permutation test of the difference of means of two independent
  samples (all ``C(n_a + n_b, n_a)`` splits of the pooled runs enumerated, so its level holds
  at any n; a seeded Monte Carlo test beyond :data:`EXACT_LIMIT` splits), the effect (the
  difference of means) with a 95 % stratified bootstrap interval (each arm resampled within
  itself) and the probability of improvement with its stratified bootstrap interval
  (:func:`min_detectable_shift`: the smallest shift that would pass, a threshold, not a
  power: :func:`power_shift` states the power);
- :func:`trend`: Spearman's rank correlation with a permutation test (the metric permuted
  over the runs);
- :func:`holm`: the Holm correction over a family of comparisons
  (``statsmodels.stats.multitest.multipletests``);
- :func:`verdict`: **the verdict rule**, the one function the study summaries, the report's
  text and the tests use (:data:`VERDICT_RULE` states it in words);
- :func:`iqm_ci`: the interquartile mean with a bootstrap interval (the field's summary,
  Agarwal et al. 2021): the point estimates of the IQM and of the probability of improvement
  are ``rliable.metrics``' (numpy and scipy only); ``rliable.library`` (its bootstrap and
  performance profiles) does not import beside pandas 3, whose ``deprecate_kwarg`` its
  dependency ``arch`` 7 calls with an old signature, so the intervals are the stratified
  bootstrap here;
- :func:`permutation_p_one_sided`, :func:`tost`: the one-sided exact test and the
  equivalence test of the pre-registered primary hypothesis (issue 36);
- :func:`power_shift`: the shift each test detects with 80 % power at its own level, by
  simulation from the observed spreads (issue 36).

All metrics here are "lower is better" (the real step of the last timed-out episode, the
number of timed-out episodes, the area under the timed-out share): a negative difference of
``a`` against ``b`` means ``a`` learns faster. numpy, scipy, statsmodels and rliable's
metrics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from itertools import combinations

import numpy as np

__all__ = ["ALPHA", "CORRECTION", "TEST", "TREND_TEST", "EXACT_LIMIT", "N_BOOT",
           "VERDICT_RULE", "FASTER", "SLOWER", "WORDS", "LESS_STANDING", "MORE_STANDING",
           "Comparison", "verdict", "not_distinguishable",
           "BELOW_THRESHOLD", "EQUIVALENT", "not_decidable", "Equivalence", "tost",
           "permutation_p_one_sided", "mc_error", "POWER", "N_SIM", "PowerShift",
           "power_shift",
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

BELOW_THRESHOLD = "distinguishable, below the practical threshold"
"""A Holm-significant difference smaller than the measure's practical threshold."""
EQUIVALENT = "equivalent within"
"""The start of a TOST verdict: ``equivalent within +-1.0k`` (:func:`tost`)."""

VERDICT_RULE = (f"'{FASTER}' ('{SLOWER}') only where the Holm-corrected p over the "
                f"question's family is below {ALPHA:g} and the difference of means (the rank "
                f"correlation for a trend) is negative (positive) and at least the measure's "
                f"practical threshold; '{BELOW_THRESHOLD}' where the p is below {ALPHA:g} but "
                f"the difference is smaller; 'not distinguishable at n = k' where it is not; "
                f"'not decidable at n = k' where no shift of any size could pass at the test's "
                f"own level (the exact test's smallest p is not below alpha / m)")
"""The verdict rule (:func:`verdict`) in words, for tables, docs and the report: a closed
vocabulary (:data:`FASTER`, :data:`SLOWER`, :data:`BELOW_THRESHOLD`,
:func:`not_distinguishable`, :func:`not_decidable`; the standing family's words in place of
faster and slower)."""


def not_decidable(n_a: int, n_b: int | None = None) -> str:
    """``not decidable at n = 3`` (or ``... at n = 3 vs 10``): no shift of any size could
    pass at the comparison's own level at this n."""
    return not_distinguishable(n_a, n_b).replace("not distinguishable", "not decidable")


def not_distinguishable(n_a: int, n_b: int | None = None) -> str:
    """``not distinguishable at n = 3`` (equal arms), ``... at n = 3 vs 5``, or, for a trend
    over ``n_a`` runs, ``... at n = 18`` (``n_b`` None)."""
    n = f"{n_a}" if n_b is None or n_b == n_a else f"{n_a} vs {n_b}"
    return f"not distinguishable at n = {n}"


def verdict(p_corrected: float, effect: float, n_a: int, n_b: int | None = None,
            alpha: float = ALPHA, words: tuple[str, str] = WORDS,
            min_effect: float = 0.0, decidable: bool = True) -> str:
    """The verdict rule: :data:`FASTER`, :data:`SLOWER`, :data:`BELOW_THRESHOLD`, "not
    distinguishable at n = k" or "not decidable at n = k".

    Args:
        p_corrected: the comparison's p-value after the family's correction (Holm).
        effect: difference of means of a lower-is-better metric, ``a - b`` (or a trend's rank
            correlation): negative means ``a`` learns faster.
        n_a, n_b: runs per arm (``n_b`` None for a trend over ``n_a`` runs).
        alpha: family-wise level.
        words: what a negative and a positive effect are called (other measures than
            learning speed, e.g. ``("stands less", "stands more")``).
        min_effect: the practical threshold: a significant effect smaller than this is
            :data:`BELOW_THRESHOLD` (0: none), e.g. one percentage point of standing.
        decidable: whether any shift could pass at the comparison's own level at this n
            (False: "not decidable" in place of "not distinguishable").
    """
    if np.isfinite(p_corrected) and np.isfinite(effect) and p_corrected < alpha:
        if abs(effect) < min_effect:
            return BELOW_THRESHOLD
        if effect < 0:
            return words[0]
        if effect > 0:
            return words[1]
    if not decidable:
        return not_decidable(n_a, n_b)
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
    """Sum of the picked runs' values (C,) and picked runs from a (C,), every split.

    The sums are numpy's row sums of the picked values (``pooled[idx].sum(axis=1)``); for
    8-15 picked runs and many splits they are assembled from tables of pair and quad sums in
    numpy's own order of additions (:func:`_tree_sums`), the same bits at a third of the
    cost."""
    idx, k = _splits(a.size, b.size)
    pooled = np.concatenate([a, b])
    if 8 <= a.size <= 15 and idx.shape[0] >= _TREE_MIN and _tree_matches(a.size, b.size):
        return _tree_sums(pooled, a.size, b.size), k
    return pooled[idx].sum(axis=1), k


_TREE_MIN = 2_000
"""Splits from which :func:`_null_sums` assembles the sums from tables."""


@lru_cache(maxsize=16)
def _tree_index(n_a: int, n_b: int) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """For every split (:func:`_splits`): the quad-table index of its picked runs 0-3 and
    4-7 (``((i0 n + i1) n + i2) n + i3``, n the pooled runs) and the indices of the rest."""
    idx, _ = _splits(n_a, n_b)
    n = n_a + n_b

    def quad(c: int) -> np.ndarray:
        q = ((idx[:, c] * n + idx[:, c + 1]) * n + idx[:, c + 2]) * n + idx[:, c + 3]
        return np.ascontiguousarray(q.astype(np.intp))

    rest = tuple(np.ascontiguousarray(idx[:, c].astype(np.intp)) for c in range(8, n_a))
    out = (quad(0), quad(4), rest)
    for arr in (out[0], out[1], *rest):
        arr.setflags(write=False)
    return out


def _tree_sums(pooled: np.ndarray, n_a: int, n_b: int) -> np.ndarray:
    """Every split's sum in numpy's pairwise order for 8-15 terms:
    ``(((x0 + x1) + (x2 + x3)) + ((x4 + x5) + (x6 + x7))) + x8 + ...``, the pair and quad
    sums read from tables of every pooled pair (n^2) and quad (n^4): each entry is the same
    addition of the same two floats, so the sums are the same bits."""
    q0, q4, rest = _tree_index(n_a, n_b)
    pair = (pooled[:, None] + pooled[None, :]).ravel()  # x_i + x_j at i n + j
    quads = (pair[:, None] + pair[None, :]).ravel()  # (x_i + x_j) + (x_k + x_l)
    s = quads[q0] + quads[q4]
    for r in rest:
        s += pooled[r]
    return s


@lru_cache(maxsize=16)
def _tree_matches(n_a: int, n_b: int) -> bool:
    """Whether :func:`_tree_sums` gives this numpy's row sums bit for bit (checked once per
    shape on values of every magnitude; otherwise the row sums are taken as they are)."""
    rng = np.random.default_rng(12345)
    idx, _ = _splits(n_a, n_b)
    for _ in range(3):
        pooled = rng.normal(size=n_a + n_b) * 10.0 ** rng.uniform(-6, 6, n_a + n_b)
        if not np.array_equal(_tree_sums(pooled, n_a, n_b), pooled[idx].sum(axis=1)):
            return False
    return True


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
        return _monte_carlo_p(a, b, "two-sided", seed)
    null, observed = _exact_null(a, b)
    return _two_sided(null, observed, scale=_scale(a, b))


def _monte_carlo_p(a: np.ndarray, b: np.ndarray, alternative: str, seed: int) -> float:
    """scipy's seeded Monte Carlo permutation test of the difference of means (beyond
    :data:`EXACT_LIMIT` splits)."""
    from scipy.stats import permutation_test

    res = permutation_test((a, b), _diff_stat, permutation_type="independent",
                           vectorized=True, n_resamples=N_PERM, alternative=alternative,
                           rng=np.random.default_rng(seed))
    return float(res.pvalue)


def _exact_null(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """The difference of means over every split, and the observed one."""
    s, _ = _null_sums(a, b)
    total = float(a.sum() + b.sum())
    null = _mean_diff_from_sums(s, total, a.size, b.size)
    return null, float(_mean_diff_from_sums(a.sum(), total, a.size, b.size))


def _scale(a: np.ndarray, b: np.ndarray) -> float:
    return float(max(np.abs(a).max(), np.abs(b).max()))


def _diff_stat(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def permutation_p_one_sided(a: Sequence[float], b: Sequence[float],
                            alternative: str = "less", seed: int = 0) -> float:
    """One-sided p of the difference of means ``mean(a) - mean(b)``, exact over every split.

    ``alternative="less"``: the share of splits whose difference is at most the observed one
    (a lower than b); ``"greater"``: at least. The same value as
    ``scipy.stats.permutation_test(..., alternative=alternative, n_resamples=np.inf)``
    (tested); beyond :data:`EXACT_LIMIT` splits scipy's seeded Monte Carlo test.

    Returns:
        The p-value; nan if an arm has no finite value.
    """
    if alternative not in ("less", "greater"):
        raise ValueError(f"alternative must be 'less' or 'greater', got {alternative!r}")
    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return math.nan
    if not _exact(a, b):
        return _monte_carlo_p(a, b, alternative, seed)
    null, observed = _exact_null(a, b)
    gamma = max(abs(observed), _scale(a, b)) * np.finfo(np.float64).eps * 100
    if alternative == "less":
        return float(np.count_nonzero(null <= observed + gamma) / null.size)
    return float(np.count_nonzero(null >= observed - gamma) / null.size)


@dataclass(frozen=True)
class Equivalence:
    """Two one-sided tests (TOST) of ``|mean(a) - mean(b)| < margin`` (:func:`tost`)."""

    margin: float
    """The equivalence margin, in the measure's unit."""
    p_lower: float
    """p of H0 ``mean(a) - mean(b) <= -margin`` (one-sided exact test of ``a + margin``
    against ``b``, alternative greater)."""
    p_upper: float
    """p of H0 ``mean(a) - mean(b) >= margin`` (``a - margin`` against ``b``, less)."""
    p: float
    """The TOST p, ``max(p_lower, p_upper)``."""
    alpha: float
    equivalent: bool
    """``p < alpha``: the difference lies within +-margin."""


def tost(a: Sequence[float], b: Sequence[float], margin: float, alpha: float = ALPHA
         ) -> Equivalence:
    """Equivalence of two arms within +-``margin`` by two one-sided exact permutation tests.

    Under a shift model (the arms differ by a constant), H0 ``mean(a) - mean(b) <= -margin``
    is tested by the exact one-sided permutation test of ``a + margin`` against ``b``
    (greater), H0 ``>= margin`` by ``a - margin`` against ``b`` (less); equivalence is
    declared where both reject at ``alpha`` (Schuirmann's TOST; its level is ``alpha``).

    Args:
        a, b: the arms' run values, shapes (n_a,), (n_b,).
        margin: the equivalence margin (> 0).
        alpha: the level of each one-sided test.
    """
    if not margin > 0:
        raise ValueError(f"margin must be > 0, got {margin!r}")
    fa, fb = _finite(a), _finite(b)
    lo = permutation_p_one_sided(fa + margin, fb, "greater")
    hi = permutation_p_one_sided(fa - margin, fb, "less")
    p = max(lo, hi) if np.isfinite(lo) and np.isfinite(hi) else math.nan
    return Equivalence(float(margin), lo, hi, p, alpha, bool(np.isfinite(p) and p < alpha))


def mc_error(p: float, n_resamples: int) -> float:
    """Monte Carlo standard error of a resampled p-value, ``sqrt(p (1 - p) / R)`` (0 for an
    exact p: ``n_resamples`` 0)."""
    if not n_resamples or not np.isfinite(p):
        return 0.0
    return float(math.sqrt(max(p * (1.0 - p), 0.0) / n_resamples))


def min_p(n_a: int, n_b: int) -> float:
    """The smallest two-sided p an exact two-sample permutation (or rank) test can give at
    ``n_a`` vs ``n_b`` runs: complete separation, ``2 / C(n_a + n_b, n_a)`` (3 vs 3: 0.1)."""
    return min(1.0, 2.0 / math.comb(n_a + n_b, n_a))


def min_p_paired(n: int) -> float:
    """The smallest two-sided p an exact paired sign-flip test can give over ``n`` pairs:
    every difference of one sign, ``2 / 2^n`` (2 pairs: 0.5; 6 pairs: 0.031)."""
    return min(1.0, 2.0 / 2.0 ** max(int(n), 0))


def min_detectable_shift(a: Sequence[float], b: Sequence[float], level: float = ALPHA,
                         sign: float = 1.0, rel_tol: float = 1e-4, fast: bool = True
                         ) -> float:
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
        fast: decide the bisection's steps from the splits' crossing points
            (:func:`_pass_rule`, the same result); False evaluates the exact p at every
            step (the reference).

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

        passes = (_pass_rule(s0, k, ra, rb, sign, level, p_at) if fast and s0.size >= 1_000
                  else lambda d: p_at(d) < level)
    else:
        def passes(d: float) -> bool:
            return permutation_p(ra + sign * d, rb) < level
    spread = float(max(np.ptp(np.concatenate([ra, rb])), 1e-12))
    lo, hi = 0.0, 2.0 * spread + 1e-12  # beyond the sum of both ranges: complete separation
    while not passes(hi):  # ties can keep p up a little longer
        hi *= 2.0
        if hi > 1e6 * spread:
            return math.inf
    if passes(lo):
        return 0.0
    while hi - lo > rel_tol * spread:
        mid = 0.5 * (lo + hi)
        if passes(mid):
            hi = mid
        else:
            lo = mid
    return float(hi)


def _pass_rule(s0: np.ndarray, k: np.ndarray, ra: np.ndarray, rb: np.ndarray, sign: float,
               level: float, p_at: Callable[[float], float]) -> Callable[[float], bool]:
    """``d -> p_at(d) < level`` for :func:`min_detectable_shift`'s bisection, the same answer
    at every ``d`` without an evaluation over every split at most of them.

    Shifting arm a by ``sign * d`` moves each split's difference of means against the
    observed one linearly: split j (``k_j < n_a`` of its picked runs from arm a) is as
    extreme as the observed on the side the shift empties exactly while ``u_j >= d``, with
    ``u_j = sign * (s0_j - s_obs) / (n_a - k_j)``, and on the other side while ``u_j <= d``
    (the identity split, ``k = n_a``, counts on both). So p falls below ``level`` exactly
    where at most ``q`` splits are that extreme on one side (``q``, the largest count whose
    p is below ``level``): for ``d`` above the q-th largest ``u`` or below the q-th smallest.
    The evaluated p compares floats with scipy's tolerance, so within a band around those
    two thresholds, wider than every rounding and the tolerance (relative 1e-7, against
    errors of about 1e-13), and wherever the identity split's sum is not the observed sum
    bit for bit, ``p_at`` itself decides: the same bits as evaluating it everywhere (tested
    against it, ``tests/test_stats.py``).

    Args:
        s0: every split's sum of the picked runs, shape (C,) (:func:`_null_sums`).
        k: picked runs from arm a per split, shape (C,).
        ra, rb: the centred arms, shapes (n_a,), (n_b,).
        sign: the shift's direction, +-1.
        level: the p-value to reach.
        p_at: the exact p of the shift (every split evaluated).
    """
    n_a, n_b = ra.size, rb.size
    C = s0.size
    s_obs = float(ra.sum())
    ident = k == n_a
    q = int(level * C / 2.0) + 2  # the largest split count whose p is below level
    while q > 0 and not min(1.0, 2.0 * (q / C)) < level:
        q -= 1
    if q < 1 or 2 * q > C or not ident[0] or np.count_nonzero(ident) != 1 \
            or s0[0] != s_obs:
        return lambda d: p_at(d) < level
    # the crossings need not be exact: the band below is wider than their rounding
    u = (s0[1:] - s_obs) * (sign * _inverse_gaps(n_a, n_b))
    low_t, high_t = _kth_smallest(u, q), -_kth_smallest(-u, q)
    scale0 = float(max(np.abs(ra).max(), np.abs(rb).max()))
    band = 1e-7 * (n_a + n_b) / (1.0 / n_a + 1.0 / n_b)

    def passes(d: float) -> bool:
        delta = band * (scale0 + abs(d))
        if abs(d - high_t) <= delta or abs(d - low_t) <= delta:
            return p_at(d) < level
        return d > high_t or d < low_t

    return passes


@lru_cache(maxsize=16)
def _inverse_gaps(n_a: int, n_b: int) -> np.ndarray:
    """``1 / (n_a - k)`` for every split but the first (the identity, :func:`_splits`)."""
    _, k = _splits(n_a, n_b)
    out = 1.0 / (n_a - k[1:])
    out.setflags(write=False)
    return out


def _kth_smallest(x: np.ndarray, q: int) -> float:
    """The q-th smallest value of ``x`` (1-based), from a partition of the values at or below
    a cutoff read off every 64th value (the whole array where the cutoff keeps too few)."""
    if x.size > 4096 and q < x.size // 8:
        sample = x[::64]
        j = min(sample.size - 1, q // 64 + 8)
        cut = np.partition(sample, j)[j]
        low = x[x <= cut]
        if low.size >= q:
            return float(np.partition(low, q - 1)[q - 1])
    return float(np.partition(x, q - 1)[q - 1])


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
    from rliable.metrics import probability_of_improvement as rly_poi

    a, b = _finite(a), _finite(b)
    if a.size == 0 or b.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    boots = _poi(a[_boot_idx(rng, a.size, n_boot)], b[_boot_idx(rng, b.size, n_boot)])
    q = (1.0 - level) / 2.0
    # rliable's P(X > Y) of the negated values: lower is better here (tested equal to _poi)
    return (float(rly_poi(-a[:, None], -b[:, None])), float(np.quantile(boots, q)),
            float(np.quantile(boots, 1.0 - q)))


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: ``rliable.metrics.aggregate_iqm`` (scipy's ``trim_mean(x, 0.25)``,
    which the bootstrap of :func:`iqm_ci` uses, tested equal; below 4 runs nothing is
    trimmed, it is the mean)."""
    from rliable.metrics import aggregate_iqm

    v = _finite(x)
    return float(aggregate_iqm(v[:, None])) if v.size else math.nan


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
    p_mc_se: float = 0.0
    """Monte Carlo standard error of ``p`` (:func:`mc_error`; 0: exact)."""
    level: float = math.nan
    """The comparison's own level, ``ALPHA / m`` (Holm's first step: the level at which it
    passes whatever the rest of its family; set by :func:`apply_holm`)."""
    power_shift: float = math.nan
    """The shift of the means detected with 80 % power at :attr:`level` (:func:`power_shift`;
    inf: not powered for any shift at this n; set by :func:`apply_holm`)."""
    power_low: float = math.nan
    """Monte Carlo 95 % interval of :attr:`power_shift`."""
    power_high: float = math.nan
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
    interval, probability of improvement and the smallest p at this n (the power at the
    family's level: :func:`apply_holm`)."""
    fa, fb = _finite(a), _finite(b)
    effect, lo, hi = diff_ci(fa, fb, seed=seed)
    poi, plo, phi = probability_of_improvement(fa, fb, seed=seed)
    return Comparison(
        n_a=int(fa.size), n_b=int(fb.size), test=TEST, p=permutation_p(fa, fb, seed),
        effect=effect, ci_low=lo, ci_high=hi, poi=poi, poi_ci_low=plo, poi_ci_high=phi,
        min_p=min_p(fa.size, fb.size) if fa.size and fb.size else math.nan,
        p_mc_se=0.0 if _exact(fa, fb) or not fa.size or not fb.size else mc_error(
            permutation_p(fa, fb, seed), N_PERM))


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
    row.p_mc_se = mc_error(row.p, n_perm)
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
               words: tuple[str, str] = WORDS, min_effect: float = 0.0,
               n_sim: int = 0) -> list[Comparison]:
    """Correct a family in place and give each comparison its :func:`verdict`.

    Args:
        family: the comparisons (pairwise and trends) of one question, corrected together.
        samples: per comparison, the two arms' values (None for a trend): with them a
            comparison whose smallest possible p is not below its own level ``alpha / m`` is
            "not decidable", and (``n_sim`` > 0) its 80 % power shift is simulated.
        words, min_effect: as for :func:`verdict`.
        n_sim: simulated experiments of :func:`power_shift` (0: no power figures).

    Returns:
        ``family``, each with ``p_holm``, ``family`` (m), ``level``, the power figures and
        ``verdict``.
    """
    family = list(family)
    p_holm = holm([c.p for c in family], alpha)
    m = int(np.isfinite([c.p for c in family]).sum())
    for i, c in enumerate(family):
        c.p_holm, c.family = float(p_holm[i]), m
        c.level = alpha / m if m else math.nan
        pair = samples is not None and samples[i] is not None and m > 0
        decidable = not (pair and np.isfinite(c.min_p) and c.min_p >= c.level)
        c.verdict = verdict(c.p_holm, c.effect, c.n_a, c.n_b if c.n_b else None, alpha,
                            words, min_effect, decidable)
        if pair and n_sim:
            a, b = samples[i]
            ps = power_shift(a, b, c.level, n_sim=n_sim)
            c.power_shift, c.power_low, c.power_high = ps.shift, ps.low, ps.high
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
    (``a - mean(a)``) and ``n_b`` of arm b with replacement (seeded). Under a true shift d
    (arm a lowered by d) such an experiment observes the difference ``noise - d``, with
    ``noise`` the difference of its draws' means; the exact test is shift-invariant, so it
    calls the difference (in the shift's direction) once ``d - noise`` reaches the smallest
    shift the test calls on the re-centred draws (:func:`min_detectable_shift`; p falls
    monotonically as the arms separate): the experiment's detection threshold is that plus
    ``noise``. The power at d is the share of experiments whose threshold is at most d, and
    the shift detected with probability ``power`` is that quantile of the thresholds. Where even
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
    return _power_shift(fa.tobytes(), fb.tobytes(), float(level), n_a, n_b, float(power),
                        int(n_sim), int(seed), float(rel_tol))


@lru_cache(maxsize=512)
def _power_shift(a_bytes: bytes, b_bytes: bytes, level: float, n_a: int, n_b: int,
                 power: float, n_sim: int, seed: int, rel_tol: float) -> PowerShift:
    """:func:`power_shift`'s simulation, kept per process for the same arms and settings (a
    report regenerates every family's figures again after one study changed)."""
    fa, fb = np.frombuffer(a_bytes), np.frombuffer(b_bytes)
    ra, rb = fa - fa.mean(), fb - fb.mean()
    rng = np.random.default_rng(seed)
    thr = np.empty(n_sim)
    for i in range(n_sim):
        xa = ra[rng.integers(0, ra.size, n_a)]
        xb = rb[rng.integers(0, rb.size, n_b)]
        # with a true shift d (a lowered by d) the experiment's observed difference is
        # noise - d, noise = mean(xa) - mean(xb); the test is shift-invariant, so it calls
        # the difference once d - noise reaches the re-centred draw's threshold
        noise = float(xa.mean() - xb.mean())
        thr[i] = min_detectable_shift(xa, xb, level, sign=-1.0, rel_tol=rel_tol) + noise
    thr.sort()
    from scipy.stats import binom

    k = int(math.ceil(power * n_sim)) - 1  # the quantile's order statistic (0-based)
    lo_k = int(binom.ppf(0.025, n_sim, power)) - 1
    hi_k = int(binom.ppf(0.975, n_sim, power))
    clip = lambda j: thr[min(max(j, 0), n_sim - 1)]  # noqa: E731
    return PowerShift(float(thr[k]), float(clip(lo_k)), float(clip(hi_k)), level, n_a, n_b,
                      n_sim)
