"""The report's rows and verdicts from synthetic result tables (no simulation).

Each row is a function of a :class:`Context`; the tests give the tables it reads in memory
and check the typed row's verdict, not rendered markdown.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from replication.pipeline import report
from replication.pipeline.artifacts import Artifacts, MissingArtifact
from replication.pipeline.report import Context, build_report
from replication.pipeline.report import model as report_model
from replication.profiles import get_profile


def _summary(red: float, half_width: float = 3.0, **extra: float) -> pd.DataFrame:
    rows = []
    for method, reward, fuel, r, hw in (("krauss", -1000.0, 440.0, 0.0, 0.0),
                                        ("dyna", -500.0, 440.0 * (1 - red / 100), red,
                                         half_width)):
        rows.append({"method": method, "n": 8, "reward_mean": reward, "reward_std": 1.0,
                     "fuel_mean": fuel, "fuel_std": 1.0, "fuel_reduction_pct_mean": r,
                     "fuel_reduction_pct_std": 1.0, "fuel_reduction_pct_median": r,
                     "fuel_reduction_pct_ci_low": r - hw, "fuel_reduction_pct_ci_high": r + hw,
                     "fuel_reduction_of_means_pct": r,
                     "fuel_reduction_of_means_pct_ci_low": r - hw,
                     "fuel_reduction_of_means_pct_ci_high": r + hw,
                     "share_congested_mean": 0.9, "timed_out_mean": 0.0, **extra})
    return pd.DataFrame(rows)


def _episodes() -> pd.DataFrame:
    return pd.DataFrame([{"controller": c, "method": c.split("-")[0], "seed": s, "episode": 0,
                          "fuel": f, "fuel_baseline": 440.0, "timed_out": False,
                          "share_congested": 0.5, "peak_density": 15.0, "congested_cells": "5"}
                         for c, s, f in (("krauss", -1, 440.0), ("dyna-seed0", 0, 400.0))])


def _ctx(tmp_path, profile="short", **tables: pd.DataFrame) -> Context:
    p = get_profile(profile) if isinstance(profile, str) else profile
    return Context(p, Artifacts.of(p.key, tmp_path), tables=dict(tables))


@pytest.mark.parametrize("red, half_width, verdict", [
    (10.0, 3.0, "agree"),
    (30.0, 3.0, "differ"),
    # 10.11 inside [8, 32], but 20 is more than 5 pp off
    (20.0, 12.0, "differ in size (the paper's value is inside our 95 % interval)"),
    (10.0, 12.0, "differ (no reduction distinguishable from 0)"),  # interval [-2, 22]
])
def test_fuel_verdict_follows_its_rule(tmp_path, red: float, half_width: float,
                                       verdict: str) -> None:
    ctx = _ctx(tmp_path, evaluation_summary=_summary(red, half_width),
               evaluation_episodes=_episodes())
    row = report.row_r_fuel(ctx)
    assert row.verdict == verdict and f"{red:.1f}" in row.ours and "95 % CI" in row.ours
    assert f"±{report.FUEL_TOLERANCE_PP:g} percentage points" in row.rule
    assert report.row_r_reward(ctx).verdict == "agree"  # -500 above -1000


def test_table1_and_training_rows(tmp_path) -> None:
    t1 = pd.DataFrame([
        {"quantity": "Density", "kalman_abs": 0.13, "kalman_rel_max": 0.0065,
         "untrained_abs": 0.5},
        {"quantity": "Speed", "kalman_abs": 4.0, "kalman_rel_max": 0.27, "untrained_abs": 5.0},
    ])
    tr = pd.DataFrame([
        {"run": "dyna-seed0", "algo": "dyna", "timeout_free_step": 15_000.0,
         "early_timeout_share": 0.2, "early_reward": -900.0, "wall_time_s": 60.0},
        {"run": "dqn-seed0", "algo": "dqn", "timeout_free_step": float("nan"),
         "early_timeout_share": 0.9, "early_reward": -3500.0, "wall_time_s": 30.0},
    ])
    summ = pd.DataFrame([{"method": "random", "n": 8, "timed_out_mean": 0.25,
                          "reward_mean": -900.0}])
    ctx = _ctx(tmp_path, "paper", table1_policy=t1, training_summary=tr, evaluation_summary=summ)
    assert report.row_t1_density(ctx).verdict == "agree"  # 0.13 within 50 % of 0.12
    speed = report.row_t1_speed(ctx)
    assert speed.verdict == "differ" and "ours is higher" in report._why(speed)
    f4 = report.row_f4(ctx)
    assert f4.verdict == "agree" and "never" in f4.ours  # DQN never timeout-free
    assert "random policy times out in 25 % of the 8" in f4.ours
    # a reward whose scale moves the -3000 line: "never" would mean nothing, so no verdict
    ctx.tables["training_summary"] = tr.assign(timeout_line_marks=[True, False])
    f4 = report.row_f4(ctx)
    assert f4.verdict.startswith("not testable") and "dqn: timeout-free from n/a" in f4.ours
    assert report._provenance(ctx, None)["training compute"].startswith("1.5 min over 2 runs")


def test_the_rules_text_follows_its_constants(tmp_path, monkeypatch) -> None:
    t1 = pd.DataFrame([{"quantity": q, "kalman_abs": 0.2, "kalman_rel_max": 0.01,
                        "untrained_abs": 0.5} for q in ("Density", "Speed")])
    ctx = _ctx(tmp_path, table1_policy=t1)
    assert report.row_t1_density(ctx).verdict == "differ"  # 0.2 is 67 % above 0.12
    monkeypatch.setattr(report_model, "T1_TOLERANCE", 0.7)
    row = report.row_t1_density(ctx)
    assert row.verdict == "agree" and "±70 %" in row.rule


def test_a_missing_table_is_an_error_that_names_it(tmp_path) -> None:
    with pytest.raises(MissingArtifact, match=r"table1_krauss\.csv.*02_model_validation"):
        build_report("short", tmp_path)


def test_network_rows_follow_the_intervals(tmp_path) -> None:
    def summ(lo: float, hi: float) -> pd.DataFrame:
        s = _summary(10.0)
        for col in ("tts_vehh", "fuel_all_L", "kv_window_L"):
            s[f"{col}_reduction_pct"] = [0.0, (lo + hi) / 2]
            s[f"{col}_reduction_pct_ci_low"] = [0.0, lo]
            s[f"{col}_reduction_pct_ci_high"] = [0.0, hi]
        s["tts_vehh_mean"], s["pending_mean_mean"] = 30.0, 40.0
        s["fuel_all_L_mean"], s["fuel_platoon_L_mean"] = 70.0, 0.2
        s["stand_two_mean"] = [0.0, 12.0]
        return s

    for (lo, hi), verdict in (((0.5, 2.0), "agree"),
                              ((-1.0, 2.0), "differ (no change distinguishable from 0)"),
                              ((-4.0, -1.0), "differ (the road spends more time under Dyna-Q "
                                             "than under Krauss)")):
        ctx = _ctx(tmp_path, evaluation_summary=summ(lo, hi))
        row = report.row_n_tts(ctx)
        assert row.verdict == verdict and row.id == "N-TTS"
    assert "Dyna-Q 12.0" in report.row_n_tts(ctx).why  # standing past the drop, measured
    assert "2.5 % more [95 % CI 1.0, 4.0]" in report.row_n_tts(ctx).ours


def test_n_fuel_decides_on_the_fuel_that_counts_the_backlog(tmp_path) -> None:
    """Issue 21: with the corrected fuel in the summary, N-fuel's verdict is on it (the old
    fuel beside it); the trip set, the window sensitivity and the stand-at-the-entry rule's
    loophole appear once network_windows.csv exists."""
    s = _summary(10.0)
    for col, (lo, hi) in (("tts_vehh", (-1.0, 2.0)), ("fuel_all_L", (0.5, 2.0)),
                          ("kv_window_L", (0.1, 0.3)), ("fuel_all_backlog_L", (-3.0, -1.0))):
        s[f"{col}_reduction_pct"] = [0.0, (lo + hi) / 2]
        s[f"{col}_reduction_pct_ci_low"] = [0.0, lo]
        s[f"{col}_reduction_pct_ci_high"] = [0.0, hi]
    s["tts_vehh_mean"], s["pending_mean_mean"], s["stand_two_mean"] = 30.0, 40.0, 1.0
    s["fuel_all_L_mean"], s["fuel_platoon_L_mean"], s["fuel_all_backlog_L_mean"] = 70.0, 0.2, 90.0
    old = report.row_n_fuel(_ctx(tmp_path, evaluation_summary=s.drop(
        columns=[c for c in s if c.startswith("fuel_all_backlog")])))
    assert old.verdict == "agree"  # without issue 21's columns: the old measure decides
    row = report.row_n_fuel(_ctx(tmp_path, evaluation_summary=s))
    assert row.verdict.startswith("differ (the road burns more fuel")
    assert "2.0 % more [95 % CI 1.0, 3.0]" in row.headline and "1.2 % less" in row.headline
    windows = pd.DataFrame([
        {"method": m, "measure": meas, "window": w, "n": 4, "mean": 100.0, "krauss_mean": 100.0,
         "vs_krauss": c, "ci_low": c - 1.0, "ci_high": c + 1.0, "unfinished_mean": 0.0}
        for m in ("krauss", "dyna", "stand_entry")
        for meas, w, c in (("tts_vehh", 600.0, -1.0), ("tts_vehh", 900.0, -2.0),
                           ("tts_vehh", 1200.0, -3.0), ("fuel_all_L", 600.0, 11.0),
                           ("fuel_all_backlog_L", 600.0, -3.0), ("trip_tts_vehh", 600.0, -1.5),
                           ("trip_fuel_all_L", 600.0, -2.5))])
    ctx = _ctx(tmp_path, evaluation_summary=s, network_windows=windows)
    row = report.row_n_fuel(ctx)
    assert "fixed trip set's fuel" in row.ours and "2.5 % more [95 % CI 1.5, 3.5]" in row.ours
    assert "11.0 % less" in row.why and "3.0 % more" in row.why  # the loophole, closed
    tts = report.row_n_tts(ctx)
    assert "1200 s 3.0 % more" in tts.why and "fixed trip set's time spent" in tts.ours


def test_sweep_row_says_where_a_controller_helps(tmp_path) -> None:
    rows = []
    for q, dy_lo in ((2800.0, -3.0), (3600.0, 0.5)):
        for m, lo in (("krauss", 0.0), ("dyna", dy_lo), ("max_accel", -1.0)):
            rows.append({"inflow": q, "method": m, "n": 16, "tts_vehh_reduction_pct": lo + 1,
                         "tts_vehh_reduction_pct_ci_low": lo,
                         "tts_vehh_reduction_pct_ci_high": lo + 2})
    row = report.row_n_sweep(_ctx(tmp_path, network_sweep=pd.DataFrame(rows)))
    assert row.verdict == "agree" and "Dyna-Q at 3600 veh/h" in row.ours


def test_studies_with_overrides_get_their_own_section(tmp_path, monkeypatch) -> None:
    import json

    from replication.pipeline import experiments

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    study = get_profile("short", {"variant": "paper"})
    folder = experiments.results_dir(study)  # writes profile.json
    assert json.loads((folder / "profile.json").read_text())["custom"] is True
    experiments.artifacts(study).write("evaluation_summary", _summary(12.0))  # + manifest
    for other in ("quick", "short"):  # no overrides: not a study
        _summary(50.0).to_csv(experiments.results_dir(other) / "evaluation_summary.csv",
                              index=False)
    lines = report._studies_section(experiments.results_dir("paper"))
    section = "\n".join(lines)
    rows = [line for line in lines if line.startswith(f"| {study.key} |")]
    assert len(rows) == 1 and "variant=paper" in rows[0] and "12.0 % less" in rows[0]
    assert "90 % / 90 %" in rows[0]
    assert "50.0" not in section
    # its notebook 06 has not run (issue 32): no "?" and no link to a report.md that is not there
    assert "?" not in rows[0] and "](" not in rows[0] and "no report yet" in rows[0]
    (folder / "report.md").write_text("# r\n")
    (folder / "provenance.json").write_text(json.dumps({"commit": "abc1234",
                                                        "date": "2026-12-20 03:00 UTC"}))
    row = [x for x in report._studies_section(experiments.results_dir("paper"))
           if x.startswith(f"| {study.key} |")][0]
    assert "abc1234, 2026-12-20 03:00 UTC, [report](" in row


def test_reward_agreement_by_mean_only_is_called_so(tmp_path) -> None:
    s = _summary(10.0)
    s["reward_median"] = [-50.0, -100.0]  # Krauss better by the median, worse by the mean
    row = report.row_r_reward(_ctx(tmp_path, evaluation_summary=s))
    assert row.verdict == "agree by the mean, not by the median"
    assert "medians -100.00 vs -50.00" in row.ours


def test_literal_variant_gets_its_own_explanations(tmp_path) -> None:
    s = _summary(10.0)
    s["reward_mean"] = [-100.0, -120.0]  # Dyna-Q below Krauss: R-reward differs
    literal = _ctx(tmp_path, get_profile("short", {"variant": "paper"}), evaluation_summary=s)
    calibrated = _ctx(tmp_path, evaluation_summary=s)
    row = report.row_r_reward(literal)
    assert row.verdict == "differ"
    assert "literal road" in report._why(row, literal.literal)
    assert "literal road" not in report._why(report.row_r_reward(calibrated), calibrated.literal)


def test_every_paper_number_has_an_id_and_a_value() -> None:
    nums = report.paper_numbers()
    for qid in ("T1-density", "T1-speed", "F3", "F4", "R-reward", "R-fuel", "F5", "F6",
                "N-road"):
        assert nums[qid]["paper"] and nums[qid]["where"]
    assert nums["R-fuel"]["values"]["reduction_pct"] == pytest.approx(
        100 * (1 - nums["R-fuel"]["values"]["dyna"] / nums["R-fuel"]["values"]["krauss"]),
        abs=0.01)


def test_f4_is_decided_by_the_studies(tmp_path) -> None:
    """F4 explained's verdicts are the exact tests' (Holm), not overlapping intervals."""
    from replication.pipeline.verdicts import f4_explained_text, write_verdicts

    def summary(rows):
        return pd.DataFrame([{"variant": v, "seeds_done": 10, "last_timeout_step_mean": m,
                              "last_timeout_step_ci_low": m - 500,
                              "last_timeout_step_ci_high": m + 500} for v, m in rows])

    def runs(rows):  # 10 seeds per variant, spread 0-900 steps around the given base
        return pd.DataFrame([{"variant": v, "seed": k, "planning_steps": n,
                              "last_timeout_step": base + 100 * k, "timeouts": 5,
                              "timeout_auc": 0.1} for v, n, base in rows for k in range(10)])

    studies = tmp_path / "studies"
    for name, rows in (("planning_steps", [("N=0", 0, 9000), ("N=2", 2, 9050),
                                           ("N=5", 5, 3000)]),
                       ("replay_control", [("replay N=2", 2, 3000), ("replay N=5", 5, 3050)]),
                       ("peer_dqn", [("dqn", 0, 3700), ("sb3 dqn", 0, 3750)])):
        (studies / name).mkdir(parents=True)
        runs(rows).to_csv(studies / name / "runs.csv", index=False)
        summary([(v, b + 450) for v, _, b in rows]).to_csv(studies / name / "summary.csv",
                                                           index=False)
    write_verdicts(studies)
    results = tmp_path / "paper"
    results.mkdir()
    row = report.row_f4_studies(_ctx(results, "paper"))
    # issue 36: the primary test first (no fresh seeds here), then each family by itself
    assert row.verdict == ("primary test: fresh seeds not trained yet; "
                           + f4_explained_text(studies).headline)
    assert "planning (3 comparisons, Holm): faster with planning (N = 5)" in row.verdict
    assert ("model against replay (2 comparisons, Holm): slower with the model beyond more "
            "updates (N = 2)") in row.verdict
    assert "exact permutation test" in row.ours and "Holm p" in row.ours
    # DQN against SB3's differ by 50 steps at n = 10: not distinguishable, whatever intervals
    assert "our DQN against Stable-Baselines3's DQN" in row.ours
    assert "not distinguishable at n = 10; powered (80 %) for" in row.ours
    assert "implementation check (1 comparison, Holm)" in row.verdict  # apart
    from replication.studies.stats import VERDICT_RULE

    assert row.rule.endswith(VERDICT_RULE)  # the one named rule
    assert "by 9.5k real steps" in row.why
    assert "Stable-Baselines3's DQN with the same hyperparameters has its last timeout at " \
           "4.2k" in row.why
    (studies / "planning_steps" / "verdicts.csv").unlink()
    for name in ("replay_control", "peer_dqn"):
        (studies / name / "verdicts.csv").unlink()
    assert report.row_f4_studies(_ctx(results, "paper")) is None  # no tests, no verdict


def test_content_why_needs_both_models_to_beat_replay_and_to_tie() -> None:
    beat = [("the model beyond more updates", "N = 20"),
            ("persistence beyond more updates", "N = 20")]
    tie = [("a model at all", "N = 20")]
    assert "at N = 20 planning with persistence" in report._content_why(beat, tie)
    assert report._content_why(beat, []) == ""  # the models differ: no such reading
    assert report._content_why(beat[1:], tie) == ""  # the Kalman model does not beat replay


def test_f4_why_tells_a_relapse_from_a_variant_that_learns(tmp_path) -> None:
    cols = ["seeds_done", "last_timeout_step_mean", "last_timeout_step_ci_low",
            "last_timeout_step_ci_high", "early_timeout_share_mean", "final_timeout_share_mean"]
    replay = pd.DataFrame([[3, 3500.0, 2900.0, 4000.0, 0.05, 0.0],
                           [3, 28400.0, 27000.0, 29900.0, 0.03, 0.12]], columns=cols,
                          index=["replay N=10", "replay N=20"])
    ctx = _ctx(tmp_path)
    folder = ctx.art.studies / "replay_control"
    folder.mkdir(parents=True)
    pd.DataFrame([{"variant": v, "seed": k, "last_timeout_step": x, "steps": 30000}
                  for v, xs in (("replay N=10", (3000.0, 3500.0, 4000.0)),
                                ("replay N=20", (26000.0, 29000.0, 29900.0)))
                  for k, x in enumerate(xs)]).to_csv(folder / "runs.csv", index=False)
    why = report._f4_why(ctx, {"replay_control": replay}, holds=True, budget=30000.0)
    assert "every other variant has its last timeout by 3.5k real steps" in why
    # 2 of 3 runs still time out in the last tenth of the budget: no mean, the censoring
    assert ("did not stop timing out within the budget (runs censored; timed-out share of the "
            "episodes in the first 20k steps, then in the last tenth): replay_control replay "
            "N=20 (2 of 3 runs, 3 %, then 12 %)") in why


def test_the_greedy_policys_curve_says_what_f4_counts_only_where_measured(tmp_path) -> None:
    """F4 explained's sentence on the greedy policy (issue 20) reads policy_curves.csv, and
    says the training timeouts measure exploration only where every greedy policy is
    timeout-free before its runs' last timed-out training episode."""
    from replication.pipeline.ablations import POLICY_CURVE_COLUMNS

    ctx = _ctx(tmp_path)
    folder = ctx.art.studies / "reward_density"
    folder.mkdir(parents=True)
    rows = [[v, k, 2500.0 * k, n, share, 0.0, min(1.0, 2 * share), -100.0 + k, -120.0, -80.0]
            for v, n, shares in (("dqn default", 10, (0.25, 0.0, 0.0)),
                                 ("dyna default", 7, (0.0, 0.0, 0.0)))
            for k, share in zip((1, 2, 3), shares, strict=True)]
    pd.DataFrame(rows, columns=POLICY_CURVE_COLUMNS).to_csv(folder / "policy_curves.csv",
                                                           index=False)
    summary = pd.DataFrame({"last_timeout_step_mean": [6000.0, 2600.0]},
                           index=["dqn default", "dyna default"])
    why = report._policy_why(ctx, summary)
    assert "DQN (10 seeds): 25 % of the held-out episodes timed out at 2.5k steps" in why
    assert "none from 5.0k steps on" in why and "Dyna-Q N = 5 (7 seeds): 0 %" in why
    assert "final reward -97 [95 % CI -120, -80]" in why
    assert "measure the exploration" in why  # free from 5.0k and 2.5k, before 6.0k and 2.6k
    late = summary.assign(last_timeout_step_mean=[4000.0, 2600.0])  # DQN's greedy is later
    assert "measure the exploration" not in report._policy_why(ctx, late)
    assert report._policy_why(_ctx(tmp_path / "none"), summary) == ""


