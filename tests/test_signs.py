"""One sign convention (issue 32): every figure's axis labels and every header that carries a
comparison with Krauss say "reduction vs Krauss" or "gain vs Krauss" (positive = better), and
none of them says "change", "minus Krauss" or "difference from Krauss", whose sign a reader has
to guess. The figures are read from the PNGs themselves (their ``Labels`` text chunk)."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from replication.io import repo_root
from replication.pipeline import plots
from replication.pipeline import style as st
from replication.pipeline.benchmark import BOARD_HEAD, leaderboard_markdown
from replication.pipeline.plots.canvas import read_figure_labels
from replication.pipeline.report import COLUMNS

ROOT = repo_root()
RESULTS = ROOT / "data" / "results" / "paper"

COMPARISON_FIGURES = ("fig_forest.png", "fig_fuel_decomposition.png", "fig_network_sweep.png",
                      "fig_limit.png", "fig_limit_bracket.png", "fig_limit_map.png")
"""The committed figures that compare with Krauss: each must carry its labels."""

_MENTIONS = re.compile(r"krauss|\bvs\b|saved|\bchange\b|difference", re.I)


def check_label(label: str) -> list[str]:
    """What is wrong with ``label`` under the convention (empty: nothing)."""
    low = label.lower()
    bad = [f"{label!r} says {w!r}" for w in st.FORBIDDEN_SIGN_WORDS if w in low]
    if re.search(r"\bchange\b", low) and "krauss" in low:
        bad.append(f"{label!r} calls a comparison with Krauss a change")
    compares = ("vs krauss" in low or "than krauss" in low or "against krauss" in low
                or "saved" in low)
    if compares and st.REDUCTION.lower() not in low and st.GAIN.lower() not in low \
            and "positive = better" not in low:
        bad.append(f"{label!r} compares with Krauss without 'reduction vs Krauss', "
                   f"'gain vs Krauss' or 'positive = better'")
    return bad


def test_check_label_catches_the_old_labels():
    # the labels issue 32 found: each is caught, and the convention's own pass
    for old in ("(a) the paper's episode fuel, k(v)\nchange vs Krauss (%)",
                "episode fuel minus Krauss's on the same state (L)",
                "(d) vehicles past the lane drop\ndifference from Krauss",
                "fuel - Krauss (L)", "total time spent, % less than Krauss"):
        assert check_label(old), old
    for new in st.COMPARISONS.values():
        assert check_label(new) == [], new
    assert check_label("demand (veh/h)") == []


def _headers(markdown: str) -> list[str]:
    """Every cell of every Markdown table's header row in ``markdown``."""
    lines = markdown.splitlines()
    out = []
    for a, b in zip(lines, lines[1:], strict=False):
        if a.startswith("|") and re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", b.strip()):
            out += [c.strip() for c in a.strip().strip("|").split("|")]
    return out


def test_every_header_follows_the_convention():
    headers = [*BOARD_HEAD, *COLUMNS.values(), *st.COMPARISONS.values()]
    for doc in (ROOT / "REPORT.md", ROOT / "docs" / "benchmark.md",
                *sorted((ROOT / "data" / "results").glob("*/report.md"))):
        headers += _headers(doc.read_text())
    problems = [p for h in headers for p in check_label(h)]
    assert problems == []
    # the comparisons share one name in the leaderboard, the evaluate table and COLUMNS
    for key, label in st.COMPARISONS.items():
        assert COLUMNS[key] == label
    assert {st.comparison_label(k) for k in st.COMPARISONS} <= set(BOARD_HEAD) | set(
        COLUMNS.values())


@pytest.mark.parametrize("doc", ["REPORT.md", "docs/benchmark.md"])
def test_the_convention_is_stated_at_the_top(doc):
    text = (ROOT / doc).read_text()
    assert st.SIGN_CONVENTION in text
    first = text.index(st.SIGN_CONVENTION)
    # before any table
    assert "|---" not in text[:first]


def test_committed_figures_follow_the_convention():
    figures = sorted((ROOT / "figures").glob("*.png"))
    assert figures
    seen = {}
    for f in figures:
        labels = read_figure_labels(f)
        if labels is not None:
            seen[f.name] = labels
    missing = [n for n in COMPARISON_FIGURES if n not in seen]
    assert missing == [], f"regenerate (reproduce --only 04 --only 06): {missing}"
    problems = [p for labels in seen.values() for label in labels for p in check_label(label)]
    assert problems == []


def test_drawn_figures_follow_the_convention(tmp_path: Path):
    summary = pd.read_csv(RESULTS / "evaluation_summary.csv")
    drawn = [plots.plot_forest(summary, tmp_path / "forest.png", paper_fuel_pct=10.11),
             plots.plot_fuel_decomposition(summary, tmp_path / "decomposition.png"),
             plots.plot_network_sweep(RESULTS / "network_sweep.csv", tmp_path / "sweep.png")]
    limit = ROOT / "data" / "results" / "limit" / "summary.csv"
    if limit.exists():
        drawn.append(plots.plot_limit(limit, tmp_path / "limit.png"))
    for f in drawn:
        labels = read_figure_labels(f)
        assert labels, f
        assert any(st.REDUCTION in x or st.GAIN in x for x in labels), (f, labels)
        assert [p for x in labels for p in check_label(x)] == []
    # the forest plot draws the column as it is: Dyna-Q's reduction, not its negative
    forest = read_figure_labels(drawn[0])
    assert "backlog charged" in forest[1]  # panel (b) is N-fuel's fuel


def test_leaderboard_states_the_convention_and_its_ranking():
    board = pd.DataFrame([
        {"method": "krauss", "source": "project", "n": 2, "fuel_mean": 10.0, "reward_mean": -1,
         "timed_out_mean": 0.5, "steps_mean": 100.0, "stand_three_mean": 10.0,
         "stand_two_mean": 0.0},
        {"method": "waits", "source": "evaluated", "n": 2, "fuel_mean": 1.0, "reward_mean": -9,
         "timed_out_mean": 1.0, "steps_mean": 400.0, "stand_three_mean": 390.0,
         "stand_two_mean": 0.0, "fuel_all_backlog_L_reduction_pct": -3.0,
         "fuel_all_backlog_L_reduction_pct_ci_low": -4.0,
         "fuel_all_backlog_L_reduction_pct_ci_high": -2.0}])
    text = leaderboard_markdown(board, "quick", 2)
    assert text.startswith(st.SIGN_CONVENTION)
    assert "Ranked by" in text and "backlog" in text
    row = [line for line in text.splitlines() if line.startswith("| waits")][0]
    assert "times out in 100 %" in row and "stands before the drop 98 % of its steps" in row
    assert "times out in 50 %" in [line for line in text.splitlines()
                                   if line.startswith("| krauss")][0]
