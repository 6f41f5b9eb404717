"""The pre-registered analysis plan (issue 36): the code's families are the plan's, the
censoring of the last timeout, the equivalence test, the power figures, the primary table,
and the libraries (scipy, statsmodels, rliable) equal to the hand-written code."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from replication.config import ConfigError
from replication.io import repo_root
from replication.pipeline import ablations
from replication.pipeline import verdicts as V
from replication.studies import plan as P
from replication.studies import stats as S
from replication.studies import survival as SV

STUDIES_DIR = repo_root() / "data" / "results" / "studies"


def _committed_runs() -> dict[str, pd.DataFrame]:
    return {p.parent.name: pd.read_csv(p) for p in sorted(STUDIES_DIR.glob("*/runs.csv"))
            if p.stat().st_size > 1}


def _diff(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


# --------------------------------------------------------------------------------------
# The families
# --------------------------------------------------------------------------------------


def test_the_codes_families_are_the_plans() -> None:
    plan_fams = {f.name: [(m.label, getattr(m, "a", None), getattr(m, "b", None))
                          for m in f.members] for f in P.all_families()}
    code_fams = {name: [(m.label, getattr(m, "a", None), getattr(m, "b", None))
                        for m in members] for name, members in V.families()}
    assert code_fams == plan_fams
    assert sum(len(m) for m in plan_fams.values()) == 23  # 22 questions + 1 check
    assert [f.name for f in P.FAMILIES] == ["planning", "model against replay", "which model",
                                            "sparse rewards"]
    assert P.IMPLEMENTATION_CHECKS.home == "peer_dqn"  # reported apart
    assert all("peer_dqn" not in (m.a[0], m.b[0]) for f in P.FAMILIES for m in f.members
               if isinstance(m, P.Hypothesis))
    # the committed tables: every row's family is the plan's, with the plan's size
    t = V.verdict_table(_committed_runs(), metrics=(V.PRIMARY_METRIC,), n_sim=0)
    for name, g in t.groupby("family_name", sort=False):
        assert g["comparison"].tolist() == [m[0] for m in plan_fams[name]]
        assert (g["family"] == len(plan_fams[name])).all()
    assert set(t["family_name"]) == set(plan_fams)


def test_no_hypothesis_is_in_the_families_twice() -> None:
    """Two comparisons of the same per-seed values are one hypothesis (N = 0 trains exactly
    as our DQN: other run folders, the same episodes): each pair's arms, as their runs'
    (seed, last timeout, timeouts) in the committed tables, are distinct across all
    families."""
    runs = _committed_runs()

    def values(arm: tuple[str, str]) -> frozenset:
        df = runs[arm[0]]
        df = df[df["variant"] == arm[1]]
        return frozenset(zip(df["seed"], df["last_timeout_step"], df["timeouts"], strict=True))

    seen: dict[tuple, str] = {}
    for fam in P.all_families():
        for m in fam.members:
            if not isinstance(m, P.Hypothesis):
                continue
            key = (values(m.a), values(m.b))
            assert key not in seen, (m.label, seen.get(key))
            seen[key] = m.label
    # the duplicate of issue 36: Dyna-Q against DQN, default reward = N = 5 against N = 0
    dup = (values(("reward_density", "dyna default")), values(("reward_density", "dqn default")))
    assert seen[dup] == "Dyna-Q N = 5 against N = 0 (planning against none)"


def test_the_primary_seeds_are_fresh_and_stay_its_own() -> None:
    pr = P.PRIMARY
    assert not set(pr.seeds) & set(pr.exploratory_seeds)
    with pytest.raises(ConfigError, match="primary seeds must be fresh"):
        dataclasses.replace(pr, seeds=(9, 10))
    with pytest.raises(ConfigError, match="primary alpha"):
        dataclasses.replace(pr, alpha=0.7)
    primary = ablations.get_study(V.PRIMARY_STUDY)
    assert primary.confirmatory
    fresh = {r.run_dir.name for r in ablations.study_runs(primary)}
    assert len(fresh) == 2 * len(pr.seeds)
    # the same configs as reward_density's arms, but the fresh seeds reach no other study
    same = ablations.study_runs(ablations.get_study("reward_density", seeds=[pr.seeds[0]]),
                                only=["dyna default"])[0].run_dir.name
    assert same in fresh
    for name in ablations.STUDIES:
        if name != V.PRIMARY_STUDY:
            assert not fresh & {r.run_dir.name for r in ablations.study_runs(name)}, name
    assert pr.complete_pairs({10, 11, 12, 14}, {10, 11, 12, 13, 14}) == (10, 11, 12)


# --------------------------------------------------------------------------------------
# Censoring and the survival analysis
# --------------------------------------------------------------------------------------


def test_a_run_still_timing_out_in_the_last_tenth_is_censored_at_the_budget() -> None:
    t, e = SV.censor([0.0, 2500.0, 27_000.0, 27_001.0, 29_990.0], 30_000)
    np.testing.assert_array_equal(t, [0.0, 2500.0, 27_000.0, 30_000.0, 30_000.0])
    np.testing.assert_array_equal(e, [True, True, True, False, False])
    t, e = SV.censor([1900.0, 1900.0], [2000, 30_000])  # each run's own budget
    assert list(e) == [False, True]
    # the committed replay N = 20 runs: 5 of 7 still time out at the end of the budget
    runs = _committed_runs()
    rc = runs["replay_control"]
    _, e = SV.censor(rc.loc[rc["variant"] == "replay N=20", "last_timeout_step"],
                     rc.loc[rc["variant"] == "replay N=20", "steps"])
    assert int((~e).sum()) == 5
    t = V.verdict_table(runs, metrics=(V.PRIMARY_METRIC,), n_sim=0)
    row = t[t["comparison"].str.startswith("Dyna-Q N = 20 with the model")].iloc[0]
    assert row["censored_b"] == 5 and row["mean_b"] == pytest.approx(
        np.mean([26_032.0, 20_050.0, 30_000.0, 30_000.0, 30_000.0, 30_000.0, 30_000.0]))
    text = V.replay_breaks_text(rc)
    assert text.startswith("20 replayed updates per real step break learning: 5 of 7 runs")


def _product_limit(t: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kaplan-Meier estimate written out: at each distinct event time, times (1 - d/n)."""
    times = np.unique(t[e])
    S, s = [], 1.0
    for u in times:
        s *= 1.0 - ((t == u) & e).sum() / (t >= u).sum()
        S.append(s)
    return times, np.asarray(S)