def test_standing_in_the_studies_is_compared_with_each_studys_reference(tmp_path) -> None:
    def table(rows):
        return pd.DataFrame([{"variant": v, "algo": a, "standing_share_mean": m,
                              "standing_share_ci_low": lo, "standing_share_ci_high": hi,
                              "arrived_mean": 0.5 if v == "dyna platoon" else 1.0}
                             for v, a, m, lo, hi in rows])

    studies = tmp_path / "studies"
    for name, rows in (("planning_steps", [("N=0", "dyna", 0.0, 0.0, 0.01),
                                           ("N=5", "dyna", 0.10, 0.05, 0.20)]),
                       ("replay_control", [("replay N=5", "dyna", 0.005, 0.0, 0.02)]),
                       ("fuel_mode", [("dqn network_mean", "dqn", 0.3, 0.2, 0.4),
                                      ("dyna network_mean", "dyna", 0.0, 0.0, 0.0),
                                      ("dqn platoon", "dqn", 0.05, 0.0, 0.1),
                                      ("dyna platoon", "dyna", 0.0, 0.0, 0.0),
                                      # disjoint, but less than a percentage point apart
                                      ("dyna vehicles", "dyna", 0.005, 0.004, 0.006)])):
        (studies / name).mkdir(parents=True)
        table(rows).to_csv(studies / name / "standing.csv", index=False)
    results = tmp_path / "paper"
    results.mkdir()
    row = report.row_standing_studies(_ctx(results, "paper"))
    # disjoint intervals no longer decide (issue 20): without the verdict tables, no verdict
    assert row.verdict.startswith("no standing verdicts")
    assert row.why.startswith("the most any study variant stands is 30.0 %")
    assert "where not all do (a policy that times out instead of standing): fuel_mode dyna " \
           "platoon 50 %" in row.why
    from replication.pipeline.verdicts import VERDICT_COLUMNS, standing_text

    base = {c: np.nan for c in VERDICT_COLUMNS}
    rows = [{**base, "comparison": "planning_steps N=5 against N=0", "claim": "standing",
             "where": "", "metric": "standing_share", "a": "planning_steps N=5",
             "b": "planning_steps N=0", "n_a": 3, "n_b": 3, "test": "exact", "p": 0.1,
             "p_holm": 0.2, "family": 2, "min_p": 0.1, "verdict": "stands more"},
            {**base, "comparison": "fuel_mode dqn platoon against dqn network_mean",
             "claim": "standing", "where": "", "metric": "standing_share", "n_a": 3, "n_b": 3,
             "test": "exact", "p": 0.1, "p_holm": 0.2, "family": 2, "min_p": 0.1,
             "verdict": "not distinguishable at n = 3"}]
    pd.DataFrame(rows, columns=VERDICT_COLUMNS).to_csv(studies / "planning_steps"
                                                       / "verdicts.csv", index=False)
    row = report.row_standing_studies(_ctx(results, "paper"))
    assert row.verdict == standing_text(studies).headline
    assert row.verdict.startswith("stands more: planning_steps N=5 against N=0 (Holm over 2")
    assert row.short.startswith("1 variant(s) stand more, 0 less")
    (tmp_path / "empty" / "paper").mkdir(parents=True)  # no studies beside these results
    assert report.row_standing_studies(_ctx(tmp_path / "empty" / "paper", "paper")) is None


