"""The report's rows in the report's order (:data:`ROWS`, the one place a row is
registered) and the interpretations of every family, by row id."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from replication.pipeline.report import fuel, learning, model, road
from replication.pipeline.report.base import Context, Row, not_decided
from replication.pipeline.report.behaviour import row_behaviour
from replication.pipeline.report.fuel import (
    row_f5,
    row_r_fuel,
    row_r_fuel_convention,
    row_r_fuel_decomposed,
    row_r_fuel_references,
    row_r_fuel_trainstates,
    row_r_reward,
)
from replication.pipeline.report.learning import row_f4
from replication.pipeline.report.model import (
    row_f3,
    row_f3_first_step,
    row_t1_density,
    row_t1_persistence,
    row_t1_speed,
)
from replication.pipeline.report.road import (
    row_capacity_drop,
    row_f6,
    row_limit,
    row_n_discharge,
    row_n_fuel,
    row_n_sweep,
    row_n_tts,
)
from replication.pipeline.report.studies import row_f4_studies, row_standing_studies
from replication.pipeline.report.where import row_map
from replication.studies.stats import ALPHA, min_p_paired

ROWS: list[Callable[[Context], Row | None]] = [
    row_t1_density, row_t1_speed, row_t1_persistence, row_f3, row_f3_first_step, row_f4,
    row_f4_studies,
    row_r_reward, row_r_fuel,
    row_r_fuel_references, row_r_fuel_decomposed, row_r_fuel_convention,
    row_r_fuel_trainstates, row_f5, row_f6, row_n_tts, row_n_fuel, row_n_discharge,
    row_n_sweep, row_capacity_drop, row_limit, row_map, row_behaviour, row_standing_studies,
]
"""The report's rows in order; each returns None where it does not apply to the profile."""


PAIRED_ROWS: frozenset[str] = frozenset({
    "R-reward", "R-fuel", "R-fuel vs references", "R-fuel decomposed", "R-fuel by convention",
    "R-fuel on training states", "F5", "F6", "N-TTS", "N-fuel", "N-discharge", "B-standing"})
"""Rows whose rule reads a paired comparison with Krauss over the profile's held-out states
(``eval_states``; N-sweep: the sweep's ``evaluation.sweep_states``)."""

STUDY_ROWS: frozenset[str] = frozenset({"F4 explained", "B-standing in the studies"})
"""Rows read from the committed training studies (``data/results/studies/``), which every
profile's report shares: on any profile but ``paper`` they say whose rows they are."""


def decidable_states(n: int, alpha: float = ALPHA) -> bool:
    """Whether a paired comparison over ``n`` states can decide at ``alpha``: the exact paired
    sign-flip test, the exact counterpart of the rows' paired bootstrap interval, reaches
    ``p < alpha`` at best (every state one way) only from n = 6 at 0.05
    (:func:`replication.studies.stats.min_p_paired`); below, a bootstrap interval that
    excludes 0 is an artefact of the few states."""
    return min_p_paired(n) < alpha


def sample_gate(ctx: Context, row: Row) -> Row:
    """``row`` as the profile's sample allows: a paired row over too few states (by
    :func:`decidable_states`) has the verdict "not decided at this sample (n = ...)"; a row of
    the committed studies on another profile than ``paper`` says whose runs it reads."""
    p = ctx.profile
    n = (p.evaluation.sweep_states if row.id == "N-sweep" else p.eval_states)
    if (row.id in PAIRED_ROWS or row.id == "N-sweep") and not decidable_states(n) \
            and not row.verdict.startswith("not "):
        what = f"{n} held-out state{'s' if n != 1 else ''}"
        verdict = not_decided(what)
        return dataclasses.replace(
            row, verdict=verdict, short=verdict, why_key="",
            why=(f"the rule's paired comparison over {what} cannot decide at the 5 % level "
                 f"(an exact paired test's smallest p is {min_p_paired(n):.2f}); the numbers "
                 f"are shown, the verdict is left to a profile with at least 6 states (paper: "
                 f"64)"),
            rule=f"{row.rule} (decided only from 6 paired states)")
    if row.id in STUDY_ROWS and p.key != "paper":
        whose = " (the committed studies' runs, data/results/studies/, not this profile's)"
        return dataclasses.replace(row, headline=(row.headline or row.ours) + whose,
                                   ours=row.ours + whose)
    return row


def report_rows(ctx: Context) -> list[Row]:
    """Every row of :data:`ROWS` that applies, through :func:`sample_gate`."""
    return [sample_gate(ctx, r) for r in (f(ctx) for f in ROWS) if r is not None]



_WHY: dict[str, dict[str, str]] = {**model.WHY, **learning.WHY, **fuel.WHY, **road.WHY}
"""Every family's interpretations by row id (:data:`replication.pipeline.report.model.WHY`
...), used where a row gives no measured ``why``."""

_WHY_LITERAL: dict[str, dict[str, str]] = {**model.WHY_LITERAL, **fuel.WHY_LITERAL,
                                           **road.WHY_LITERAL}
"""Explanations that replace those of :data:`_WHY` on the literal (``paper``) variant."""
