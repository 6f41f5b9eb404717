"""The verdict rule and its statistics (replication.studies.stats, replication.pipeline.verdicts)
and the per-run measures of the learning curve (issue 20)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps
from statsmodels.stats.multitest import multipletests

from replication.io import repo_root
from replication.pipeline import verdicts as V
from replication.studies import stats as S
from replication.studies.analysis import (
    last_timeout_step,
    timeout_count,
    timeout_share_auc,
    timeout_share_curve,
)


def _diff(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def _scipy_p(a: np.ndarray, b: np.ndarray) -> float:
    return float(sps.permutation_test((a, b), _diff, permutation_type="independent",
                                      vectorized=True, n_resamples=np.inf).pvalue)


# --------------------------------------------------------------------------------------
# The test and the verdict rule
# --------------------------------------------------------------------------------------


def test_three_seeds_with_complete_separation_are_not_distinguishable() -> None:
    a = np.array([2600.0, 2300.0, 3000.0])  # every run of a before every run of b
    b = np.array([3700.0, 3200.0, 4000.0])
    c = S.compare(a, b)
    assert c.p == pytest.approx(0.1) == S.min_p(3, 3)  # 2 / C(6, 3): the smallest possible
    assert c.poi == 1.0 and c.effect == pytest.approx(-1000.0)
    assert c.ci_low <= c.effect <= c.ci_high < 0  # the bootstrap interval excludes 0 ...
    # ... yet no shift of any size can reach p < 0.05 at 3 vs 3
    assert S.min_detectable_shift(a, b) == math.inf
    [out] = S.apply_holm([c], samples=[(a, b)], n_sim=10)
    assert out.verdict == "not decidable at n = 3" == S.not_decidable(3, 3)
    assert out.power_shift == math.inf  # not powered for any shift at this n
    assert out.p_holm == pytest.approx(0.1) and out.family == 1
    [plain] = S.apply_holm([S.compare(a, b)])  # without the samples: no decidability known
    assert plain.verdict == "not distinguishable at n = 3" == S.not_distinguishable(3, 3)


def test_ten_seeds_with_a_large_true_difference_are_found() -> None:
    rng = np.random.default_rng(20)
    a, b = rng.normal(3000, 500, 10), rng.normal(4500, 500, 10)  # 3 standard deviations
    nulls = [(rng.normal(0, 1, 10), rng.normal(0, 1, 10)) for _ in range(23)]
    family = [S.compare(a, b)] + [S.compare(x, y) for x, y in nulls]
    S.apply_holm(family, samples=[(a, b), *nulls], n_sim=50)
    assert family[0].p < 0.05 / 24 and family[0].p_holm < S.ALPHA
    assert family[0].verdict == S.FASTER and family[0].family == 24
    assert family[0].level == pytest.approx(0.05 / 24)
    assert 0 < family[0].power_shift < 1500.0  # powered for the true shift by design
    assert S.compare(b, a).effect > 0
    [back] = S.apply_holm([S.compare(b, a)])
    assert back.verdict == S.SLOWER
    assert all(c.verdict.startswith("not distinguishable at n = 10") for c in family[1:]
               if c.p_holm >= S.ALPHA)


@pytest.mark.parametrize("n_a,n_b,ties", [(3, 3, False), (4, 5, False), (5, 4, True),
                                          (10, 10, False), (10, 10, True)])
def test_permutation_p_is_scipys_exact_test(n_a: int, n_b: int, ties: bool) -> None:
    rng = np.random.default_rng(n_a * 10 + n_b)
    a, b = rng.normal(0.0, 1.0, n_a), rng.normal(0.7, 1.0, n_b)
    if ties:
        a, b = np.round(a * 2) * 500, np.round(b * 2) * 500
    assert S.permutation_p(a, b) == pytest.approx(_scipy_p(a, b), rel=1e-12)


def test_holm_is_applied_over_the_family() -> None:
    ps = [0.01, 0.02, 0.03, 0.5]
    np.testing.assert_allclose(S.holm(ps), multipletests(ps, method="holm")[1])
    assert np.isnan(S.holm([0.01, math.nan])[1]) and S.holm([0.01, math.nan])[0] == 0.01
    a = np.arange(10.0)
    b = a + 3.5  # p = 0.022 on its own
    alone = S.compare(a, b)
    assert 0.05 / 20 < alone.p < S.ALPHA  # significant on its own ...
    rng = np.random.default_rng(3)
    family = [S.compare(a, b)] + [S.compare(rng.normal(0, 1, 10), rng.normal(0, 1, 10))
                                  for _ in range(19)]
    S.apply_holm(family)
    np.testing.assert_allclose([c.p_holm for c in family], S.holm([c.p for c in family]))
    assert family[0].p_holm >= S.ALPHA and family[0].verdict == "not distinguishable at n = 10"
    [single] = S.apply_holm([alone])
    assert single.verdict == S.FASTER  # ... and not in a family of 20


def test_verdict_rule() -> None:
    assert S.verdict(0.01, -5.0, 10, 10) == S.FASTER
    assert S.verdict(0.01, 5.0, 10, 10) == S.SLOWER
    assert S.verdict(0.05, -5.0, 10, 10) == "not distinguishable at n = 10"
    assert S.verdict(0.01, 0.0, 4, 6) == "not distinguishable at n = 4 vs 6"
    assert S.verdict(math.nan, -1.0, 3, 3).startswith("not distinguishable")
    assert S.verdict(0.001, -0.6, 60) == S.FASTER  # a trend over 60 runs
    assert str(S.ALPHA) in S.VERDICT_RULE and "Holm" in S.VERDICT_RULE


def test_smallest_detectable_shift_is_where_the_exact_test_crosses_the_level() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(0, 1, 6), rng.normal(0, 1, 6)
    d = S.min_detectable_shift(a, b, 0.05)
    ra, rb = a - a.mean(), b - b.mean()
    assert S.permutation_p(ra + d, rb) < 0.05 <= S.permutation_p(ra + 0.98 * d, rb)
    assert 0 < d < 10
    assert S.min_detectable_shift(a, b, 0.05 / 24) > d  # Holm's first step needs more
    assert S.min_detectable_shift(a[:3], b[:3], 0.05) == math.inf  # 3 vs 3: min p 0.1
    assert S.min_p(4, 4) == pytest.approx(2 / 70) and math.isfinite(
        S.min_detectable_shift(a[:4], b[:4], 0.05))


def _arms(rng: np.random.Generator, kind: int, n_a: int, n_b: int
          ) -> tuple[np.ndarray, np.ndarray]:
    """Arms like the studies': continuous, on a grid with ties, censored at a budget, or
    drawn from three values (a bootstrap draw of few runs)."""
    if kind == 0:
        return rng.normal(0, 1000, n_a), rng.normal(300, 1000, n_b)
    if kind == 1:
        return rng.integers(0, 5, n_a) * 250.0, rng.integers(0, 5, n_b) * 250.0
    if kind == 2:
        return (np.minimum(rng.integers(1000, 40000, n_a), 30000).astype(float),
                np.minimum(rng.integers(1000, 40000, n_b), 30000).astype(float))
    base = rng.normal(0, 1, 3)
    return base[rng.integers(0, 3, n_a)], base[rng.integers(0, 3, n_b)]


@pytest.mark.parametrize("n_a,n_b", [(10, 10), (10, 5), (8, 8), (5, 10), (7, 7), (9, 10)])
def test_the_fast_smallest_shift_is_the_reference_bit_for_bit(n_a: int, n_b: int) -> None:
    """:func:`S._pass_rule` decides the bisection's steps from the splits' crossing points and
    :func:`S._tree_sums` assembles the splits' sums from tables: the thresholds are the
    reference's (the exact p at every step, numpy's row sums) to the bit."""
    rng = np.random.default_rng(n_a * 100 + n_b)
    idx, _ = S._splits(n_a, n_b)
    for trial in range(8):
        a, b = _arms(rng, trial % 4, n_a, n_b)
        ra = a - a.mean()
        s, _ = S._null_sums(ra, b)
        assert np.array_equal(s, np.concatenate([ra, b])[idx].sum(axis=1))
        for level in (0.05, 0.05 / 23, 0.1):
            for sign in (-1.0, 1.0):
                fast = S.min_detectable_shift(a, b, level, sign=sign, rel_tol=1e-3)
                ref = S.min_detectable_shift(a, b, level, sign=sign, rel_tol=1e-3, fast=False)
                assert fast == ref, (trial, level, sign)


def test_kth_smallest_is_the_sorted_value() -> None:
    rng = np.random.default_rng(3)
    for x in (rng.normal(size=50_000), np.repeat(rng.normal(size=40), 500), rng.normal(size=99)):
        ranked = np.sort(x)
        for q in (q for q in (1, 2, 63, 64, 65, 700, x.size // 9, x.size // 2, x.size)
                  if 1 <= q <= x.size):
            assert S._kth_smallest(x, q) == ranked[q - 1], q


def test_the_pass_rule_is_the_exact_p_at_any_shift() -> None:
    """Away from the bisection's points too: at shifts on and next to the crossing points,
    where the float comparisons are closest, the rule and the exact p agree."""
    rng = np.random.default_rng(11)
    for kind in range(4):
        a, b = _arms(rng, kind, 10, 10)
        ra, rb = a - a.mean(), b - b.mean()
        s0, k = S._null_sums(ra, rb)
        level = 0.05 / 23

        def p_at(d: float, ra=ra, rb=rb) -> float:
            return S.permutation_p(ra - d, rb)

        rule = S._pass_rule(s0, k, ra, rb, -1.0, level, p_at)
        u = np.sort(-(s0[k < 10] - ra.sum()) / (10 - k[k < 10]))
        q = int(level * s0.size / 2)  # about the rule's count: its threshold is there
        probes = np.concatenate([u[:: max(1, u.size // 20)], u[-q - 10:-q + 10]])
        for d in probes[probes > 0]:
            for x in (d, np.nextafter(d, np.inf), d * (1 + 1e-6), d * (1 - 1e-6)):
                assert rule(float(x)) == (p_at(float(x)) < level), (kind, x)


def test_trend_is_a_permutation_test_of_spearmans_rho() -> None:
    rng = np.random.default_rng(7)
    x = np.repeat([0, 1, 2, 5, 10, 20], 10)
    y = 4000 - 60 * x + rng.normal(0, 300, x.size)
    t = S.trend(x, y, n_perm=20_000)
    assert t.effect == pytest.approx(sps.spearmanr(x, y).statistic)
    assert t.p == pytest.approx(2 / 20_001)  # two-sided, the observed split counted
    assert t.ci_low <= t.effect <= t.ci_high < 0
    [v] = S.apply_holm([t])
    assert v.verdict == S.FASTER and t.test == S.TREND_TEST
    flat = S.trend(x, rng.normal(0, 1, x.size), n_perm=20_000)
    assert flat.p > 0.05
    assert math.isnan(S.trend(x, np.ones(x.size)).p)  # constant: no trend defined
    assert math.isnan(S.trend([0, 0, 1, 1], [1.0, 2.0, 3.0, 4.0]).p)  # two levels


def test_probability_of_improvement_iqm_and_the_stratified_interval() -> None:
    a, b = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    assert S.probability_of_improvement(a, b)[0] == 1.0
    assert S.probability_of_improvement(b, a)[0] == 0.0
    assert S.probability_of_improvement(a, a)[0] == 0.5  # ties count half
    assert S.iqm([1.0, 2.0, 9.0]) == pytest.approx(4.0)  # below 4 runs: the mean
    assert S.iqm(np.arange(8.0)) == pytest.approx(3.5)  # the middle half: 2, 3, 4, 5
    mid, lo, hi = S.iqm_ci(np.arange(10.0))
    assert lo <= mid <= hi
    eff, lo, hi = S.diff_ci([5.0, 5.0, 5.0], [7.0, 7.0])  # constant arms: no spread
    assert eff == lo == hi == -2.0
    eff, lo, hi = S.diff_ci(a, b)
    assert lo <= eff <= hi and (lo, hi) == S.diff_ci(a, b)[1:]  # seeded
    assert all(math.isnan(v) for v in S.diff_ci([], [1.0]))


# --------------------------------------------------------------------------------------
# The family of the report, and the tables
# --------------------------------------------------------------------------------------


def _runs(values: dict[str, list[float]], study: str = "planning_steps",
          metric: str = "last_timeout_step") -> pd.DataFrame:
    rows = []
    for variant, vs in values.items():
        n = int(variant.split("=")[-1]) if "=" in variant else 0
        rows += [{"variant": variant, "seed": s, "planning_steps": n, metric: v,
                  "timeouts": v / 1000, "timeout_auc": v / 1e5} for s, v in enumerate(vs)]
    return pd.DataFrame(rows)


def test_the_verdict_table_uses_the_one_verdict_rule(monkeypatch) -> None:
    runs = {"planning_steps": _runs({"N=0": [3700, 3200, 4000], "N=1": [3400, 2600, 4400],
                                     "N=5": [2600, 2300, 3000], "N=20": [2800, 2200, 3500]})}
    t = V.verdict_table(runs, n_sim=0)
    assert list(t.columns) == [*V.VERDICT_COLUMNS, "home"]
    primary = t[t["metric"] == V.PRIMARY_METRIC]
    # planning N vs N = 0 for the three N with runs, and the trend over N: one family of 4
    assert primary["comparison"].tolist() == [
        "Dyna-Q N = 1 against N = 0 (planning against none)",
        "Dyna-Q N = 5 against N = 0 (planning against none)",
        "Dyna-Q N = 20 against N = 0 (planning against none)",
        "rank correlation with N over the planning_steps runs"]
    assert (primary["family"] == 4).all() and set(t["metric"]) == set(V.VERDICT_METRICS)
    assert (primary["family_name"] == "planning").all()
    np.testing.assert_allclose(primary["p_holm"], S.holm(primary["p"]))
    for _, r in primary.iterrows():
        decidable = not (r["test"] == S.TEST and r["min_p"] >= r["level"])
        assert r["verdict"] == S.verdict(r["p_holm"], r["effect"], r["n_a"],
                                         r["n_b"] or None, decidable=decidable)
    text = V.f4_explained_text(t)
    assert text.headline.startswith("planning (4 comparisons, Holm): 4 not distinguishable "
                                    "(3 not decidable at their n)")
    assert len(text.body) == 1 and text.body[0].startswith("family 'planning': ")
    assert "exact permutation test of the difference of means p = 0.10, Holm p = " in text.body[0]
    assert "over 4 comparisons: not decidable at n = 3; not powered for any shift" in text.body[0]

    # the tables' verdicts are those of stats.verdict, whatever it says
    monkeypatch.setattr(S, "verdict", lambda *args, **kwargs: S.FASTER)
    t = V.verdict_table(runs, n_sim=0)
    assert (t["verdict"] == S.FASTER).all()
    text = V.f4_explained_text(t)
    assert text.headline.startswith("planning (4 comparisons, Holm): faster with planning "
                                    "(N = 1, 5, 20), more planning steps")
    assert V.ablations_text(t).headline.startswith("comparisons with a verdict")


def test_write_verdicts_puts_each_comparison_in_its_study(tmp_path) -> None:
    runs = {"planning_steps": _runs({"N=0": [3700, 3200, 4000], "N=5": [2600, 2300, 3000]}),
            "replay_control": _runs({"replay N=5": [2000, 9000, 24000]}, "replay_control")}
    for name, df in runs.items():
        (tmp_path / name).mkdir()
        df.to_csv(tmp_path / name / "runs.csv", index=False)
    table = V.write_verdicts(tmp_path)
    assert sorted(table["home"].unique()) == ["planning_steps", "replay_control"]
    assert not (tmp_path / V.PRIMARY_STUDY / "primary.csv").exists()  # no fresh runs
    back = V.read_verdicts(tmp_path, None)
    assert len(back) == len(table) == 2 * len(V.VERDICT_METRICS)
    rc = pd.read_csv(tmp_path / "replay_control" / "verdicts.csv")
    assert list(rc.columns) == V.VERDICT_COLUMNS
    assert rc["a"].iloc[0] == "planning_steps N=5"
    assert rc["b"].iloc[0] == "replay_control replay N=5"


def test_f4_text_tests_the_profiles_own_runs() -> None:
    tr = pd.DataFrame({"algo": ["dyna"] * 3 + ["dqn"] * 3,
                       "timeout_free_step": [1100.0, 2600.0, 2300.0, 2300.0, 2700.0, np.nan]})
    t = V.f4_text(tr)
    assert t.headline == "Dyna-Q against DQN: not decidable at n = 3 vs 2"  # min p 0.2
    assert "1 runs of dqn never timeout-free" in t.body[0] and "over 1 comparison:" in t.body[0]
    assert V.f4_text(tr[tr["algo"] == "dyna"]) is None


def test_standing_is_compared_with_each_studys_reference() -> None:
    def ev(study_variants: list[tuple[str, str]], shares: list[list[float]]) -> pd.DataFrame:
        rows = [{"variant": v, "algo": a, "seed": s, "episode": e, "standing_share": x}
                for (v, a), xs in zip(study_variants, shares, strict=True)
                for s, x in enumerate(xs) for e in range(2)]
        return pd.DataFrame(rows)

    evals = {"planning_steps": ev([("N=0", "dyna"), ("N=5", "dyna")],
                                  [[0.0] * 10, [0.2 + 0.01 * i for i in range(10)]]),
             "replay_control": ev([("replay N=5", "dyna")], [[0.0, 0.01, 0.0]]),
             "peer_dqn": ev([("dqn", "dqn"), ("sb3 dqn", "dqn")], [[0.0] * 3, [0.005] * 3])}
    t = V.verdict_table({}, evaluations=evals, n_sim=0)
    assert t["comparison"].tolist() == ["planning_steps N=5 against planning_steps N=0",
                                        "replay_control replay N=5 against planning_steps N=0",
                                        "peer_dqn sb3 dqn against peer_dqn dqn"]
    assert (t["metric"] == V.STANDING_METRIC).all() and (t["family"] == 3).all()
    assert t["verdict"].tolist() == [S.MORE_STANDING, "not distinguishable at n = 3 vs 10",
                                     "not decidable at n = 3"]
    assert V.standing_text(t).headline.startswith(
        "stands more: planning_steps N=5 against planning_steps N=0 (Holm over 3")
    # a significant difference below one percentage point is distinguishable, but below
    # the practical threshold: neither "stands more" nor "not distinguishable"
    assert S.verdict(0.001, 0.005, 10, 10, words=(S.LESS_STANDING, S.MORE_STANDING),
                     min_effect=V.STANDING_MIN_DIFF) == S.BELOW_THRESHOLD
    assert S.verdict(0.2, 0.005, 10, 10, min_effect=V.STANDING_MIN_DIFF).startswith(
        "not distinguishable")


def test_committed_verdicts_follow_the_rule() -> None:
    """No committed verdict claims a difference at a corrected p of 0.05 or more."""
    t = V.read_verdicts(repo_root() / "data" / "results" / "studies", None)
    assert len(t), "the committed studies have verdict tables"
    standing = {"words": (S.LESS_STANDING, S.MORE_STANDING), "min_effect": V.STANDING_MIN_DIFF}
    assert set(t["metric"]) == {*V.VERDICT_METRICS, V.STANDING_METRIC}
    for _, r in t.iterrows():
        extra = standing if r["metric"] == V.STANDING_METRIC else {}
        decidable = not (r["test"] == S.TEST and r["min_p"] >= r["level"])
        assert r["verdict"] == S.verdict(r["p_holm"], r["effect"], int(r["n_a"]),
                                         int(r["n_b"]) or None, decidable=decidable, **extra)
    for _key, g in t.groupby(["family_name", "metric"]):
        np.testing.assert_allclose(g["p_holm"], S.holm(g["p"]))
        assert (g["family"] == len(g)).all()


# --------------------------------------------------------------------------------------
# Per-run measures (replication.studies.analysis)
# --------------------------------------------------------------------------------------


def _episodes(timed_out: list[bool], length: int = 100) -> pd.DataFrame:
    steps = np.cumsum(np.full(len(timed_out), length))
    return pd.DataFrame({"step": steps, "timed_out": timed_out,
                         "reward": [-3500.0 if t else -100.0 for t in timed_out]})


def test_timeout_count_and_last_timeout() -> None:
    m = _episodes([True, False, True, False, False])
    assert timeout_count(m) == 2 and last_timeout_step(m) == 300.0
    assert timeout_count(_episodes([False] * 3)) == 0
    assert last_timeout_step(_episodes([False] * 3)) == 0.0


def test_area_under_the_timed_out_share() -> None:
    m = _episodes([True, False, False, False])  # episodes end at 100, 200, 300, 400
    np.testing.assert_allclose(timeout_share_curve(m, np.array([50.0, 100, 250, 450]), 2),
                               [np.nan, 1.0, 0.5, 0.0])
    # share 1 until 200 (backfilled before the first end), 0.5 until 300, then 0, to 500
    assert timeout_share_auc(m, 500, window=2) == pytest.approx((200 * 1 + 100 * 0.5) / 500)
    assert timeout_share_auc(_episodes([False] * 5), 500) == 0.0
    assert timeout_share_auc(_episodes([True] * 5), 500) == 1.0
    # a relapse counts: the same last timeout, more area
    once = _episodes([True] + [False] * 8 + [True])
    twice = _episodes([True] * 3 + [False] * 6 + [True])
    assert last_timeout_step(once) == last_timeout_step(twice)
    assert timeout_share_auc(twice, 1000) > timeout_share_auc(once, 1000)
    assert math.isnan(timeout_share_auc(m.iloc[:0], 500))
    with pytest.raises(ValueError, match="budget"):
        timeout_share_auc(m, 0)
