"""The report's rendering, apart from its rows: the header, the summary, the table of the
paper's claims and the table of the other findings, one section per row, the provenance;
:func:`build_report` puts them together with the appendix
(:mod:`replication.pipeline.report.appendix`), and :func:`update_readme` writes README's
summary block from the same rows.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from replication.io import repo_root
from replication.pipeline.artifacts import Artifacts
from replication.pipeline.report.appendix import (
    _ablations_section,
    _controllers_section,
    _studies_section,
    user_overrides,
)
from replication.pipeline.report.base import (
    NOT_DECIDED,
    VERDICTS,
    Context,
    Row,
    verdict_class,
)
from replication.pipeline.report.road import (
    CAPACITY_FINDING,
    CAPACITY_ROW_ID,
    LIMIT_FINDING,
    LIMIT_ROW_ID,
)
from replication.pipeline.report.rows import _WHY, _WHY_LITERAL, report_rows
from replication.pipeline.report.studies import study_standing
from replication.pipeline.report.text import clip
from replication.pipeline.report.where import MAP_FINDING, MAP_ROW_ID, where_lines
from replication.pipeline.style import SIGN_CONVENTION
from replication.profiles import Profile, get_profile


def provenance(profile: str, wall_time_s: float | None = None) -> dict[str, str]:
    """Commit, date, profile, machine and wall time of this run."""
    import os

    from replication.agents.numerics import describe
    from replication.provenance import code_commit, now

    return {"commit": code_commit(), "date": now(), "profile": profile,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores reported, "
                       f"Python {platform.python_version()}, {platform.system()}",
            "numerical environment": describe(),
            "wall time of the notebooks": "unknown" if wall_time_s is None
            else f"{wall_time_s / 60:.1f} min (their last runs)"}


def _provenance(ctx: Context, wall_time_s: float | None) -> dict[str, str]:
    p = ctx.profile
    prov = provenance(p.key, wall_time_s)
    if p.custom:
        prov["overrides"] = user_overrides(p)
    tr = ctx.read("training_summary") if ctx.has("training_summary") else None
    if tr is not None and "wall_time_s" in tr:
        prov["training compute"] = (f"{tr['wall_time_s'].sum() / 60:.1f} min over "
                                    f"{len(tr)} runs (from each run's done.json; finished runs "
                                    f"are reused, not recomputed)")
    return prov


CLAIMS: dict[str, str] = {
    "T1-density": "the model's one-step density error",
    "T1-speed": "the model's one-step speed error",
    "F3": "speed error over time, Kalman vs untrained",
    "F4": "Dyna-Q stops timing out long before DQN",
    "R-reward": "Dyna-Q's reward above Krauss's",
    "R-fuel": "Dyna-Q saves about 10 % fuel against Krauss",
    "F5": "Dyna-Q's fuel rate below Krauss's",
    "F6": "Dyna-Q shortens and lightens the jam",
}
"""The paper's claims (rows of the first table), in a few words, by row id."""


FINDINGS: dict[str, str] = {
    "T1 vs persistence": "the model against \"nothing changes\"",
    "F3 first step": "where Fig. 3's peak comes from",
    "F4 explained": "which ingredient speeds up learning",
    "R-fuel vs references": "the saving of controllers that need no learning",
    "R-fuel decomposed": "fuel saving: episode length or rate",
    "R-fuel by convention": "the saving under each way of summing fuel",
    "R-fuel on training states": "the saving on the states trained on",
    "N-TTS": "the road's total time spent",
    "N-fuel": "the road's fuel (SUMO's emission model)",
    "N-discharge": "vehicles through the lane drop",
    "N-sweep": "the road's time at other demands",
    "B-standing": "where the platoon stands",
    "B-standing in the studies": "standing of the ablations' policies",
    CAPACITY_ROW_ID: CAPACITY_FINDING,
    LIMIT_ROW_ID: LIMIT_FINDING,
    MAP_ROW_ID: MAP_FINDING,
}
"""Findings that are not claims of the paper (rows of the second table), by row id."""


DECIDING = ("R-fuel", "R-fuel vs references", "R-fuel decomposed", "N-TTS", CAPACITY_ROW_ID,
            "N-limit", MAP_ROW_ID, "F4", "F4 explained")
"""The rows whose findings decide the summary's verdict, in the summary's order: the
headline saving, what controllers that need no learning save, what the saving is made of,
what the controllers do to the road, whether the road's lane drop has a capacity drop to
prevent, the most and the least any controller could do for it, and the learning claim with
its ten-seed test (F4 explained)."""


CELL_MAX = 300
"""No cell of the two tables is longer than this many characters (a test checks it)."""