def test_kaplan_meier_median_and_log_rank_are_statsmodels_and_hand_written() -> None:
    from statsmodels.duration.survfunc import survdiff

    rng = np.random.default_rng(36)
    ta = np.round(rng.exponential(3000, 12), -2)
    tb = np.round(rng.exponential(9000, 10), -2)
    (ta, ea), (tb, eb) = SV.censor(ta, 30_000), SV.censor(tb, 30_000)
    km = SV.kaplan_meier(ta, ea, "a")
    times, S = _product_limit(ta, ea)
    np.testing.assert_allclose(km["step"].iloc[1:], times)
    np.testing.assert_allclose(km["still_timing_out"].iloc[1:], S, rtol=1e-12)
    assert (km["ci_low"] <= km["still_timing_out"]).all()
    assert (km["still_timing_out"] <= km["ci_high"]).all()
    assert SV.median_ci(ta, ea)[0] == times[np.flatnonzero(S <= 0.5)[0]]
    lr = SV.logrank(ta, ea, tb, eb)
    stat, p = survdiff(np.r_[ta, tb], np.r_[ea, eb].astype(float),
                       np.r_[np.zeros(ta.size), np.ones(tb.size)])
    o_e, var = SV.observed_minus_expected(ta, ea, tb, eb)
    assert lr.statistic == pytest.approx(stat) == pytest.approx(o_e**2 / var)
    assert lr.p == pytest.approx(p)
    assert lr.observed_minus_expected > 0 and lr.p_one_sided < lr.p  # a stops sooner
    assert SV.logrank(tb, eb, ta, ea).p_one_sided > 0.5
    # mostly censored: no median within the budget
    t, e = SV.censor([29_000.0, 29_500.0, 28_000.0, 1000.0], 30_000)
    assert SV.median_ci(t, e)[0] == math.inf


