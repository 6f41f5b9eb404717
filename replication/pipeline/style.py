"""One style for every figure: each controller's colour, marker and display name, the
predictors' and parameter sets' colours, the lane drop's mark and the density colour scale.

Every function of :mod:`replication.pipeline.plots` takes its colours from here, so a
controller looks the same in every figure (Fig. 4's DQN is Fig. 5's DQN) and the report's
text uses the same names (:data:`METHODS`).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MethodStyle", "METHODS", "METHOD_ORDER", "method_style", "PREDICTORS",
           "LANE_DROP", "DENSITY_CMAP", "DENSITY_VMAX", "CONGESTION_CONTOUR", "PAPER_MARK",
           "SIGN_CONVENTION", "REDUCTION", "GAIN", "COMPARISONS", "comparison_label",
           "reduction_label", "gain_label", "FORBIDDEN_SIGN_WORDS"]


@dataclass(frozen=True)
class MethodStyle:
    """How one controller is drawn and named.

    Attributes:
        name: the display name (legends, the report's tables).
        colour: a matplotlib colour.
        marker: a matplotlib marker.
    """

    name: str
    colour: str
    marker: str


METHODS: dict[str, MethodStyle] = {
    "krauss": MethodStyle("Krauss", "black", "s"),
    "dyna": MethodStyle("Dyna-Q", "tab:blue", "o"),
    "dqn": MethodStyle("DQN", "tab:orange", "^"),
    "no_platoon": MethodStyle("no platoon", "tab:green", "D"),
    "max_accel": MethodStyle("max. acceleration", "tab:red", "v"),
    "speed_hold": MethodStyle("speed hold", "tab:purple", "P"),
    "random": MethodStyle("random", "tab:gray", "X"),
    "stand_entry": MethodStyle("stand at the entry", "tab:olive", "*"),
    "sb3 dqn": MethodStyle("Stable-Baselines3 DQN", "tab:brown", "<"),
}
"""Every controller by its key in the result tables (``method`` column)."""

METHOD_ORDER: tuple[str, ...] = ("dyna", "dqn", "no_platoon", "max_accel", "speed_hold",
                                 "random")
"""The controllers compared with Krauss, in the order of every figure and table."""


def method_style(method: str) -> MethodStyle:
    """The style of ``method``: a key of :data:`METHODS` or its display name; an unknown
    method gets its own name, a grey line and a dot."""
    if method in METHODS:
        return METHODS[method]
    for s in METHODS.values():
        if s.name == method:
            return s
    return MethodStyle(str(method), "0.5", ".")


PREDICTORS: dict[str, dict[str, str]] = {
    "kalman": {"label": "model, Kalman-updated online", "color": "tab:blue"},
    "kalman_final": {"label": "model, Kalman parameters at the episode's end (in-sample)",
                     "color": "tab:cyan"},
    "untrained": {"label": "model, untrained parameters", "color": "tab:red"},
    "persistence": {"label": "persistence: nothing changes", "color": "0.3"},
}
"""The one-step and multi-step predictors of the model validation."""

LANE_DROP: dict[str, object] = {"color": "tab:red", "ls": "--", "lw": 1.2,
                                "label": "lane drop (3 -> 2 lanes)"}
"""How the lane drop is marked on every road figure, heat map and trajectory."""

DENSITY_CMAP = "viridis"
"""The colour map of every density panel."""

DENSITY_VMAX = 20.0
"""The top of every density panel's colour scale, veh/cell: about the jam density of a
50 m cell of three lanes (7.5 m per standing vehicle), so that panels of different figures
compare; a denser cell is drawn in the top colour (the colour bar says so)."""

CONGESTION_CONTOUR: dict[str, object] = {"colors": "w", "linewidths": 0.8}
"""The 10 veh/cell contour (the paper's congestion threshold, Fig. 6)."""

PAPER_MARK: dict[str, object] = {"color": "0.25", "ls": ":", "lw": 1.2}
"""A value the paper states (Fig. 4's ~20k and > 100k steps, Fig. 6's shares)."""


SIGN_CONVENTION = ("Sign convention: every comparison with Krauss is on the same held-out "
                   "states and positive is better: a reduction vs Krauss (less fuel, less "
                   "time spent) or a gain vs Krauss (more vehicles past the lane drop).")
"""The one line that states the sign of every table, figure, leaderboard, command output and
sentence (top of REPORT.md, docs/benchmark.md and ``python -m replication evaluate``)."""

REDUCTION = "reduction vs Krauss"
"""The phrase of every comparison of a cost (fuel, time spent): positive = less than Krauss."""

GAIN = "gain vs Krauss"
"""The phrase of every comparison of a good (vehicles discharged): positive = more than
Krauss."""

FORBIDDEN_SIGN_WORDS: tuple[str, ...] = ("change vs", "change against", "minus krauss",
                                         "- krauss", "difference from krauss",
                                         "krauss minus", "- f_k")
"""Phrasings of a comparison with Krauss whose sign a reader has to guess; no figure label or
table header carries them (tests/test_signs.py)."""


def reduction_label(what: str, unit: str = "%") -> str:
    """``"<what>: reduction vs Krauss (<unit>)"``: the label of a cost's comparison."""
    return f"{what}: {REDUCTION} ({unit})"


def gain_label(what: str, unit: str) -> str:
    """``"<what>: gain vs Krauss (<unit>)"``: the label of a good's comparison."""
    return f"{what}: {GAIN} ({unit})"


COMPARISONS: dict[str, str] = {
    "fuel_reduction_of_means_pct": reduction_label("episode fuel, k(v)"),
    "tts_vehh_reduction_pct": reduction_label("road's total time spent"),
    "fuel_all_backlog_L_reduction_pct": reduction_label("road's fuel, backlog charged"),
    "fuel_all_L_reduction_pct": reduction_label("road's fuel, no backlog"),
    "kv_window_L_reduction_pct": reduction_label("k(v) fuel over the window"),
    "discharged_diff": gain_label("vehicles past the lane drop", "veh"),
}
"""The comparisons with Krauss by their column in the result tables (``evaluation_summary.csv``,
a controller's ``summary.csv``), each with the one header the leaderboard, the ``evaluate``
table and the notebooks' tables give it."""


def comparison_label(column: str) -> str:
    """The shared header of the comparison column ``column`` (:data:`COMPARISONS`).

    Raises:
        KeyError: ``column`` is not a comparison column.
    """
    return COMPARISONS[column]