def test_ablations_section_rows_carry_standing_and_cost(tmp_path) -> None:
    folder = tmp_path / "studies" / "planning_steps"
    folder.mkdir(parents=True)
    (folder / "study.json").write_text(json.dumps({
        "name": "planning_steps", "budget": 30000, "seeds": [0, 1, 2],
        "provenance": {"commit": "abc1234", "date": "2026-12-13 19:00 UTC"}}))
    pd.DataFrame([{"variant": v, "seeds_done": 3, "last_timeout_step_mean": 2600.0,
                   "last_timeout_step_ci_low": 2300.0, "last_timeout_step_ci_high": 3100.0,
                   "wall_time_s_mean": w} for v, w in (("N=0", 90.0), ("N=5", 330.0))]).to_csv(
        folder / "summary.csv", index=False)
    pd.DataFrame([{"variant": "N=5", "algo": "dyna", "standing_share_mean": 0.02,
                   "standing_share_ci_low": 0.01, "standing_share_ci_high": 0.03}]).to_csv(
        folder / "standing.csv", index=False)
    ctx = _ctx(tmp_path / "results", "paper")
    assert ctx.art.studies == tmp_path / "studies"
    lines = report._ablations_section(tmp_path / "studies", report.study_standing(ctx))
    header = next(line for line in lines if line.startswith("| study |"))
    rows = [line for line in lines if line.startswith("| planning_steps |")]
    assert len(rows) == 2 and all(r.count("|") == header.count("|") for r in rows)
    assert "| 2.0 % [1.0, 3.0] | 5.5 |" in rows[1]  # standing share, minutes per run
    assert "| n/a | 1.5 |" in rows[0]  # N=0 not evaluated
    assert "2.6 [2.3, 3.1]" in rows[1] and "abc1234" in rows[1]