def test_the_mean_of_the_censored_times_is_the_restricted_mean() -> None:
    """With every censored run at the budget, the mean of the censored times is the area
    under the Kaplan-Meier curve up to the budget (RMST)."""
    t, e = SV.censor([1000.0, 2200.0, 2200.0, 5000.0, 28_500.0, 29_900.0], 30_000)
    km = SV.kaplan_meier(t, e)
    steps = np.r_[km["step"].to_numpy(), 30_000.0]
    rmst = float((np.diff(steps) * km["still_timing_out"].to_numpy()).sum())
    assert rmst == pytest.approx(t.mean())


# --------------------------------------------------------------------------------------
# The primary's tests: one-sided, equivalence, power
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("alternative", ["less", "greater"])
@pytest.mark.parametrize("n_a,n_b,ties", [(4, 5, False), (6, 6, True), (10, 10, False)])
def test_one_sided_exact_p_is_scipys(alternative: str, n_a: int, n_b: int, ties: bool) -> None:
    rng = np.random.default_rng(n_a + 7 * n_b)
    a, b = rng.normal(0.0, 1.0, n_a), rng.normal(0.5, 1.0, n_b)
    if ties:
        a, b = np.round(a * 2) * 500, np.round(b * 2) * 500
    ref = sps.permutation_test((a, b), _diff, permutation_type="independent", vectorized=True,
                               n_resamples=np.inf, alternative=alternative).pvalue
    assert S.permutation_p_one_sided(a, b, alternative) == pytest.approx(ref, rel=1e-12)


def test_tost_is_two_shifted_one_sided_exact_tests() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(3000, 300, 10), rng.normal(3100, 300, 10)
    eq = S.tost(a, b, 1000.0)
    lo = sps.permutation_test((a + 1000.0, b), _diff, permutation_type="independent",
                              vectorized=True, n_resamples=np.inf, alternative="greater").pvalue
    hi = sps.permutation_test((a - 1000.0, b), _diff, permutation_type="independent",
                              vectorized=True, n_resamples=np.inf, alternative="less").pvalue
    assert eq.p_lower == pytest.approx(lo) and eq.p_upper == pytest.approx(hi)
    assert eq.p == max(eq.p_lower, eq.p_upper) and eq.equivalent  # 100 apart, margin 1000
    assert not S.tost(a, b, 50.0).equivalent  # a margin inside the noise: not shown
    assert not S.tost(a, b + 2000.0, 1000.0).equivalent  # 2100 apart: not within 1000
    assert S.tost(a, b, 80_000.0).p <= S.tost(a, b, 200.0).p  # a wider margin is easier
    with pytest.raises(ValueError, match="margin"):
        S.tost(a, b, 0.0)


def test_power_shift_is_the_shift_detected_80_percent_of_the_time() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(0, 700, 10), rng.normal(0, 1100, 10)
    ps = S.power_shift(a, b, 0.10, n_sim=200)  # one-sided 0.05
    assert ps.low <= ps.shift <= ps.high and 0 < ps.shift < 3000
    # an independent simulation at that shift: about 80 % of experiments reject
    sim = np.random.default_rng(99)
    ra, rb = a - a.mean(), b - b.mean()
    hits = [S.permutation_p(ra[sim.integers(0, 10, 10)] - ps.shift, rb[sim.integers(0, 10, 10)])
            < 0.10 for _ in range(200)]
    assert 0.70 <= np.mean(hits) <= 0.95  # (the 80 % shift has a Monte Carlo error)
    assert S.power_shift(a, b, 0.10, 5, 5, n_sim=100).shift > ps.shift  # fewer seeds
    assert S.power_shift(a, b, 0.05 / 24, n_sim=100).shift > ps.shift  # a smaller level
    assert S.power_shift(a[:3], b[:3], 0.05 / 6).shift == math.inf  # min p 0.1 >= 0.0083


