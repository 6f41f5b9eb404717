"""Verdicts that know their sample (issue 32, item 4): a profile whose held-out states are too
few for a row's paired rule says "not decided at this sample (n = ...)" instead of agree or
differ, the summary then gives no overall verdict, the studies' rows on another profile say
whose runs they are, and no generated report has a broken link."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from replication.io import repo_root
from replication.pipeline import report
from replication.pipeline.artifacts import Artifacts
from replication.pipeline.report.base import NOT_DECIDED, Context, Row
from replication.pipeline.report.rows import decidable_states, sample_gate
from replication.profiles import get_profile
from replication.studies.stats import min_p_paired


def _row(rid: str, verdict: str = "differ") -> Row:
    return Row(id=rid, paper="p", ours=f"{rid} ours", verdict=verdict, rule="r",
               rests_on="A1", headline=f"{rid} headline")


def _ctx(tmp_path: Path, profile: str) -> Context:
    p = get_profile(profile)
    return Context(p, Artifacts.of(p.key, tmp_path))


def test_the_paired_rule_decides_from_six_states() -> None:
    assert min_p_paired(2) == 0.5 and min_p_paired(6) == pytest.approx(0.03125)
    assert not decidable_states(2) and not decidable_states(5)
    assert decidable_states(6) and decidable_states(64)


@pytest.mark.parametrize("profile, decided", [("quick", False), ("short", True),
                                               ("paper", True)])
def test_a_paired_row_is_not_decided_on_too_few_states(tmp_path, profile, decided) -> None:
    ctx = _ctx(tmp_path, profile)
    for rid in ("R-fuel", "R-reward", "F5", "F6", "N-TTS", "N-fuel", "N-discharge"):
        out = sample_gate(ctx, _row(rid))
        if decided:
            assert out == _row(rid)
        else:
            n = ctx.profile.eval_states
            assert out.verdict == f"{NOT_DECIDED} (n = {n} held-out states)"
            assert report.verdict_class(out.verdict) == "not testable"
            assert out.ours == _row(rid).ours  # the numbers stay
    # a row without a paired rule, or already not testable, is left as it is
    assert sample_gate(ctx, _row("T1-speed", "agree")).verdict == "agree"
    assert sample_gate(ctx, _row("R-fuel", "not run")).verdict == "not run"


def test_the_sweep_row_counts_the_sweeps_states(tmp_path) -> None:
    ctx = _ctx(tmp_path, "quick")  # 2 sweep states
    assert sample_gate(ctx, _row("N-sweep")).verdict.startswith(NOT_DECIDED)


def test_the_studies_rows_say_whose_runs_they_are(tmp_path) -> None:
    quick = sample_gate(_ctx(tmp_path, "quick"), _row("F4 explained", "faster"))
    assert "data/results/studies/, not this profile's" in quick.headline
    assert quick.verdict == "faster"
    paper = sample_gate(_ctx(tmp_path, "paper"), _row("F4 explained", "faster"))
    assert paper == _row("F4 explained", "faster")


def test_the_summary_gives_no_overall_verdict_when_the_sample_cannot_decide(tmp_path) -> None:
    ctx = _ctx(tmp_path, "quick")
    rows = [sample_gate(ctx, r) for r in (_row("T1-density"), _row("T1-speed", "agree"),
                                           _row("F4", "not testable at this budget"),
                                           _row("R-fuel"), _row("F6"))]
    text = "\n".join(report.summary_lines(rows, tmp_path))
    assert "not decided at this sample (n = 2 held-out states)" in text
    assert "replicate" not in text.split("What decides it")[0].split("(the `paper`")[0]
    assert "1 agree, 1 differ, 2 are not decided at this sample and 1 is not testable" in text
    assert "**[R-fuel](#r-fuel)**" in text and "**not decided at this sample (n = 2" in text


def _anchors(text: str) -> set[str]:
    return {report.anchor(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


def broken_links(path: Path) -> list[str]:
    """Every relative link of the Markdown file ``path`` that leads nowhere: a file that does
    not exist from the file's folder, or an anchor of the same file without its heading."""
    text = path.read_text()
    out = []
    for link in re.findall(r"\]\(([^)\s]+)\)", text):
        if link.startswith(("http://", "https://", "mailto:")):
            continue
        target, _, frag = link.partition("#")
        if target and not (path.parent / target).exists():
            out.append(f"{path}: {link}")
        elif not target and frag and frag not in _anchors(text):
            out.append(f"{path}: {link}")
    return out


def _generated() -> list[Path]:
    root = repo_root()
    return [root / "REPORT.md", root / "docs" / "benchmark.md",
            *sorted((root / "data" / "results").glob("*/report.md"))]


def _tracked() -> set[str] | None:
    """The repository's tracked (or staged) files, relative to its root; None without git."""
    import subprocess

    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=repo_root(), capture_output=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return set(out.decode().split("\0")) - {""}


def test_no_generated_report_has_a_broken_link() -> None:
    reports = _generated()
    assert len(reports) >= 3
    assert [b for r in reports for b in broken_links(r)] == []
    # a committed report links only to committed files: a fresh clone has no broken link
    tracked = _tracked()
    if tracked is None:
        pytest.skip("no git")
    root = repo_root().resolve()
    untracked = []
    for r in reports:
        if str(r.resolve().relative_to(root)) not in tracked:
            continue  # a report of this machine only (the quick profile's, a study's)
        for link in re.findall(r"\]\(([^)\s#]+)(?:#[^)]*)?\)", r.read_text()):
            if link.startswith(("http://", "https://", "mailto:")):
                continue
            target = (r.parent / link).resolve()
            rel = str(target.relative_to(root)) if target.is_relative_to(root) else link
            if rel not in tracked and not any(t.startswith(rel + "/") for t in tracked):
                untracked.append(f"{r.relative_to(root)}: {link}")
    assert untracked == []


def test_broken_links_are_found(tmp_path) -> None:
    page = tmp_path / "r.md"
    (tmp_path / "there.png").write_bytes(b"")
    page.write_text("# Top\n\n## A row\n\n[ok](there.png) [x](gone.md) [a](#a-row) "
                    "[b](#no-such) [w](https://example.org)\n")
    assert broken_links(page) == [f"{page}: gone.md", f"{page}: #no-such"]


def test_a_report_links_the_assumptions_from_wherever_it_is_written(tmp_path) -> None:
    from replication.pipeline.report.render import _header

    for base in (tmp_path / "a" / "b", repo_root(), repo_root() / "data" / "results" / "quick"):
        line = next(x for x in _header(get_profile("quick"), base) if "Assumptions" in x)
        link = re.search(r"\]\(([^)]+)\)", line).group(1)
        assert (base / link).resolve() == (repo_root() / "docs" / "assumptions.md").resolve()


def test_the_ablations_section_says_whose_runs_it_shows(tmp_path) -> None:
    from replication.pipeline.report.appendix import _ablations_section

    studies = repo_root() / "data" / "results" / "studies"
    quick = "\n".join(_ablations_section(studies, {}, _ctx(tmp_path, "quick")))
    assert "not the `quick` profile's" in quick
    paper = "\n".join(_ablations_section(studies, {}, _ctx(tmp_path, "paper")))
    assert "## Ablations" in paper and "not the `paper` profile's" not in paper