def test_timeout_free_is_na_where_the_line_does_not_mark_timeouts() -> None:
    r = pd.Series({"timeout_free_step_mean": float("nan"), "seeds_done": 3})
    assert report._mean_ci(r, "timeout_free_step", 1, 1000.0) == "never"
    unmarked = pd.Series({**r.to_dict(), "timeout_line_marks": False})
    assert report._mean_ci(unmarked, "timeout_free_step", 1, 1000.0) == "n/a"


def test_largest_gap_between_dyna_and_dqn() -> None:
    rd = pd.DataFrame({"last_timeout_step_mean": [2600.0, 3700.0, 17400.0, 10200.0, 1000.0]},
                      index=["dyna default", "dqn default", "dyna sparse", "dqn sparse",
                             "dyna alone"])
    assert report._largest_gap(rd) == "2.6k vs 3.7k (default)"  # DQN faster when sparse
    assert report._largest_gap(rd.drop(["dyna default"])) == ""
    # two arms at the budget measure the budget, not a lead (issue 36)
    both = pd.DataFrame({"last_timeout_step_mean": [2600.0, 3700.0, 27000.0, 29900.0]},
                        index=["dyna default", "dqn default", "dyna short", "dqn short"])
    runs = pd.DataFrame([{"variant": v, "last_timeout_step": x, "steps": 30000}
                         for v, x in (("dyna default", 2600.0), ("dqn default", 3700.0),
                                      ("dyna short", 28000.0), ("dqn short", 29900.0))])
    assert report._largest_gap(both) == "27.0k vs 29.9k (short)"
    assert report._largest_gap(both, runs) == "2.6k vs 3.7k (default)"