def test_mc_error_of_a_resampled_p() -> None:
    rng = np.random.default_rng(4)
    x = np.repeat([1, 2, 5, 10, 20], 5)
    t = S.trend(x, rng.normal(0, 1, x.size), n_perm=10_000)
    assert t.p_mc_se == pytest.approx(math.sqrt(t.p * (1 - t.p) / 10_000))
    assert S.compare(rng.normal(0, 1, 10), rng.normal(0, 1, 10)).p_mc_se == 0.0  # exact


def test_the_verdict_vocabulary_is_closed() -> None:
    assert S.verdict(0.001, 0.005, 10, 10, min_effect=0.01) == S.BELOW_THRESHOLD
    assert S.verdict(0.001, -0.05, 10, 10, min_effect=0.01) == S.FASTER
    assert S.verdict(0.5, -0.05, 3, 3, decidable=False) == "not decidable at n = 3"
    assert S.verdict(0.5, -0.05, 10, 10) == "not distinguishable at n = 10"
    for word in (S.FASTER, S.SLOWER, S.BELOW_THRESHOLD, "not distinguishable",
                 "not decidable"):
        assert word in S.VERDICT_RULE


# --------------------------------------------------------------------------------------
# The primary table
# --------------------------------------------------------------------------------------


def _primary_runs(fresh_a: dict[int, float], fresh_b: dict[int, float]
                  ) -> dict[str, pd.DataFrame]:
    rows = [{"variant": v, "seed": s, "last_timeout_step": x, "steps": 30_000}
            for v, d in (("dyna default", fresh_a), ("dqn default", fresh_b))
            for s, x in d.items()]
    rd = _committed_runs()["reward_density"]
    extra = rd[rd["variant"] == "dqn default"].iloc[:1].assign(seed=42,
                                                               last_timeout_step=29_999.0)
    return {V.PRIMARY_STUDY: pd.DataFrame(rows),
            "reward_density": pd.concat([rd, extra], ignore_index=True)}


def test_the_primary_table_reads_complete_fresh_pairs_and_the_exploratory_seeds() -> None:
    runs = _primary_runs({10: 2000.0, 11: 2500.0, 12: 2100.0, 13: 2400.0, 15: 100.0},
                         {10: 29_500.0, 11: 29_800.0, 12: 29_000.0, 13: 28_800.0})
    t = V.primary_table(runs, n_sim=20)
    assert t["set"].tolist() == ["confirmatory", "exploratory"]
    conf, expl = t.iloc[0], t.iloc[1]
    assert (conf["n_a"], conf["n_b"], conf["seeds"]) == (4, 4, "10-13")  # 15: no pair
    assert conf["censored_b"] == 4 and conf["mean_b"] == 30_000.0
    assert conf["p"] == pytest.approx(1 / 70) and conf["verdict"] == S.FASTER
    assert not conf["tost_equivalent_2"]  # 27.8k apart: not within 1k
    assert conf["median_b"] == math.inf
    # the exploratory set: seeds 0-9 only (seed 42 is left out)
    assert (expl["n_a"], expl["n_b"], expl["seeds"]) == (10, 10, "0-9")
    rd = runs["reward_density"]
    a = rd[(rd["variant"] == "dyna default") & (rd["seed"] < 10)]["last_timeout_step"]
    assert expl["mean_a"] == pytest.approx(a.mean())
    text = V.primary_text(t)
    assert "4 of the 10 planned pairs (a departure from the plan)" in text
    assert "one-sided exact permutation test" in text and "powered (80 %) for" in text


