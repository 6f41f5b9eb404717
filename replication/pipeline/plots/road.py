"""The road's figures: the scenario, its capacity, the density heatmaps, the platoon's
trajectories, the controllability sweep over demands and the road's limit."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from replication.pipeline import style as st
from replication.pipeline.plots.canvas import _new_figure, _read, _save


def plot_capacity_drop(runs: pd.DataFrame | str | Path, summary: pd.DataFrame | str | Path,
                       path: str | Path) -> Path:
    """Each road's capacity drop: flow past the lane drop against demand, per run (the flow
    of runs that did not break down; the queue discharge of those that did), the capacity C
    and the queue discharge q_d, and the probability of breakdown below.

    Args:
        runs: :func:`replication.studies.capacity.drop_runs` rows of every road.
        summary: :func:`replication.studies.capacity.drop_summary` of them.
        path: PNG file to write.
    """
    from replication.studies.capacity import breakdown_curve

    df, summ = _read(runs), _read(summary)
    roads = list(dict.fromkeys(df["variant"]))
    fig = _new_figure(3.3 * len(roads) + 0.6, 5.0)
    axes = fig.subplots(2, len(roads), sharex=True, squeeze=False,
                        gridspec_kw={"height_ratios": (2.2, 1.0)})
    curve = breakdown_curve(df)
    for j, road in enumerate(roads):
        g = df[df["variant"] == road]
        ok = g[~g["broke_down"].astype(bool)]
        bad = g[g["broke_down"].astype(bool)]
        ax = axes[0, j]
        ax.plot(ok["demand"], ok["pre_flow"], "o", ms=3, color="tab:blue",
                label="no breakdown: flow")
        ax.plot(bad["demand"], bad["discharge"], "x", ms=4, color="tab:red",
                label="broke down: queue discharge")
        lo, hi = float(g["demand"].min()), float(g["demand"].max())
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.8, ls=":", label="flow = demand")
        r = summ[summ["variant"] == road].iloc[0]
        title = road
        if np.isfinite(r["capacity"]):
            ax.axhline(r["capacity"], color="tab:blue", lw=0.8, ls="--")
        if np.isfinite(r["discharge"]):
            ax.axhline(r["discharge"], color="tab:red", lw=0.8, ls="--")
        if np.isfinite(r["drop_pct"]):
            title += (f"\nC {r['capacity']:.0f}, q_d {r['discharge']:.0f} veh/h: drop "
                      f"{r['drop_pct']:.1f} % [{r['drop_ci_low']:.1f}, {r['drop_ci_high']:.1f}]")
        else:
            title += "\nno breakdown at any demand"
        ax.set_title(title, fontsize=8)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("flow past the lane drop (veh/h)")
            ax.legend(fontsize=6, loc="upper left")
        c = curve[curve["variant"] == road]
        axes[1, j].plot(c["demand"], c["p_breakdown"], "o-", ms=3, color="k")
        axes[1, j].set_ylim(-0.05, 1.05)
        axes[1, j].set_xlabel("demand (veh/h)")
        axes[1, j].grid(alpha=0.3)
        if j == 0:
            axes[1, j].set_ylabel("P(breakdown)")
    n = int(df.groupby(["variant", "demand"]).size().max())
    fig.suptitle(f"The lane drop's capacity drop, per road ({n} seeds per demand)",
                 fontsize=10)
    return _save(fig, path)


def plot_road(cfg, path: str | Path) -> Path:
    """Fig. 2: the road, its lanes, the lane drop and the 16 cells of the state.

    Args:
        cfg: a :class:`replication.config.ScenarioConfig`.
        path: PNG file to write.
    """
    from matplotlib.patches import Rectangle

    fig = _new_figure(9.0, 2.4)
    ax = fig.add_subplot()
    w = 3.2  # lane width, m (drawn)
    sections = [(0.0, cfg.preheat_length, cfg.preheat_lanes, "#d9d9d9", "preheating"),
                (cfg.preheat_length, cfg.bottleneck_position, cfg.main_lanes, "#bdd7ee",
                 f"{cfg.main_lanes}-lane section"),
                (cfg.bottleneck_position, cfg.road_length, cfg.bottleneck_lanes, "#f8cbad",
                 f"{cfg.bottleneck_lanes}-lane section")]
    top = max(cfg.preheat_lanes, cfg.main_lanes) * w
    for x0, x1, lanes, colour, label in sections:
        y0 = top - lanes * w  # SUMO drops the rightmost lanes: sections align on the left
        ax.add_patch(Rectangle((x0, y0), x1 - x0, lanes * w, facecolor=colour,
                               edgecolor="k", lw=0.8))
        for k in range(1, lanes):
            ax.plot([x0, x1], [y0 + k * w, y0 + k * w], color="w", lw=1.0, ls=(0, (6, 6)))
        ax.text((x0 + x1) / 2, cfg.main_lanes * w + 2.0, label, ha="center", fontsize=8)
    for i, x in enumerate(cfg.cell_edges):
        ax.plot([x, x], [-1.5, 0], color="k", lw=0.6)
        if i < cfg.n_cells:
            ax.text(x + cfg.dx / 2, -3.5, str(i + 1), ha="center", fontsize=6)
    drop = {k: v for k, v in st.LANE_DROP.items() if k != "label"}
    ax.axvline(cfg.bottleneck_position, **drop)
    ax.text(cfg.bottleneck_position + 5, -7.5, "lane drop (bottleneck)", color=drop["color"],
            ha="left", fontsize=8)
    ax.set_xlim(-10, cfg.road_length + 10)
    ax.set_ylim(-9, cfg.main_lanes * w + 5)
    ax.set_yticks([])
    ax.set_xlabel("position (m); numbers below the road: cells of the state")
    return _save(fig, path)


def plot_capacity(sweep: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """Capacity diagram: discharge past the lane drop against the demand.

    Args:
        sweep: table of :func:`replication.studies.calibration.inflow_sweep` (columns ``variant``
            optional, ``inflow``, ``discharge_rate``, ``entered_rate``).
        path: PNG file to write.
    """
    df = _read(sweep)
    if "variant" not in df:
        df = df.assign(variant="")
    fig = _new_figure(5.6, 4.0)
    ax = fig.add_subplot()
    top = float(np.nanmax(df[["inflow", "discharge_rate"]].to_numpy()))
    ax.plot([0, top], [0, top], color="0.6", lw=0.8, ls=":", label="outflow = demand")
    for (variant, g), marker in zip(df.groupby("variant"), "os^v", strict=False):
        m = g.groupby("inflow")[["discharge_rate", "entered_rate"]].mean().reset_index()
        ax.plot(m["inflow"], m["discharge_rate"], marker=marker,
                label=f"{variant}: past the lane drop")
        ax.plot(m["inflow"], m["entered_rate"], marker=marker, ls="--", alpha=0.6,
                label=f"{variant}: inserted")
    ax.set_xlabel("demand (veh/h)")
    ax.set_ylabel("measured flow (veh/h)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _density_panel(ax, rho: np.ndarray, threshold: float, lane_drop_cell: float | None):
    """One density heat map (cell x step) on the common colour scale, with the congestion
    contour and the lane drop; returns the image (for the colour bar)."""
    im = ax.imshow(rho.T, aspect="auto", origin="lower", cmap=st.DENSITY_CMAP, vmin=0,
                   vmax=st.DENSITY_VMAX, extent=(0, rho.shape[0], 0.5, rho.shape[1] + 0.5),
                   interpolation="nearest")
    if np.nanmax(rho) > threshold:
        ax.contour(np.arange(rho.shape[0]) + 0.5, np.arange(1, rho.shape[1] + 1), rho.T,
                   levels=[threshold], **st.CONGESTION_CONTOUR)
    if lane_drop_cell is not None:
        ax.axhline(lane_drop_cell, **st.LANE_DROP)
    return im


def _density_legend(fig: Figure, axes, im, threshold: float, lane_drop: bool,
                    extra: Sequence = ()) -> None:
    """The colour bar and one legend naming the contour, the lane drop and ``extra``."""
    from matplotlib.lines import Line2D

    fig.colorbar(im, ax=list(axes), label="density (veh/cell)", extend="max")
    handles = [Line2D([], [], color=st.CONGESTION_CONTOUR["colors"], lw=1.2,
                      label=f"{threshold:g} veh/cell (the paper's congestion threshold)")]
    if lane_drop:
        handles.append(Line2D([], [], **st.LANE_DROP))
    handles += list(extra)
    leg = axes[0].legend(handles=handles, fontsize=6, loc="lower right", facecolor="0.8")
    leg.get_frame().set_alpha(0.9)


def lane_drop_cell(x0: float, dx: float, bottleneck_position: float) -> float:
    """Where the lane drop lies on a heat map's cell axis (cell i drawn from i - 0.5 to
    i + 0.5): the boundary after cell (bottleneck - x0) / dx.

    Args:
        x0: position of the first cell's upstream boundary, m.
        dx: cell length, m.
        bottleneck_position: position of the lane drop, m.
    """
    return (bottleneck_position - x0) / dx + 0.5


def plot_density_heatmaps(panels: Mapping[str, np.ndarray], path: str | Path,
                          threshold: float = 10.0, lane_drop_cell: float | None = None,
                          paper: str = "") -> Path:
    """Fig. 6: density heat maps (cell x time step), side by side on the common colour scale
    (:data:`replication.pipeline.style.DENSITY_VMAX`), with the 10 veh/cell contour and
    the lane drop.

    Args:
        panels: title -> densities of shape (T, n_cells), veh/cell.
        path: PNG file to write.
        threshold: congestion threshold drawn as a contour, veh/cell.
        lane_drop_cell: the lane drop on the cell axis (:func:`lane_drop_cell`); None: not
            drawn.
        paper: the paper's statement for these panels, shown below them (e.g. Fig. 6's
            congested shares).
    """
    fig = _new_figure(4.2 * len(panels) + 0.8, 3.8 + (0.3 if paper else 0.0))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    im = None
    for ax, (title, rho) in zip(axes, panels.items(), strict=True):
        im = _density_panel(ax, np.asarray(rho, dtype=float), threshold, lane_drop_cell)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time step (s)")
        ax.set_ylabel("cell")
    _density_legend(fig, axes, im, threshold, lane_drop_cell is not None)
    if paper:
        fig.supxlabel(f"paper: {paper}", fontsize=8, color=st.PAPER_MARK["color"])
    return _save(fig, path)


def plot_trajectories(panels: Mapping[str, pd.DataFrame], path: str | Path, x0: float,
                      dx: float, threshold: float = 10.0,
                      bottleneck_position: float | None = None) -> Path:
    """The platoon's trajectory over the density heat map of one window, side by side.

    Args:
        panels: title -> recording of :func:`replication.sim.rollout.window_rollout` (columns
            ``step``, ``in_episode``, ``x_p``, ``v_p``, ``rho_1..n``).
        path: PNG file to write.
        x0: position of the first cell's upstream boundary, m.
        dx: cell length, m.
        threshold: congestion threshold drawn as a contour, veh/cell.
        bottleneck_position: the lane drop's position, m (None: the default scenario's).
    """
    from matplotlib.lines import Line2D

    if bottleneck_position is None:
        from replication.config import ScenarioConfig

        bottleneck_position = ScenarioConfig().bottleneck_position
    drop = lane_drop_cell(x0, dx, bottleneck_position)
    fig = _new_figure(4.2 * len(panels) + 0.8, 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    im = None
    for ax, (title, df) in zip(axes, panels.items(), strict=True):
        rho = df[[c for c in df.columns if c.startswith("rho_")]].to_numpy(dtype=float)
        im = _density_panel(ax, rho, threshold, drop)
        ep = df[(df["step"] == 0) | df["in_episode"].astype(bool)]
        cell = (ep["x_p"].to_numpy(dtype=float) - x0) / dx + 0.5
        ax.plot(ep["step"], cell, color="w", lw=2.6)  # a halo, so the line shows on any colour
        ax.plot(ep["step"], cell, color="tab:pink", lw=1.4)
        stand = ep["v_p"].to_numpy(dtype=float) < 0.5
        ax.plot(ep["step"][stand], cell[stand], "o", ms=2, color="orange")
        ax.set_ylim(0.5, rho.shape[1] + 0.5)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time since the platoon's entry (s)")
        ax.set_ylabel("cell")
    extra = [Line2D([], [], color="tab:pink", lw=1.4, label="platoon front"),
             Line2D([], [], ls="", marker="o", ms=3, color="orange",
                    label="platoon standing (< 0.5 m/s)")]
    _density_legend(fig, axes, im, threshold, True, extra)
    return _save(fig, path)


def sweep_positions(inflows: np.ndarray, demands: Sequence[float], k: int, n: int
                    ) -> np.ndarray:
    """Where controller ``k`` of ``n`` is drawn at each of its demands: one slot of width 1
    per demand (slot i centred on i), the controllers side by side inside 80 % of it, so no
    point strays towards a neighbouring demand.

    Args:
        inflows: the controller's demands, veh/h, shape (m,).
        demands: every demand of the sweep, sorted.
        k: the controller's index.
        n: the number of controllers.

    Returns:
        The x positions, shape (m,).
    """
    width = 0.8 / max(n, 1)
    return np.searchsorted(np.asarray(demands), inflows) - 0.4 + (k + 0.5) * width


def plot_network_sweep(sweep: pd.DataFrame | str | Path, path: str | Path,
                       measure: str = "tts_vehh_reduction_pct") -> Path:
    """The controllability sweep: each controller's reduction of the road's total time spent
    against Krauss (with its 95 % paired interval) at every demand.

    Args:
        sweep: ``network_sweep.csv`` of :func:`replication.pipeline.experiments.network_sweep`.
        path: PNG file to write.
        measure: the reduction column drawn (``<measure>_ci_low/high`` give the bars).
    """
    sweep = _read(sweep)
    present = set(sweep["method"]) - {"krauss"}
    methods = [m for m in st.METHOD_ORDER if m in present] + sorted(
        present - set(st.METHOD_ORDER))
    demands = sorted(sweep["inflow"].unique())
    fig = _new_figure(6.8, 3.8)
    ax = fig.add_subplot()
    for k, method in enumerate(methods):
        g = sweep[sweep["method"] == method].sort_values("inflow")
        s = st.method_style(method)
        x = sweep_positions(g["inflow"].to_numpy(), demands, k, len(methods))
        y = g[measure].to_numpy()
        err = np.vstack([y - g[f"{measure}_ci_low"].to_numpy(),
                         g[f"{measure}_ci_high"].to_numpy() - y])
        ax.errorbar(x, y, yerr=err, fmt=s.marker, ms=4, capsize=2, color=s.colour,
                    label=s.name)
    for b in np.arange(len(demands) - 1) + 0.5:
        ax.axvline(b, color="0.85", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.8, label="Krauss (0)")
    ax.set_xticks(np.arange(len(demands)), [f"{q:.0f}" for q in demands])
    ax.set_xlim(-0.5, len(demands) - 0.5)
    ax.set_xlabel("demand (veh/h); bars: 95 % paired bootstrap interval")
    ax.set_ylabel(st.reduction_label("road's total time spent"))
    if "n" in sweep.columns and len(sweep):
        ax.set_title(f"The demand sweep, positive = better (n = {int(sweep['n'].max())} "
                     f"states per demand and controller)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


LIMIT_PLANS = (("limit", "searched best (hindsight)"),
               ("limit_perturbed", "searched best, perturbed"),
               ("limit_fuel", "fuel-best (hindsight)"),
               ("limit_fuel_perturbed", "fuel-best, perturbed"),
               ("rule_stand_entry", "rule: stand at the entry"),
               ("rule_stand_before_drop", "rule: stand before the drop"),
               ("rule_crawl_4", "rule: crawl at 4 m/s"),
               ("rule_hold_8", "rule: hold 8 m/s"),
               ("rule_full_speed", "rule: full speed"),
               ("no_platoon", "no platoon"),
               ("dqn", "DQN"),
               ("dyna", "Dyna-Q"))
"""The rows of :func:`plot_limit` (``plan`` of the limit's ``summary.csv``) and their labels."""


LIMIT_FLOOR_PCT = -8.0
"""The left end of :func:`plot_limit`'s axes; a row below it is written out at the edge."""


def plot_limit(summary: pd.DataFrame | str | Path, path: str | Path, window: float = 1200.0
               ) -> Path:
    """N-limit: what any controller of the platoon could do against Krauss, per plan of the
    search (with hindsight, perturbed), the fixed rules it starts from, no platoon and the
    trained policies: reduction of the road's total time spent and of its corrected fuel, with
    95 % paired intervals over the searched states.

    Args:
        summary: the limit's ``summary.csv`` (columns ``window``, ``measure``, ``plan``,
            ``against``, ``n``, ``reduction_pct``, ``ci_low``, ``ci_high``), or the table.
        path: PNG file to write.
        window: the window, s.
    """
    s = _read(summary)
    s = s[(s["against"] == "krauss") & (s["window"] == window)]
    plans = [(p, label) for p, label in LIMIT_PLANS if p in set(s["plan"])]
    measures = (("tts_vehh", st.reduction_label("road's total time spent")),
                ("fuel_corrected_L", st.reduction_label("road's fuel, backlog charged")))
    fig = _new_figure(9.0, 0.38 * len(plans) + 1.6)
    axes = fig.subplots(1, 2, sharey=True)
    floor = LIMIT_FLOOR_PCT
    y = np.arange(len(plans))[::-1]
    for ax, (measure, label) in zip(axes, measures, strict=True):
        g = s[s["measure"] == measure].set_index("plan")
        for yi, (p, _) in zip(y, plans, strict=True):
            if p not in g.index:
                continue
            r = g.loc[p]
            colour = ("tab:purple" if p.startswith("limit") else "tab:grey"
                      if p.startswith("rule") else st.method_style(p).colour)
            mid = r["reduction_pct"]
            if mid < floor:  # off the scale: its number at the edge
                ax.annotate(f"\u2190 {mid:.1f} % [{r['ci_low']:.1f}, {r['ci_high']:.1f}]",
                            (floor, yi), xytext=(2, 0), textcoords="offset points",
                            va="center", fontsize=7, color=colour)
                continue
            ax.errorbar([mid], [yi], xerr=[[mid - r["ci_low"]], [r["ci_high"] - mid]],
                        fmt="o", color=colour, ms=5, capsize=3, lw=1.3)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlim(floor, None)
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(y, [label for _, label in plans])
    n = int(s["n"].max()) if len(s) else 0
    fig.suptitle(f"The road's limit: every plan against Krauss over {window:g} s, positive = "
                 f"better ({n} held-out states, 95 % paired intervals)", fontsize=10)
    return _save(fig, path)


def plot_limit_bracket(bracket: pd.DataFrame, convergence: pd.DataFrame, path: str | Path,
                       window: float = 1200.0) -> Path:
    """N-limit from both sides: the searches' best-so-far against trials with the bound, and
    per window the best found, the bound under the exit's measured envelope and the headway
    bound, with 95 % paired intervals over the states.

    Args:
        bracket: :func:`replication.pipeline.limit_bound.bracket_summary` rows.
        convergence: :func:`replication.pipeline.limit_bound.convergence_table` rows.
        path: PNG file to write.
        window: the searches' window, s (the convergence panel's bound).
    """
    fig = _new_figure(9.0, 3.6)
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": (1.3, 1.0)})
    for (name, g), colour in zip(convergence.groupby("folder", sort=False),
                                 ("tab:purple", "tab:green", "tab:orange"), strict=False):
        g = g.sort_values("n")
        left.plot(g["n"], g["found_pct"], color=colour,
                  label=f"{g['method'].iloc[0]} ({name}, {g['window'].iloc[0]:g} s, "
                        f"{int(g['states'].iloc[0])} states)")
    b = bracket[bracket["window"] == window]
    if len(b):
        r = b.iloc[0]
        left.axhline(r["bound_pct"], color="k", ls="--", lw=1.0,
                     label=f"bound: at most {r['bound_pct']:.1f} %")
        left.axhspan(r["bound_ci_low"], r["bound_ci_high"], color="k", alpha=0.08)
    left.axhline(0.0, color="0.5", lw=0.8)
    left.set_xlabel("plans tried per state")
    left.set_ylabel(st.reduction_label("road's total time spent"))
    left.set_title(f"best found so far ({window:g} s window)", fontsize=9)
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    y = np.arange(len(bracket))
    for key, label, colour, dy in (("found", "best found", "tab:purple", 0.15),
                                   ("bound", "at most possible (measured envelope)", "k",
                                    -0.15)):
        mid = bracket[f"{key}_pct"].to_numpy()
        err = [mid - bracket[f"{key}_ci_low"].to_numpy(),
               bracket[f"{key}_ci_high"].to_numpy() - mid]
        right.errorbar(mid, y + dy, xerr=err, fmt="o", color=colour, ms=5, capsize=3,
                       label=label)
    for yi, r in zip(y, bracket.itertuples(), strict=True):
        right.annotate(f"headway alone: at most {r.headway_pct:.0f} %", (0.0, yi - 0.38),
                       fontsize=7, color="0.4")
    right.set_yticks(y, [f"{w:g} s" for w in bracket["window"]])
    right.set_ylim(-0.7, len(bracket) + 0.1)
    right.axvline(0.0, color="0.5", lw=0.8)
    right.set_xlabel(st.reduction_label("road's total time spent"))
    right.set_title(f"the bracket per window ({int(bracket['n'].max())} states)", fontsize=9)
    right.legend(fontsize=7, loc="upper center", ncol=2)
    right.grid(alpha=0.3, axis="x")
    fig.suptitle("The road's limit from both sides: achievable (searched) and possible "
                 "(bound), positive = better", fontsize=10)
    return _save(fig, path)