def _rows(fuel_verdict: str = "differ (no reduction distinguishable from 0)") -> list:
    def row(rid: str, verdict: str, **kw) -> report.Row:
        return report.Row(id=rid, paper="p", ours=f"{rid} ours", verdict=verdict, rule="r",
                          rests_on="A1", **kw)

    return [row("T1-density", "differ"), row("T1-speed", "agree"),
            row("F4", "not testable at this budget"),
            row("R-fuel", fuel_verdict, headline="Dyna-Q 2.1 % less [95 % CI -3.8, 7.6]"),
            row("R-fuel decomposed", "mostly the episode's length", headline="length -3.1 L"),
            row("N-TTS", "differ (the road spends more time under Dyna-Q than under Krauss)",
                headline="Dyna-Q 4.7 % more [95 % CI 4.4, 5.0]")]


def test_the_summary_follows_the_rows(tmp_path) -> None:
    text = "\n".join(report.summary_lines(_rows(), tmp_path))
    assert ("Of the paper's 4 claims compared here, 1 agree, 2 differ and 1 is not testable on "
            "this run; 2 further findings") in text
    assert "does not replicate" not in text and "mostly do not replicate" in text
    assert "**[R-fuel](#r-fuel)** (Dyna-Q saves about 10 % fuel against Krauss): Dyna-Q 2.1 % " \
           "less [95 % CI -3.8, 7.6]; **differ**" in text
    # one row changes its verdict: the counts, the overall verdict and its sentence follow
    changed = "\n".join(report.summary_lines(_rows("agree"), tmp_path))
    assert "2 agree, 1 differ and 1 is not testable" in changed
    assert "replicate in part" in changed and "7.6]; **agree**" in changed
    readme = report.readme_summary(_rows("agree"))
    assert len(readme) == 3 and "2 agree, 1 differ, 1 not testable" in readme[0]
    assert "[REPORT.md](REPORT.md)" in readme[0]