def _why(row: Row, literal: bool = False) -> str:
    if row.why:
        return row.why
    texts = {**_WHY.get(row.id, {}), **(_WHY_LITERAL.get(row.id, {}) if literal else {})}
    if row.verdict.startswith("not "):  # not run, not testable at this budget
        return "this run's budget or tables do not allow the comparison"
    key = row.why_key or ("agree" if row.verdict == "agree" else "differ")
    return texts.get(key, texts.get("differ", ""))


def anchor(row_id: str) -> str:
    """The GitHub anchor of the section ``### <row_id>`` (lower case, punctuation dropped,
    spaces to hyphens)."""
    keep = "".join(c for c in row_id.lower() if c.isalnum() or c in " -_")
    return keep.replace(" ", "-")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _headline_cell(row: Row) -> str:
    return clip(row.headline or row.ours, CELL_MAX - 20)


def _verdict_cell(row: Row) -> str:
    """A claim's verdict in the closed vocabulary, or "not decided at this sample (n = ...)"
    where the profile's sample cannot decide it."""
    return row.verdict if row.verdict.startswith(NOT_DECIDED) else verdict_class(row.verdict)


def _figure_cell(row: Row, base: Path) -> str:
    if not row.figure:
        return ""
    name = Path(row.figure).stem
    return f"[{name}]({row.figure})" if (base / row.figure).exists() else f"{name} (not drawn)"


def summary_lines(rows: list[Row], base: Path, forest: str = "") -> list[str]:
    """The report's summary, from the rows alone: the overall verdict with its counts, the
    deciding findings (:data:`DECIDING`) one sentence each, and the headline figure.

    Args:
        rows: the report's rows (:func:`report_rows`).
        base: the report's folder (figure links are relative to it).
        forest: the headline figure's link (empty: none).
    """
    claims = [r for r in rows if r.id in CLAIMS]
    counts = {v: sum(verdict_class(r.verdict) == v for r in claims) for v in VERDICTS}
    undecided = [r for r in claims if r.verdict.startswith(NOT_DECIDED)]
    counts["not testable"] -= len(undecided)
    found = sum(r.id not in CLAIMS for r in rows)
    tested = counts["agree"] + counts["differ"]
    overall = ("the paper's results are not testable on this run" if not tested else
               "the paper's results replicate" if counts["agree"] == tested else
               "the paper's results do not replicate" if counts["agree"] == 0 else
               "the paper's results replicate in part" if 2 * counts["agree"] >= tested else
               "the paper's results mostly do not replicate")
    if undecided:  # the sample decides only some rows: no overall verdict
        sample = undecided[0].verdict[len(NOT_DECIDED):].strip(" ()")
        overall = (f"{NOT_DECIDED} ({sample}); {len(undecided)} of the paper's "
                   f"{len(claims)} claims need more paired states than this profile evaluates, "
                   f"so this report gives no overall verdict (the `paper` profile, `make "
                   f"reproduce`, decides them)")
    not_testable = (f"{counts['not testable']} "
                    f"{'is' if counts['not testable'] == 1 else 'are'} not testable")
    lines = ["## Summary", "",
             f"**Verdict: {overall}.** Of the paper's {len(claims)} claims compared here, "
             f"{counts['agree']} agree, {counts['differ']} differ"
             + (f", {len(undecided)} are {NOT_DECIDED} and {not_testable}" if undecided
                else f" and {not_testable}")
             + f" on this run; {found} further findings, which are not claims of the paper, "
             f"say why.", "",
             "What decides it:", ""]
    by_id = {r.id: r for r in rows}
    for rid in DECIDING:
        r = by_id.get(rid)
        if r is None:
            continue
        words = CLAIMS.get(rid) or FINDINGS.get(rid, rid)
        verdict = _verdict_cell(r) if rid in CLAIMS else (r.short or r.verdict)
        fig = _figure_cell(r, base)
        lines.append(f"- **[{rid}](#{anchor(rid)})** ({words}): {_headline_cell(r)}; "
                     f"**{clip(verdict, 220)}**" + (f" ({fig})." if fig else "."))
    if forest and (base / forest).exists():
        lines += ["", f"![Every controller against Krauss (positive = better), with 95 % "
                      f"paired intervals]({forest})"]
    return lines


def readme_summary(rows: list[Row], link: str = "REPORT.md") -> list[str]:
    """The three-line version of the summary for README.md, linking to the report."""
    claims = [r for r in rows if r.id in CLAIMS]
    counts = {v: sum(verdict_class(r.verdict) == v for r in claims) for v in VERDICTS}
    by_id = {r.id: r for r in rows}
    fuel = by_id.get("R-fuel")
    line2 = (f"The headline claim, {CLAIMS['R-fuel']} (paper: {fuel.paper}): "
             f"{_headline_cell(fuel)}, **{_verdict_cell(fuel)}**." if fuel else "")
    return [f"**Verdict ([{link}]({link})):** of the paper's {len(claims)} claims, "
            f"{counts['agree']} agree, {counts['differ']} differ, {counts['not testable']} "
            f"not testable; {sum(r.id not in CLAIMS for r in rows)} further findings explain "
            f"why.", line2,
            f"The deciding rows: {', '.join(d for d in DECIDING if d in by_id)} "
            f"([summary]({link}#summary))."]


