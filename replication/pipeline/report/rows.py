"""The report's rows in the report's order (:data:`ROWS`, the one place a row is
registered) and the interpretations of every family, by row id."""

from __future__ import annotations

from collections.abc import Callable

from replication.pipeline.report import fuel, learning, model, road
from replication.pipeline.report.base import Context, Row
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

ROWS: list[Callable[[Context], Row | None]] = [
    row_t1_density, row_t1_speed, row_t1_persistence, row_f3, row_f3_first_step, row_f4,
    row_f4_studies,
    row_r_reward, row_r_fuel,
    row_r_fuel_references, row_r_fuel_decomposed, row_r_fuel_convention,
    row_r_fuel_trainstates, row_f5, row_f6, row_n_tts, row_n_fuel, row_n_discharge,
    row_n_sweep, row_capacity_drop, row_limit, row_map, row_behaviour, row_standing_studies,
]
"""The report's rows in order; each returns None where it does not apply to the profile."""


def report_rows(ctx: Context) -> list[Row]:
    """Every row of :data:`ROWS` that applies."""
    return [r for r in (f(ctx) for f in ROWS) if r is not None]


_WHY: dict[str, dict[str, str]] = {**model.WHY, **learning.WHY, **fuel.WHY, **road.WHY}
"""Every family's interpretations by row id (:data:`replication.pipeline.report.model.WHY`
...), used where a row gives no measured ``why``."""

_WHY_LITERAL: dict[str, dict[str, str]] = {**model.WHY_LITERAL, **fuel.WHY_LITERAL,
                                           **road.WHY_LITERAL}
"""Explanations that replace those of :data:`_WHY` on the literal (``paper``) variant."""