def test_verdicts_of_claims_are_a_closed_vocabulary() -> None:
    assert report.verdict_class("agree by the mean, not by the median") == "agree"
    assert report.verdict_class("differ in size (the paper's value is inside our 95 % "
                                "interval)") == "differ"
    assert report.verdict_class("not testable: under this reward ...") == "not testable"
    with pytest.raises(ValueError, match="agree, differ, not testable"):
        report.verdict_class("see A3")
    assert report.clip("a; b; c", 5) == "a ..."
    assert report.anchor("B-standing in the studies") == "b-standing-in-the-studies"


def _table(text: str, heading: str) -> list[list[str]]:
    """The cells of the markdown table under ``heading`` (header and rule left out)."""
    body = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("| ")]
    return [[c.strip() for c in line.strip("|").split(" | ")] for line in rows[1:]]


def _check_report(text: str, folder) -> None:
    import re

    claims = _table(text, "## The paper's claims")
    findings = _table(text, "## Findings beyond the paper's claims")
    assert claims and findings
    assert {r[0].split("]")[0].strip("[") for r in claims} <= set(report.CLAIMS)
    for r in claims:
        assert r[4].strip("*") in report.VERDICTS, r
    for r in claims + findings:
        assert len(r) == 6 and max(map(len, r)) <= report.CELL_MAX, r
        anchor = re.search(r"\]\(#([^)]+)\)", r[0]).group(1)
        assert f"\n### {r[0].split(']')[0].strip('[')}\n" in text
        assert report.anchor(r[0].split("]")[0].strip("[")) == anchor
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert images
    for link in images + re.findall(r"\[[^\]]*\]\(([^)#]+\.png)\)", text):
        assert (folder / link).is_file(), link
    head = text.split("## The paper's claims")[0]
    assert "**Verdict:" in head and "What decides it" in head