def _tables(rows: list[Row], base: Path, literal: bool) -> list[str]:
    """The two scannable tables: the paper's claims, then the other findings."""
    head = "| id | {what} | paper | this run | {verdict} | figure |"
    claims = [r for r in rows if r.id in CLAIMS]
    others = [r for r in rows if r.id not in CLAIMS]
    lines = ["", "## The paper's claims", "",
             "One line per claim; the verdict is agree, differ or not testable, by the rule in "
             "the row's section (click its id).", "",
             head.format(what="claim", verdict="verdict"), "|---|---|---|---|---|---|"]
    for r in claims:
        lines.append(f"| [{r.id}](#{anchor(r.id)}) | {CLAIMS[r.id]} | {_cell(r.paper)} | "
                     f"{_cell(_headline_cell(r))} | **{_verdict_cell(r)}** | "
                     f"{_figure_cell(r, base)} |")
    lines += ["", "## Findings beyond the paper's claims", "",
              "What this replication measured to explain the verdicts: naive predictors, the "
              "fuel's decomposition, the whole road, where the platoon stands, the ablations.",
              "", head.format(what="finding", verdict="result"), "|---|---|---|---|---|---|"]
    for r in others:
        lines.append(f"| [{r.id}](#{anchor(r.id)}) | {FINDINGS.get(r.id, r.id)} | "
                     f"{_cell(clip(r.paper, 120))} | {_cell(_headline_cell(r))} | "
                     f"{_cell(clip(r.short or r.verdict, 200))} | {_figure_cell(r, base)} |")
    return lines


def _list(text: str) -> list[str]:
    """A long ``a; b; c`` as a list, a short one as it is."""
    parts = text.split("; ")
    if len(parts) < 4:
        return [text]
    return [""] + [f"  - {p}" for p in parts]


def _sections(rows: list[Row], base: Path, literal: bool, seen: tuple[str, ...] = ()
              ) -> list[str]:
    """One section per row: the full numbers, the verdict, its rule, why, what it rests on
    and the figure, embedded where it first appears (``seen``: links embedded before)."""
    lines = ["", "## Every row in detail"]
    shown = set(seen)
    for r in rows:
        words = CLAIMS.get(r.id) or FINDINGS.get(r.id, "")
        lines += ["", f"### {r.id}", "", f"*{words}*" if words else "", "",
                  f"- **paper**: {r.paper}"]
        ours = _list(r.ours)
        lines += [f"- **this run**: {ours[0]}"] + ours[1:]
        lines += [f"- **verdict**: {r.verdict}", f"- **rule**: {r.rule}"]
        why = _why(r, literal)
        if why:
            lines += [f"- **why (interpretation)**: {why}"]
        lines += [f"- **rests on**: {r.rests_on}"]
        if r.figure:
            if (base / r.figure).exists() and r.figure in shown:
                lines += [f"- **figure**: [{Path(r.figure).stem}]({r.figure}) (shown above)"]
            elif (base / r.figure).exists():
                shown.add(r.figure)
                lines += ["", f"![{r.id}: {words}]({r.figure})"]
            else:
                lines += [f"- **figure**: `{r.figure}` (not drawn in this run)"]
    return lines


def repo_link(target: str, base: Path) -> str:
    """The link to ``target`` (a path relative to the repository's root) from a report in
    ``base``: relative, so that it resolves from wherever the report is written."""
    return Path(os.path.relpath(repo_root() / target, Path(base).resolve())).as_posix()


def _header(p: Profile, base: Path) -> list[str]:
    assumptions = repo_link("docs/assumptions.md", base)
    lines = ["# Replication report", "",
             f"*{SIGN_CONVENTION}*", "",
             "Zou, Jin, Xiong, *Dyna-Style Learning with A Macroscopic Model for Vehicle "
             "Platooning in Mixed-Autonomy Traffic*: each claim of the paper against this "
             "run. Regenerated by `notebooks/06_report.ipynb` from the result tables; every "
             "value below was computed in the run described under Provenance. Assumptions: "
             f"[docs/assumptions.md]({assumptions}).", ""]
    if p.name != "paper":
        paper = get_profile("paper")
        lines += [f"**This run used the `{p.name}` profile**: {p.train_steps:,} training steps x "
                  f"{len(p.seeds)} seeds per algorithm, {len(p.eval_episodes)} evaluation "
                  f"episodes, against the paper's {paper.train_steps:,} x {len(paper.seeds)}. "
                  "`make reproduce` runs the `paper` profile and rewrites this file.", ""]
    return lines


