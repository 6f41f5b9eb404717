"""The report's rows and verdicts from synthetic result tables (no simulation)."""

from __future__ import annotations

import pandas as pd
import pytest

from replication.report import build_report


def _summary(red: float, half_width: float = 3.0) -> pd.DataFrame:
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
                     "share_congested_mean": 0.9})
    return pd.DataFrame(rows)


@pytest.mark.parametrize("red, half_width, verdict", [
    (10.0, 3.0, "agree"),
    (30.0, 3.0, "differ"),
    # 10.11 inside [8, 32], but 20 is more than 5 pp off
    (20.0, 12.0, "differ in size (the paper's value is inside our 95 % interval)"),
    (10.0, 12.0, "differ (no reduction distinguishable from 0)"),  # interval [-2, 22]
])
def test_fuel_verdict_follows_its_rule(tmp_path, red: float, half_width: float,
                                       verdict: str) -> None:
    _summary(red, half_width).to_csv(tmp_path / "evaluation_summary.csv", index=False)
    text = build_report("short", tmp_path)
    row = next(line for line in text.splitlines() if line.startswith("| R-fuel |"))
    assert f"**{verdict}**" in row and f"{red:.1f}" in row and "95 % CI" in row
    assert "| R-reward |" in text and "**agree**" in text  # -500 above -1000
    assert "`short` profile" in text and "## Provenance" in text


def test_table1_and_training_rows(tmp_path) -> None:
    pd.DataFrame([
        {"quantity": "Density", "kalman_abs": 0.13, "kalman_rel_max": 0.0065,
         "untrained_abs": 0.5},
        {"quantity": "Speed", "kalman_abs": 4.0, "kalman_rel_max": 0.27, "untrained_abs": 5.0},
    ]).to_csv(tmp_path / "table1_policy.csv", index=False)
    pd.DataFrame([
        {"run": "dyna-seed0", "algo": "dyna", "timeout_free_step": 15_000.0,
         "early_timeout_share": 0.2, "early_reward": -900.0, "wall_time_s": 60.0},
        {"run": "dqn-seed0", "algo": "dqn", "timeout_free_step": float("nan"),
         "early_timeout_share": 0.9, "early_reward": -3500.0, "wall_time_s": 30.0},
    ]).to_csv(tmp_path / "training_summary.csv", index=False)
    pd.DataFrame([{"method": "random", "n": 8, "timed_out_mean": 0.25,
                   "reward_mean": -900.0}]).to_csv(tmp_path / "evaluation_summary.csv",
                                                   index=False)
    text = build_report("paper", tmp_path)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()
            if line.startswith("| T1") or line.startswith("| F4")}
    assert "**agree**" in rows["T1-density"]  # 0.13 within 50 % of 0.12
    assert "**differ**" in rows["T1-speed"] and "ours is higher" in rows["T1-speed"]
    assert "**agree**" in rows["F4"] and "never" in rows["F4"]  # DQN never timeout-free
    assert "random policy times out in 25 % of the 8" in rows["F4"]
    assert "1.5 min over 2 runs" in text


def test_studies_with_overrides_get_their_own_section(tmp_path, monkeypatch) -> None:
    import json

    from replication import experiments
    from replication.profiles import get_profile

    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path))
    study = get_profile("short", {"variant": "paper"})
    folder = experiments.results_dir(study)  # writes profile.json
    assert json.loads((folder / "profile.json").read_text())["custom"] is True
    _summary(12.0).to_csv(folder / "evaluation_summary.csv", index=False)
    for other in ("quick", "short"):  # no overrides: not a study
        _summary(50.0).to_csv(experiments.results_dir(other) / "evaluation_summary.csv",
                              index=False)
    main = experiments.results_dir("paper")
    text = build_report("paper", main, out=main / "report.md")
    assert (main / "provenance.json").exists()
    section = text.split("## Under other choices", 1)[1]
    rows = [line for line in section.splitlines() if line.startswith(f"| {study.key} |")]
    assert len(rows) == 1 and "variant=paper" in rows[0] and "12.0 % less" in rows[0]
    assert "90 % / 90 %" in rows[0]
    assert "50.0" not in section


def test_reward_agreement_by_mean_only_is_called_so(tmp_path) -> None:
    s = _summary(10.0)
    s["reward_median"] = [-50.0, -100.0]  # Krauss better by the median, worse by the mean
    s.to_csv(tmp_path / "evaluation_summary.csv", index=False)
    row = next(line for line in build_report("short", tmp_path).splitlines()
               if line.startswith("| R-reward |"))
    assert "**agree by the mean, not by the median**" in row and "medians -100.00 vs -50.00" in row


def test_literal_variant_gets_its_own_explanations(tmp_path) -> None:
    from replication.profiles import get_profile

    s = _summary(10.0)
    s["reward_mean"] = [-100.0, -120.0]  # Dyna-Q below Krauss: R-reward differs
    s.to_csv(tmp_path / "evaluation_summary.csv", index=False)
    def reward_row(profile) -> str:
        return next(line for line in build_report(profile, tmp_path).splitlines()
                    if line.startswith("| R-reward |"))

    literal = reward_row(get_profile("short", {"variant": "paper"}))
    calibrated = reward_row("short")
    assert "literal road" in literal and "literal road" not in calibrated