def test_the_committed_report_can_be_scanned() -> None:
    from replication.io import repo_root

    _check_report((repo_root() / "REPORT.md").read_text(), repo_root())


def test_the_report_of_the_committed_tables_links_from_where_it_is_written(tmp_path,
                                                                         monkeypatch) -> None:
    import shutil

    from replication.io import repo_root

    for name in ("paper", "studies"):  # a copy: build_report writes provenance.json beside
        shutil.copytree(repo_root() / "data" / "results" / name, tmp_path / "results" / name)
    from replication.pipeline.limit_search import limit_dir

    # row N-limit reads the committed search from the data folder (verified: issue 33)
    shutil.copytree(repo_root() / "data" / "results" / "limit", limit_dir(), dirs_exist_ok=True)
    # the figures under REPLICATION_FIGURES, the report elsewhere again
    shutil.copytree(repo_root() / "figures", tmp_path / "figs")
    monkeypatch.setenv("REPLICATION_FIGURES", str(tmp_path / "figs"))
    out = tmp_path / "elsewhere" / "report.md"
    out.parent.mkdir()
    text = build_report("paper", tmp_path / "results" / "paper", out=out)
    assert out.read_text() == text
    _check_report(text, out.parent)  # the links lead to the figures from where it is


def test_the_index_of_results_folders_and_where_things_went(tmp_path, monkeypatch) -> None:
    from replication.pipeline import experiments
    from replication.pipeline.reproduce import where_things_went, write_index

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    study = get_profile("quick", {"inflow": 3300.0})
    folder = experiments.results_dir(study)  # writes profile.json
    experiments.results_dir("quick")
    (folder / "report.md").write_text("# r\n")
    (folder / "provenance.json").write_text(json.dumps({"date": "2026-12-16 06:00 UTC"}))
    index = write_index(tmp_path / "results")
    rows = [line for line in index.read_text().splitlines() if line.startswith("| quick")]
    # every results folder has its report.md: a stub until its notebook 06 runs (issue 32)
    assert rows[0].startswith("| quick | quick | (none) | no report yet | "
                              "[report.md](quick/report.md) |")
    stub = (tmp_path / "results" / "quick" / "report.md").read_text()
    assert stub.startswith(experiments.REPORT_STUB) and "reproduce --profile quick" in stub
    assert rows[1] == (f"| {study.key} | quick | inflow=3300.0 | 2026-12-16 06:00 UTC | "
                       f"[report.md]({study.key}/report.md) |")
    lines = where_things_went(study, tmp_path / "executed", index)
    assert lines[0] == "overrides: inflow=3300.0" and f"report: {folder / 'report.md'}" in lines
    assert lines[-1].endswith(str(index))