def build_report(profile: Profile | str, results: Path, out: Path | None = None,
                 wall_time_s: float | None = None) -> str:
    """Render the report as markdown from ``results`` (``data/results/<profile>``).

    The report opens with its summary (:func:`summary_lines`), then the table of the paper's
    claims and the table of the other findings (short cells, linked to their sections), one
    section per row with its figure embedded, the studies with overrides, the ablations and
    the provenance. Figure links are relative to the folder of ``out`` (the repository's
    root if ``out`` is not given), so they resolve wherever the report is written.

    Args:
        profile: the profile the results come from.
        results: folder of the result tables.
        out: file to write the markdown to (atomically), if given.
        wall_time_s: total wall time of the run, for the provenance.

    Returns:
        The markdown text.

    Raises:
        MissingArtifact: a table a row needs is missing (named, with its notebook).
    """
    from replication.io import atomic_write_json, atomic_write_text

    p = get_profile(profile)
    base = Path(out).parent if out is not None else repo_root()
    ctx = Context(p, Artifacts.of(p.key, Path(results)), link_base=base)
    prov = _provenance(ctx, wall_time_s)
    rows = report_rows(ctx)
    lines = _header(p, base) + summary_lines(rows, base, ctx.figure("forest"))
    lines += where_lines(ctx, rows, base)  # issue 35: on the first screen, after the summary
    lines += _tables(rows, base, ctx.literal) + _sections(rows, base, ctx.literal,
                                                          (ctx.figure("forest"),))
    lines += _studies_section(Path(results), base)
    lines += _controllers_section(p, Path(results))
    lines += _ablations_section(ctx.art.studies, study_standing(ctx), ctx)
    lines += ["", "## Provenance", ""] + [f"- **{k}**: {v}" for k, v in prov.items()]
    notes = Path(results) / "notes.json"
    if notes.exists():
        lines += ["", "## Notes", ""] + [f"- {n}" for n in json.loads(notes.read_text())]
    text = "\n".join(lines) + "\n"
    if out is not None:
        atomic_write_text(Path(out), text)
        atomic_write_json(Path(results) / "provenance.json", prov)
    return text


def refresh_parent(p: Profile, readme: bool = True) -> list[Path]:
    """After a study with overrides (``p.custom``), rewrite its parent profile's reports so
    that their section "Under other choices" lists it: ``data/results/<parent>/report.md``
    and, for the ``paper`` profile of the repository's own data folder, ``REPORT.md`` (and
    README.md's summary). A parent whose tables are missing (never run here) is left alone.

    Returns:
        The reports rewritten.
    """
    from replication.pipeline.artifacts import MissingArtifact
    from replication.pipeline.experiments import results_dir

    if not p.custom:
        return []
    parent = get_profile(p.name)
    results = results_dir(parent)
    timings = results / "timings.json"
    wall = sum(json.loads(timings.read_text()).values()) if timings.exists() else None
    committed = results.resolve() == (repo_root() / "data" / "results" / "paper").resolve()
    outs = [results / "report.md"] + ([repo_root() / "REPORT.md"] if committed else [])
    try:
        for out in outs:
            build_report(parent, results, out=out, wall_time_s=wall)
    except MissingArtifact:
        return []
    if readme and committed:
        update_readme(parent, results, repo_root() / "README.md")
    return outs


README_BEGIN = "<!-- summary: written by notebooks/06_report.ipynb from REPORT.md's rows -->"


README_END = "<!-- end of summary -->"


def update_readme(profile: Profile | str, results: Path, readme: Path,
                  link: str = "REPORT.md") -> bool:
    """Rewrite the summary block of ``readme`` (between :data:`README_BEGIN` and
    :data:`README_END`) with :func:`readme_summary` of the profile's rows.

    Returns:
        Whether the file has the block (and so was rewritten where it changed).
    """
    from replication.io import atomic_write_text

    if not Path(readme).exists():
        return False
    text = Path(readme).read_text()
    if README_BEGIN not in text or README_END not in text:
        return False
    p = get_profile(profile)
    ctx = Context(p, Artifacts.of(p.key, Path(results)), link_base=Path(readme).parent)
    block = "\n".join([README_BEGIN, *readme_summary(report_rows(ctx), link), README_END])
    head, rest = text.split(README_BEGIN, 1)
    new = head + block + rest.split(README_END, 1)[1]
    if new != text:
        atomic_write_text(Path(readme), new)
    return True
