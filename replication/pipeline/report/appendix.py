"""The report's sections after its rows: the studies run with overrides ("Under other
choices"), the controllers evaluated on the benchmark, and the ablations' table of the
training studies with their verdicts and figures.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.io import repo_root
from replication.pipeline.report.base import Context
from replication.pipeline.report.studies import _share
from replication.pipeline.report.text import _change, _ci, _finite, _fmt, _less
from replication.profiles import Profile, get_profile


def _studies(results: Path) -> list[tuple[Path, dict[str, Any], pd.DataFrame]]:
    """The study folders beside ``results`` whose evaluation finished."""
    found = []
    for folder in sorted(results.parent.iterdir()) if results.parent.exists() else []:
        prof, summ = folder / "profile.json", folder / "evaluation_summary.csv"
        if folder == results or not prof.exists() or not summ.exists():
            continue
        desc = json.loads(prof.read_text())
        if desc.get("custom"):  # through the folder's manifest (an edit is an error)
            from replication.pipeline.artifacts import Artifacts

            found.append((folder, desc,
                          Artifacts.of(folder.name, folder).read("evaluation_summary")))
    return found


def user_overrides(desc: dict[str, Any] | Profile) -> str:
    """``inflow=3300, window=900``: the fields a study changed against its named profile
    (its ``profile.json`` or the :class:`Profile`), leaving out the profile's own settings
    (the quick profile's agent fields, ...); empty for a named profile."""
    if isinstance(desc, Profile):
        desc = json.loads(json.dumps({**dataclasses.asdict(desc), "key": desc.key},
                                     default=str))
    if not desc.get("custom"):
        return ""
    base = json.loads(json.dumps(dataclasses.asdict(get_profile(desc["name"])), default=str))
    parts = []
    for group in ("env", "agent"):
        own = {k: v for k, v in base.get(group, [])}
        parts += [f"{k}={v}" for k, v in desc.get(group, []) if own.get(k, object()) != v]
    for k, v in (desc.get("evaluation") or {}).items():
        if base["evaluation"].get(k) != v:
            parts.append(f"{k}={v}")
    if desc.get("eval_states", base["eval_states"]) != base["eval_states"]:
        parts.append(f"eval_states={desc['eval_states']}")
    return ", ".join(parts)


def _study_line(folder: Path, desc: dict[str, Any], summ: pd.DataFrame,
                base: Path | None = None) -> str:
    def row(method: str) -> dict[str, Any] | None:
        r = summ[summ["method"] == method]
        return None if r.empty else r.iloc[0].to_dict()

    def red(r: dict[str, Any] | None) -> str:
        if not r or "fuel_reduction_of_means_pct" not in r:
            return "n/a"
        return _less(r["fuel_reduction_of_means_pct"]) + _ci(r, "fuel_reduction_of_means_pct")

    changes = user_overrides(desc)
    krauss = row("krauss")
    states = int(krauss["n"]) if krauss and "n" in krauss else desc.get("eval_states")
    budget = (f"{desc['train_steps'] / 1000:.0f}k x {len(desc['seeds'])} seeds, "
              f"{states} held-out states")
    kr, dy, dq = row("krauss"), row("dyna"), row("dqn")
    reward = f"{_fmt(dy['reward_mean'])} / {_fmt(kr['reward_mean'])}" if dy and kr else "n/a"
    cong = (f"{100 * kr['share_congested_mean']:.0f} % / {100 * dy['share_congested_mean']:.0f} %"
            if dy and kr and "share_congested_mean" in dy else "n/a")
    tts = (_change(dy, "tts_vehh_reduction_pct") if _finite(dy, "tts_vehh_reduction_pct")
           else "n/a")
    dis = (f"{dy['discharged_diff']:+.1f} [{dy['discharged_diff_ci_low']:+.1f}, "
           f"{dy['discharged_diff_ci_high']:+.1f}]" if _finite(dy, "discharged_diff_ci_low")
           else "n/a")
    prov_path = folder / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
    import os

    if prov.get("commit") and (folder / "report.md").exists():
        link = Path(os.path.relpath((folder / "report.md").resolve(),
                                    Path(base if base is not None else repo_root()).resolve()))
        run = f"{prov['commit']}, {prov.get('date', 'date not recorded')}, " \
              f"[report]({link.as_posix()})"
    else:  # its notebook 06 has not run: no provenance and no report to link to
        run = (f"no report yet (`python -m replication reproduce --profile {desc['name']} "
               f"--only 06` with its overrides writes it)")
    return (f"| {folder.name} | {changes} | {budget} | {red(dy)} | {red(dq)} | {reward} | "
            f"{cong} | {tts} | {dis} | {run} |")


def _studies_section(results: Path, base: Path | None = None) -> list[str]:
    """Headline numbers of the studies with overrides found beside ``results``.

    A study is a ``data/results/<profile>-<hash>/`` folder that a run with ``--set`` or
    ``--agent`` wrote (``profile.json`` with ``custom`` true) and whose evaluation finished;
    its numbers are recomputed here from its own tables, and its provenance is the one its
    own notebook 06 recorded.
    """
    studies = _studies(results)
    if not studies:
        return []
    lines = ["", "## Under other choices", "",
             "Studies of this repository run with overrides (`python -m replication reproduce "
             "--set ...`), each from its own run (its commit and date below). They give the "
             "headline numbers under another choice of an assumption; their full reports are "
             "`data/results/<study>/report.md`.", "",
             "| study | overrides | budget | Dyna-Q episode fuel: reduction vs Krauss (A16) | "
             "DQN episode fuel: reduction vs Krauss | reward Dyna-Q / Krauss | congested share "
             "Krauss / Dyna-Q | Dyna-Q total time spent: reduction vs Krauss | Dyna-Q vehicles "
             "past the drop: gain vs Krauss (veh) | run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    return lines + [_study_line(*s, base=base) for s in studies]


def _controllers_section(p: Profile, results: Path) -> list[str]:
    """"Controllers on this benchmark": the leaderboard of the profile's held-out states
    (:func:`replication.pipeline.benchmark.leaderboard`) when anyone's controller has been
    evaluated on them (``python -m replication evaluate``, ``<results>/controllers/``);
    nothing otherwise."""
    from replication.pipeline.artifacts import MissingArtifact
    from replication.pipeline.benchmark import (
        evaluated_folders,
        leaderboard,
        leaderboard_markdown,
        read_result,
    )

    # every evaluated folder through its manifest: a damaged one is an error, not a gap
    metas = [read_result(d)[0] for d in evaluated_folders(results / "controllers")]
    if not any(m.get("states") == p.eval_states for m in metas):
        return []
    try:
        board = leaderboard(p)
    except MissingArtifact:  # the project's own evaluation is not written yet
        return []
    if not (board["source"] == "evaluated").any():
        return []
    return ["", "## Controllers on this benchmark", "",
            "Every controller evaluated on this profile's paired held-out states with "
            "`python -m replication evaluate` or `replication.evaluate_controller` "
            "(docs/benchmark.md says how to add one), beside the project's own:", "",
            leaderboard_markdown(board, p.key, p.eval_states)]


def _mean_ci(r: pd.Series, metric: str, digits: int = 0, scale: float = 1.0) -> str:
    if metric == "timeout_free_step" and not bool(r.get("timeout_line_marks", True)):
        return "n/a"  # the -3000 line does not split this variant's timeouts from arrivals
    m = r.get(f"{metric}_mean", float("nan"))
    if not np.isfinite(m):
        return "never" if metric.endswith("step") else "n/a"
    lo, hi = r.get(f"{metric}_ci_low", float("nan")), r.get(f"{metric}_ci_high", float("nan"))
    ci = f" [{lo / scale:.{digits}f}, {hi / scale:.{digits}f}]" if np.isfinite(lo) else ""
    n = r.get(f"{metric}_n", float("nan"))
    seeds = r.get("seeds_done", float("nan"))
    part = (f" ({int(n)} of {int(seeds)} seeds)" if np.isfinite(n) and np.isfinite(seeds)
            and n < seeds else "")
    return f"{m / scale:.{digits}f}{ci}{part}"


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f}" if np.isfinite(seconds) else "n/a"


def _ablations_section(folder: Path, standing: dict[str, pd.DataFrame],
                       ctx: Context | None = None) -> list[str]:
    """The training studies of issue 13 (``data/results/studies/<study>/``), one table row
    per variant: what each study asks, its budget and commit, and the learning speed; then
    every study's figure (``figures/study_<study>.png``, where drawn).

    Args:
        folder: the studies folder.
        standing: each study's standing table (:func:`study_standing`), by study name.
        ctx: the report's context, for the figures' links (None: no figures).
    """
    found = sorted(folder.glob("*/summary.csv")) if folder.exists() else []
    if not found:
        return []
    lines = ["", "## Ablations (training studies)", "",
             "Each study trains its variants over seeds with one budget "
             "(`python -m replication study NAME`, docs/studies.md); finished runs are reused. "
             "Steps are real environment steps, with the mean over seeds and a 95 % bootstrap "
             "interval over seeds; \"timeout-free\" is the first episode end after which the "
             "10-episode mean reward never falls to -3000 again (A15; n/a where that line does "
             "not split the variant's timed-out episodes from its arrivals), \"last timeout\" the "
             "end of the last episode that timed out; \"stands past the drop\" the share of "
             "the held-out evaluation steps with the platoon below 0.5 m/s past the lane drop "
             "(B-standing in the studies), \"min per run\" the mean training wall time (a "
             "batch's divided by its seeds)." + (
                 "" if ctx is None or ctx.profile.key == "paper" else
                 f" These are the committed studies' runs (data/results/studies/), the same "
                 f"in every profile's report: not the `{ctx.profile.key}` profile's."), "",
             "| study | variant | seeds | timeout-free from (k steps) | last timeout (k steps) "
             "| mean reward, first 20k | final reward | stands past the drop | min per run "
             "| budget | run |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for path in found:
        summ = pd.read_csv(path)
        st = (standing[path.parent.name].set_index("variant")
              if path.parent.name in standing else pd.DataFrame())
        spec = json.loads((path.parent / "study.json").read_text())
        prov = spec.get("provenance", {})
        run = f"{prov.get('commit', '?')}, {prov.get('date', '?')}"
        planned = pd.Series([x["variant"] for x in spec.get("runs", [])]).value_counts()
        for _, r in summ.iterrows():
            if not r.get("seeds_done", 0):
                continue
            seeds = int(planned.get(r["variant"], len(spec["seeds"])))  # its own (TEN_SEEDS)
            budget = f"{spec['budget'] / 1000:.0f}k x {seeds} seeds"
            lines.append(f"| {spec['name']} | {r['variant']} | {int(r['seeds_done'])} | "
                         f"{_mean_ci(r, 'timeout_free_step', 1, 1000.0)} | "
                         f"{_mean_ci(r, 'last_timeout_step', 1, 1000.0)} | "
                         f"{_mean_ci(r, 'early_reward')} | {_mean_ci(r, 'final_reward')} | "
                         f"{_share(st.loc[r['variant']]) if r['variant'] in st.index else 'n/a'}"
                         f" | {_minutes(r.get('wall_time_s_mean', np.nan))} | "
                         f"{budget} | {run} |")
    from replication.pipeline.verdicts import ablations_text, primary_text, read_primary

    primary = read_primary(folder)
    first = [t for t in (primary_text(primary, "confirmatory"),
                         primary_text(primary, "exploratory")) if t]
    if first:  # issue 36: the pre-registered primary result first, then the families
        lines += ["", "### The pre-registered primary test (issue 36, docs/studies.md)", ""]
        lines += [f"- {t}" for t in first]
    tests = ablations_text(folder)
    if tests is not None:
        lines += ["", "### Verdicts: exact tests, Holm-corrected within each question's family "
                      "(issues 20, 36)", "", tests.headline, ""] + tests.body
    if ctx is not None:
        for path in found:
            name = path.parent.name
            link = ctx.figure(f"study_{name}")
            base = ctx.link_base if ctx.link_base is not None else repo_root()
            if (base / link).exists():
                lines += ["", f"![study {name}: reward against real steps, and the steps to "
                              f"timeout-free with 95 % intervals over seeds]({link})"]
    return lines