def test_a_study_refreshes_its_parents_report(tmp_path, monkeypatch) -> None:
    import shutil

    from replication.io import repo_root
    from replication.pipeline import experiments

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    for name in ("paper", "studies", "limit"):  # the paper's report needs its limit's search
        shutil.copytree(repo_root() / "data" / "results" / name, tmp_path / "results" / name)
    study = get_profile("paper", {"inflow": 3300.0, "window": 900.0})
    s = _summary(12.0)
    s["tts_vehh_reduction_pct"], s["tts_vehh_reduction_pct_ci_low"] = [0.0, -2.0], [0.0, -3.0]
    s["tts_vehh_reduction_pct_ci_high"] = [0.0, -1.0]
    experiments.results_dir(study)  # profile.json
    experiments.artifacts(study).write("evaluation_summary", s)  # with its manifest
    before = (repo_root() / "REPORT.md").read_bytes()
    outs = report.refresh_parent(study)
    assert outs == [tmp_path / "results" / "paper" / "report.md"]  # not the committed REPORT.md
    assert (repo_root() / "REPORT.md").read_bytes() == before
    line = next(x for x in outs[0].read_text().splitlines() if x.startswith(f"| {study.key} |"))
    # only the user's overrides, the states evaluated, the road's time
    assert "| inflow=3300.0, window=900.0 | 200k x 3 seeds, 8 held-out states |" in line
    assert "| 2.0 % more [95 % CI 1.0, 3.0] |" in line
    assert report.refresh_parent(get_profile("paper")) == []  # no overrides: nothing to do