def test_the_committed_primary_table_is_the_plans(tmp_path: Path) -> None:
    """Where the fresh runs are committed, their table is the plan's test of them."""
    path = STUDIES_DIR / V.PRIMARY_STUDY / "primary.csv"
    if not path.exists():
        pytest.skip("the primary's fresh runs are not committed yet")
    t = pd.read_csv(path)
    assert list(t.columns) == V.PRIMARY_COLUMNS
    conf = t[t["set"] == "confirmatory"].iloc[0]
    runs = pd.read_csv(STUDIES_DIR / V.PRIMARY_STUDY / "runs.csv")
    assert set(runs["seed"]) <= set(P.PRIMARY.seeds)
    assert conf["test"] == P.PRIMARY.test and conf["alpha"] == P.PRIMARY.alpha
    a = runs[runs["variant"] == P.PRIMARY.a[1]]
    b = runs[runs["variant"] == P.PRIMARY.b[1]]
    seeds = P.PRIMARY.complete_pairs(set(a["seed"]), set(b["seed"]))
    ta = SV.censored_values(a[a["seed"].isin(seeds)])
    tb = SV.censored_values(b[b["seed"].isin(seeds)])
    assert conf["p"] == pytest.approx(S.permutation_p_one_sided(ta, tb, "less"))
    assert conf["tost_p_2"] == pytest.approx(S.tost(ta, tb, P.PRIMARY.margins[1]).p)


# --------------------------------------------------------------------------------------
# The libraries equal the hand-written code
# --------------------------------------------------------------------------------------


def test_iqm_and_probability_of_improvement_are_rliables() -> None:
    from rliable import metrics

    rng = np.random.default_rng(8)
    a, b = np.round(rng.normal(3000, 800, 10), -2), np.round(rng.normal(3300, 900, 10), -2)
    assert S.iqm(a) == pytest.approx(float(metrics.aggregate_iqm(a[:, None])))
    assert S.iqm(a) == pytest.approx(float(sps.trim_mean(a, 0.25)))  # the bootstrap's
    hand = float(S._poi(a[None], b[None])[0])
    assert S.probability_of_improvement(a, b)[0] == pytest.approx(hand)
    assert hand == pytest.approx(float(metrics.probability_of_improvement(-a[:, None],
                                                                          -b[:, None])))


def test_the_stratified_bootstrap_is_scipys_resampling() -> None:
    """diff_ci's stratified percentile bootstrap equals scipy.stats.bootstrap's percentile
    interval of the same statistic on the same resamples (each arm within itself)."""
    rng = np.random.default_rng(11)
    a, b = rng.normal(0, 1, 10), rng.normal(0.3, 1, 8)
    eff, lo, hi = S.diff_ci(a, b, n_boot=4000, seed=3)
    res = sps.bootstrap((a, b), _diff, n_resamples=4000, method="percentile",
                        vectorized=True, rng=np.random.default_rng(3))
    assert eff == pytest.approx(a.mean() - b.mean())
    # the same random stream (each arm's indices drawn in turn): the same interval
    assert lo == pytest.approx(res.confidence_interval.low, rel=1e-12)
    assert hi == pytest.approx(res.confidence_interval.high, rel=1e-12)


def test_the_survival_figure_is_drawn_from_a_survival_table(tmp_path: Path) -> None:
    from replication.pipeline.plots import plot_survival

    t, e = SV.censor([1000.0, 2500.0, 28_000.0], 30_000)
    km = pd.concat([SV.kaplan_meier(t, e, "a"), SV.kaplan_meier(t[:2], e[:2], "b")])
    out = plot_survival(km, tmp_path / "fig.png", 30_000.0, title="t", censor_from=27_000.0)
    assert out.exists() and out.stat().st_size > 1000
    assert set(km["variant"]) == {"a", "b"} and km["still_timing_out"].between(0, 1).all()
