"""Figures of the replication, as flat functions of data (DataFrames or CSV paths).

Figure code only reads results, it never simulates. Every function draws on a
:class:`matplotlib.figure.Figure` rendered by the Agg canvas (no pyplot, no global
backend state, so importing this package inside a notebook changes nothing), saves a PNG
and returns its path.

The figures by family, each in its module, with the style they share in
:mod:`replication.pipeline.style` and the canvas in
:mod:`~replication.pipeline.plots.canvas`: the model (:mod:`~replication.pipeline.plots.model`),
the road (:mod:`~replication.pipeline.plots.road`), learning and the studies
(:mod:`~replication.pipeline.plots.learning`), the evaluation's fuel and forest
(:mod:`~replication.pipeline.plots.fuel`). Every figure is importable from here as before.
"""

from __future__ import annotations

from replication.pipeline.plots.canvas import _DPI as _DPI
from replication.pipeline.plots.canvas import _new_figure as _new_figure
from replication.pipeline.plots.canvas import _read as _read
from replication.pipeline.plots.canvas import _save as _save
from replication.pipeline.plots.fuel import (
    FOREST_MEASURES,
    plot_forest,
    plot_fuel_decomposition,
    plot_fuel_rate,
    plot_fuel_rate_all,
)
from replication.pipeline.plots.fuel import _forest_rows as _forest_rows
from replication.pipeline.plots.fuel import _method_label as _method_label
from replication.pipeline.plots.learning import _study_curves as _study_curves
from replication.pipeline.plots.learning import (
    copy_study_figures,
    plot_learning_curves,
    plot_study,
)
from replication.pipeline.plots.learning import plot_policy_curves as plot_policy_curves
from replication.pipeline.plots.learning import plot_survival as plot_survival
from replication.pipeline.plots.model import _PARAM_STYLE as _PARAM_STYLE
from replication.pipeline.plots.model import _PREDICTOR_STYLE as _PREDICTOR_STYLE
from replication.pipeline.plots.model import (
    plot_multistep,
    plot_predictor_horizons,
    plot_speed_error,
    plot_speed_error_predictors,
)
from replication.pipeline.plots.road import LIMIT_FLOOR_PCT as LIMIT_FLOOR_PCT
from replication.pipeline.plots.road import (
    LIMIT_PLANS,
    lane_drop_cell,
    plot_capacity,
    plot_capacity_drop,
    plot_density_heatmaps,
    plot_limit,
    plot_limit_bracket,
    plot_network_sweep,
    plot_road,
    plot_trajectories,
    sweep_positions,
)
from replication.pipeline.plots.road import _density_legend as _density_legend
from replication.pipeline.plots.road import _density_panel as _density_panel

__all__ = ["plot_speed_error", "plot_multistep", "plot_road", "plot_capacity",
           "plot_capacity_drop",
           "plot_density_heatmaps", "plot_learning_curves", "plot_fuel_rate",
           "plot_fuel_rate_all", "plot_trajectories", "plot_network_sweep",
           "plot_speed_error_predictors", "plot_predictor_horizons", "plot_study",
           "FOREST_MEASURES", "plot_forest", "plot_fuel_decomposition", "copy_study_figures",
           "LIMIT_PLANS", "plot_limit", "plot_limit_bracket", "lane_drop_cell", "sweep_positions"]
