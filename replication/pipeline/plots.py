"""Figures of the replication, as flat functions of data (DataFrames or CSV paths).

Figure code only reads results, it never simulates. Every function draws on a
:class:`matplotlib.figure.Figure` rendered by the Agg canvas (no pyplot, no global
backend state, so importing this module inside a notebook changes nothing), saves a PNG
and returns its path.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from replication.pipeline import style as st

__all__ = ["plot_speed_error", "plot_multistep", "plot_road", "plot_capacity",
           "plot_density_heatmaps", "plot_learning_curves", "plot_fuel_rate",
           "plot_fuel_rate_all", "plot_trajectories", "plot_network_sweep"]

_PARAM_STYLE = {
    "kalman": {"label": "Kalman-updated parameters", "color": st.PREDICTORS["kalman"]["color"]},
    "untrained": {"label": "untrained parameters",
                  "color": st.PREDICTORS["untrained"]["color"]},
}
_DPI = 150


def _read(data: pd.DataFrame | str | Path) -> pd.DataFrame:
    return data if isinstance(data, pd.DataFrame) else pd.read_csv(data)


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # no creation metadata, so the same data gives the same file
    fig.savefig(path, dpi=_DPI, metadata={"Software": None})
    return path


def plot_speed_error(errors_df: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """Fig. 3: mean absolute speed prediction error over all cells, per time step.

    One curve per parameter set (Kalman-updated online vs untrained), averaged over the
    episodes of the table if it holds several; dashed lines mark the paper's statements
    (Kalman below 1.5 m/s, untrained above 2 m/s).

    Args:
        errors_df: the table of :func:`replication.studies.validation.one_step_errors` (columns
            ``params``, ``step``, ``speed_abs``; optionally ``episode``), or its CSV path.
        path: PNG file to write.

    Returns:
        ``path``.
    """
    df = _read(errors_df)
    fig = _new_figure(6.4, 3.6)
    ax = fig.add_subplot()
    for name, style in _PARAM_STYLE.items():
        sub = df[df["params"] == name]
        if sub.empty:
            continue
        curve = sub.groupby("step")["speed_abs"].mean()
        ax.plot(curve.index, curve.to_numpy(), lw=1.4, **style)
    ax.axhline(1.5, ls="--", lw=1.0, color="tab:blue", alpha=0.7,
               label="paper: Kalman stays below 1.5 m/s")
    ax.axhline(2.0, ls="--", lw=1.0, color="tab:red", alpha=0.7,
               label="paper: untrained above 2 m/s")
    n_ep = df["episode"].nunique() if "episode" in df.columns else 1
    title = "One-step speed prediction error"
    ax.set_title(title if n_ep == 1 else f"{title} (mean of {n_ep} episodes)")
    ax.set_xlabel("time step")
    ax.set_ylabel("mean absolute speed error (m/s)")
    top = max(2.0, float(df["speed_abs"].max()) if len(df) else 0.0)
    ax.set_ylim(0.0, 1.45 * top)  # headroom for the legend above the curves
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right", ncol=2)
    return _save(fig, path)


def plot_multistep(df: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """Open-loop prediction error against the horizon, density and speed side by side.

    Args:
        df: the table written by :func:`replication.studies.validation.run_validation`
            (``multistep.csv``: columns ``horizon``, ``n_starts``, ``density_abs``,
            ``speed_abs``, optionally ``params`` and ``episode``) or the output of
            :func:`replication.studies.validation.multi_step_errors`, or a CSV path. Episodes are
            combined weighting each by its number of start states.
        path: PNG file to write.

    Returns:
        ``path``.
    """
    data = _read(df)
    if "params" not in data.columns:
        data = data.assign(params="untrained")
    fig = _new_figure(8.0, 3.4)
    axes = fig.subplots(1, 2)
    for ax, key, unit, label in ((axes[0], "density_abs", "veh/cell", "density"),
                                 (axes[1], "speed_abs", "m/s", "speed")):
        for name, sub in data.groupby("params", sort=False):
            w = sub["n_starts"].astype(float)
            curve = (sub[key] * w).groupby(sub["horizon"]).sum() / w.groupby(sub["horizon"]).sum()
            style = dict(_PARAM_STYLE.get(str(name), {"label": str(name), "color": None}))
            if name == "kalman":
                style["label"] = "Kalman parameters at the episode's end"
            ax.plot(curve.index, curve.to_numpy(), marker="o", lw=1.4, **style)
        ax.set_xlabel("prediction horizon (steps, open loop)")
        ax.set_ylabel(f"mean absolute {label} error ({unit})")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Multi-step prediction error of the macroscopic model")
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


def plot_learning_curves(curves: Mapping[str, pd.DataFrame], path: str | Path,
                         timeout_line: float = -3000.0,
                         paper_marks: Mapping[str, float] | None = None) -> Path:
    """Fig. 4: episode reward against training steps, mean over seeds with a min-max band,
    and the steps the paper states (Dyna-Q stops timing out by ~20k, DQN not within 100k).

    Args:
        curves: method (``dyna``, ``dqn`` or their display names) -> table of
            :func:`replication.studies.analysis.curves_over_seeds`.
        path: PNG file to write.
        timeout_line: rewards below this mean a timeout (Sec. 4.4).
        paper_marks: label -> training step of the paper's statements (default: Fig. 4's
            ~20k for Dyna-Q and 100k for DQN); drawn where inside the curves' range.
    """
    marks = ({"paper: Dyna-Q timeout-free by ~20k": 20_000.0,
              "paper: DQN not stable within 100k": 100_000.0}
             if paper_marks is None else paper_marks)
    fig = _new_figure(6.4, 4.0)
    ax = fig.add_subplot()
    last = 0.0
    for name, c in curves.items():
        s = st.method_style(name)
        ax.plot(c["step"], c["mean"], color=s.colour, label=f"{s.name} (mean over seeds)")
        ax.fill_between(c["step"], c["min"], c["max"], color=s.colour, alpha=0.2,
                        label=f"{s.name}: min-max over seeds")
        last = max(last, float(c["step"].max()) if len(c) else 0.0)
    ax.axhline(timeout_line, color="k", ls="--", lw=0.8,
               label=f"timeout line ({timeout_line:g})")
    for (label, x), ls in zip(marks.items(), (":", "-."), strict=False):
        if x <= last:
            ax.axvline(x, **{**st.PAPER_MARK, "ls": ls}, label=label)
    ax.set_xlabel("training steps")
    ax.set_ylabel("episode reward (rolling mean)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_fuel_rate(series: Mapping[str, Sequence[pd.DataFrame]], path: str | Path,
                   min_share: float = 0.5) -> Path:
    """Fig. 5: fuel consumption rate over the episode, one curve per controller.

    Args:
        series: controller -> per-step tables of its episodes (columns ``step``, ``fuel``);
            the curve is the mean over the episodes still running at each step.
        path: PNG file to write.
        min_share: a curve stops where fewer than this share of its episodes still run
            (beyond that the mean is over a few long episodes only).
    """
    fig = _new_figure(6.4, 3.8)
    ax = fig.add_subplot()
    for name, frames in series.items():
        both = pd.concat([f[f["step"] > 0][["step", "fuel"]] for f in frames])
        g = both.groupby("step")["fuel"].agg(["mean", "count"])
        g = g[g["count"] >= min_share * len(frames)]
        s = st.method_style(name)
        ax.plot(g.index, g["mean"].to_numpy(), color=s.colour,
                label=f"{s.name} ({len(frames)} episodes)")
    ax.set_xlabel(f"time step (s); each curve while >= {100 * min_share:.0f} % of its "
                  "episodes run")
    ax.set_ylabel("fuel consumption rate (L/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _method_label(method: str) -> tuple[str, str]:
    s = st.method_style(method)
    return s.name, s.colour


def plot_fuel_rate_all(rate: pd.DataFrame | str | Path, path: str | Path,
                       methods: Sequence[str] = ("krauss", "dyna", "dqn"),
                       min_share: float = 0.5) -> Path:
    """Fig. 5 over every held-out episode: (a) the paper's k(v) rate per episode step, the mean
    with a 95 % band of the mean, while at least ``min_share`` of the episodes run; (b) SUMO's
    fuel rate of all human-driven vehicles over the whole window.

    Args:
        rate: ``fuel_rate.csv`` of :func:`replication.pipeline.experiments.evaluate_profile`.
        path: PNG file to write.
        methods: the methods drawn.
        min_share: the share of episodes still running below which (a) stops.
    """
    rate = _read(rate)
    fig = _new_figure(10.0, 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    for method in methods:
        g = rate[rate["method"] == method].sort_values("step")
        if g.empty:
            continue
        label, color = _method_label(method)
        ep = g.dropna(subset=["mean"])
        n = ep["count"].max()
        ep = ep[ep["count"] >= min_share * n]
        half = 1.96 * ep["std"] / np.sqrt(ep["count"])
        ax1.plot(ep["step"], ep["mean"], color=color, label=f"{label} ({n:.0f} episodes)")
        ax1.fill_between(ep["step"], ep["mean"] - half, ep["mean"] + half, color=color, alpha=0.2,
                         label=f"{label}: 95 % interval of the mean")
        ax2.plot(g["step"], g["hdv_mean"], color=color, label=label)
    ax1.set_xlabel(f"episode step (s), while >= {100 * min_share:.0f} % of the episodes run")
    ax1.set_ylabel("k(v) fuel rate (L/s)")
    ax1.set_title("(a) the paper's measure, per episode step", fontsize=9)
    ax2.set_xlabel("time since the platoon's entry (s)")
    ax2.set_ylabel("SUMO fuel of all human-driven vehicles (L/s)")
    ax2.set_title("(b) the whole road over the window", fontsize=9)
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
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
    ax.set_ylabel("total time spent: reduction vs Krauss (%)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# The model against persistence ("nothing changes", issue 13 item 5)
# --------------------------------------------------------------------------------------

__all__ += ["plot_speed_error_predictors", "plot_predictor_horizons"]

_PREDICTOR_STYLE = st.PREDICTORS


def plot_speed_error_predictors(errors_df: pd.DataFrame | str | Path, path: str | Path
                                ) -> Path:
    """Fig. 3 with the persistence curve, with and without the first step.

    Left: every step, in the paper's order (predict, then update: step 1 is predicted with
    the initial parameters before the filter has seen the episode). Right: the same curves
    from step 2 on, so that a peak at step 1 does not set the scale.

    Args:
        errors_df: :func:`replication.studies.validation.one_step_errors` rows together with
            :func:`replication.studies.validation.persistence_errors` rows (columns ``params``,
            ``step``, ``speed_abs``; optionally ``episode``), or a CSV path.
        path: PNG file to write.
    """
    df = _read(errors_df)
    fig = _new_figure(10.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    top = max(2.0, float(df["speed_abs"].max()) if len(df) else 0.0)
    for ax, first, title in ((axes[0], 1, "all steps (predict, then update)"),
                             (axes[1], 2, "first step left out")):
        for name in ("kalman", "untrained", "persistence"):
            sub = df[(df["params"] == name) & (df["step"] >= first)]
            if sub.empty:
                continue
            curve = sub.groupby("step")["speed_abs"].mean()
            ax.plot(curve.index, curve.to_numpy(), lw=1.3, **_PREDICTOR_STYLE[name])
        ax.axhline(1.5, ls="--", lw=1.0, color="tab:blue", alpha=0.7,
                   label="paper: Kalman below 1.5 m/s")
        ax.axhline(2.0, ls="--", lw=1.0, color="tab:red", alpha=0.7,
                   label="paper: untrained above 2 m/s")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time step")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean absolute speed error (m/s)")
    axes[0].set_ylim(0.0, 1.45 * top)
    axes[0].legend(fontsize=7, loc="upper right", ncol=2)
    n_ep = df["episode"].nunique() if "episode" in df.columns else 1
    fig.suptitle("One-step speed prediction error: the model against persistence"
                 + (f" (mean of {n_ep} episodes)" if n_ep > 1 else ""))
    return _save(fig, path)


def plot_predictor_horizons(predictors: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """Open-loop error against the horizon for the model and persistence.

    Args:
        predictors: :func:`replication.studies.validation.pool_predictor_errors` (columns
            ``predictor``, ``horizon``, ``density_abs``, ``speed_abs``), or its CSV path.
        path: PNG file to write.
    """
    df = _read(predictors)
    fig = _new_figure(9.0, 3.6)
    axes = fig.subplots(1, 2)
    for ax, key, unit, label in ((axes[0], "density_abs", "veh/cell", "density"),
                                 (axes[1], "speed_abs", "m/s", "speed")):
        for name, sub in df.groupby("predictor", sort=False):
            sub = sub.sort_values("horizon")
            style = _PREDICTOR_STYLE.get(str(name), {"label": str(name), "color": None})
            ax.plot(sub["horizon"], sub[key], marker="o", lw=1.3,
                    ls=":" if name == "persistence" else "-", **style)
        ax.set_xscale("log")
        hs = sorted(df["horizon"].unique())
        ax.set_xticks(hs, [str(h) for h in hs])
        ax.set_xlabel("prediction horizon (steps, open loop)")
        ax.set_ylabel(f"mean absolute {label} error ({unit})")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Multi-step prediction error: the model against persistence")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Studies (issue 13): Sutton and Barto's Fig. 8.2
# --------------------------------------------------------------------------------------

__all__ += ["plot_study"]


def _study_curves(ax, c: pd.DataFrame) -> None:
    """Reward against real steps, one curve (mean, min-max band over seeds) per variant."""
    for name, sub in c.groupby("variant", sort=False):
        line = ax.plot(sub["step"], sub["mean"], lw=1.2, label=str(name))[0]
        ax.fill_between(sub["step"], sub["min"], sub["max"], color=line.get_color(), alpha=0.12)
    ax.axhline(-3000.0, color="k", ls="--", lw=0.8, label="timeout (-3000)")
    ax.set_xlabel("real steps")
    ax.set_ylabel("episode reward (rolling mean of 10)\nline: mean, band: min-max over seeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


def plot_study(curves: pd.DataFrame | str | Path, summary: pd.DataFrame | str | Path,
               path: str | Path, x: str = "", title: str = "") -> Path:
    """A study's learning curves and its steps to timeout-free, in the style of Sutton and
    Barto's Fig. 8.2.

    Left: episode reward (10-episode rolling mean, mean over seeds, min-max band) against
    real steps, one curve per variant. Right: the real steps until the runs stop timing
    out, mean over seeds with the 95 % bootstrap interval, against ``x`` (e.g.
    ``planning_steps``) or per variant: ``last_timeout_step`` (the end of the last timed-out
    episode) and, where defined, ``timeout_free_step`` (rolling mean reward above -3000).

    Args:
        curves: a study's ``curves.csv`` (columns ``variant``, ``step``, ``mean``, ``min``,
            ``max``) or the table.
        summary: a study's ``summary.csv`` (columns ``variant``, ``M_mean``, ``M_ci_low``,
            ``M_ci_high`` for M in ``last_timeout_step``, ``timeout_free_step``; and the
            ``x`` column if given).
        path: PNG file to write.
        x: summary column for the right panel's x axis; empty: one position per variant.
        title: figure title.
    """
    c = _read(curves)
    s = _read(summary)
    s = s[s.get("seeds_done", pd.Series(1, index=s.index)) > 0] if len(s) else s
    fig = _new_figure(11.0, 4.0)
    ax_l, ax_r = fig.subplots(1, 2)
    _study_curves(ax_l, c)
    pos = s[x].to_numpy(dtype=float) if x and x in s.columns else np.arange(len(s), dtype=float)
    for key, label, off, marker in (("last_timeout_step", "end of the last timed-out episode",
                                     -0.08, "o"),
                                    ("timeout_free_step", "rolling mean reward stays > -3000",
                                     0.08, "s")):
        if f"{key}_mean" not in s.columns:
            continue
        mean = s[f"{key}_mean"].to_numpy(dtype=float)
        lo = mean - s[f"{key}_ci_low"].to_numpy(dtype=float)
        hi = s[f"{key}_ci_high"].to_numpy(dtype=float) - mean
        # beside each other at every x (the x axis is symlog: the offset grows with x)
        shift = pos + off * (0.3 + 0.3 * np.abs(pos)) if x and x in s.columns else pos + off
        ax_r.errorbar(shift, mean, yerr=np.vstack([lo, hi]), fmt=marker + "-" if x else marker,
                      capsize=3, lw=1.0, label=label)
    if x and x in s.columns:
        ax_r.set_xscale("symlog", linthresh=1.0)  # N = 0, 1, 2, 5, 10, 20 evenly apart
        ax_r.set_xticks(pos, [f"{v:g}" for v in pos])
        ax_r.set_xlabel(x)
    else:
        ax_r.set_xticks(pos, s["variant"].astype(str).tolist(), rotation=20, ha="right",
                        fontsize=7)
    ax_r.set_ylabel("real steps to timeout-free\n(mean, 95 % CI over seeds)")
    ax_r.set_ylim(bottom=0.0)
    ax_r.grid(alpha=0.3)
    ax_r.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# The headline figures of the report, drawn from the result tables alone (issue 18)
# --------------------------------------------------------------------------------------

__all__ += ["FOREST_MEASURES", "plot_forest", "plot_fuel_decomposition", "copy_study_figures",
            "LIMIT_PLANS", "plot_limit",
            "lane_drop_cell", "sweep_positions"]

FOREST_MEASURES: tuple[tuple[str, str, bool], ...] = (
    ("fuel_reduction_of_means_pct", "(a) the paper's episode fuel, k(v)\nchange vs Krauss (%)",
     True),
    ("fuel_all_L_reduction_pct", "(b) SUMO's fuel of all vehicles, window\nchange vs Krauss (%)",
     True),
    ("tts_vehh_reduction_pct", "(c) total time spent, window\nchange vs Krauss (%)", True),
    ("discharged_diff", "(d) vehicles past the lane drop, window\ndifference from Krauss",
     False),
)
"""The forest plot's panels: (summary column, axis label, whether the column is a
reduction, drawn as its negative so that every panel reads "change against Krauss")."""


def _forest_rows(summary: pd.DataFrame) -> list[str]:
    present = set(summary["method"]) - {"krauss"}
    return [m for m in st.METHOD_ORDER if m in present] + sorted(present - set(st.METHOD_ORDER))


def plot_forest(summary: pd.DataFrame | str | Path, path: str | Path,
                paper_fuel_pct: float | None = None) -> Path:
    """The headline: every controller's change against Krauss, with its 95 % paired
    bootstrap interval, on the paper's episode fuel, SUMO's fuel of the road, the road's
    total time spent and the discharge past the lane drop.

    Args:
        summary: ``evaluation_summary.csv`` (columns ``method`` and, for every measure of
            :data:`FOREST_MEASURES`, ``<m>``, ``<m>_ci_low``, ``<m>_ci_high``), or the table.
        path: PNG file to write.
        paper_fuel_pct: the paper's fuel reduction (10.11 %), drawn on panel (a) as a change
            of its negative; None: not drawn.
    """
    df = _read(summary).copy().set_index("method")
    methods = _forest_rows(df.reset_index())
    measures = [m for m in FOREST_MEASURES if m[0] in df.columns]
    fig = _new_figure(3.0 * max(len(measures), 1) + 1.2, 0.45 * len(methods) + 1.6)
    axes = fig.subplots(1, max(len(measures), 1), sharey=True, squeeze=False)[0]
    y = np.arange(len(methods))[::-1]
    for ax, (col, label, reduction) in zip(axes, measures, strict=False):
        sign = -1.0 if reduction else 1.0
        for yi, m in zip(y, methods, strict=True):
            if m not in df.index or not np.isfinite(df.loc[m, col]):
                continue
            s = st.method_style(m)
            mid = sign * df.loc[m, col]
            a, b = sign * df.loc[m, f"{col}_ci_low"], sign * df.loc[m, f"{col}_ci_high"]
            lo, hi = min(a, b), max(a, b)
            ax.errorbar([mid], [yi], xerr=[[mid - lo], [hi - mid]] if np.isfinite(lo) else None,
                        fmt=s.marker, color=s.colour, ms=6, capsize=3, lw=1.4)
        ax.axvline(0.0, color="k", lw=0.8)
        if reduction and paper_fuel_pct is not None and col == "fuel_reduction_of_means_pct":
            ax.axvline(-paper_fuel_pct, **st.PAPER_MARK,
                       label=f"paper: Dyna-Q {paper_fuel_pct:.2f} % less")
            ax.legend(fontsize=7, loc="lower right")
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(y, [st.method_style(m).name for m in methods])
    axes[0].set_ylim(-0.7, len(methods) - 0.3)
    n = int(df["n"].max()) if "n" in df.columns else 0
    fig.suptitle("Every controller against Krauss: mean change with its 95 % paired bootstrap "
                 "interval" + (f" (up to {n} episodes per controller)" if n else ""),
                 fontsize=10)
    return _save(fig, path)


def plot_fuel_decomposition(summary: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """R-fuel decomposed: each controller's episode fuel difference from Krauss, split into
    the part of the episode's length, (S - S_K) r_K, and the part of the rate,
    S (r - r_K), with their 95 % paired intervals.

    Args:
        summary: ``evaluation_summary.csv`` (columns ``method``, ``dfuel_mean``,
            ``dfuel_length_mean``, ``dfuel_rate_mean`` and their ``_ci_low/_ci_high``), or
            the table.
        path: PNG file to write.
    """
    df = _read(summary)
    df = df[df["method"].isin(_forest_rows(df)) & np.isfinite(df["dfuel_length_mean"])]
    methods = [m for m in _forest_rows(df) if m in set(df["method"])]
    df = df.set_index("method")
    fig = _new_figure(7.0, 0.5 * len(methods) + 1.8)
    ax = fig.add_subplot()
    y = np.arange(len(methods))[::-1]
    for key, label, off, colour in (("dfuel_length", "length: (S - S_K) r_K", 0.17, "0.35"),
                                    ("dfuel_rate", "rate: S (r - r_K)", -0.17, "tab:olive")):
        mid = df.loc[methods, f"{key}_mean"].to_numpy(dtype=float)
        lo = mid - df.loc[methods, f"{key}_ci_low"].to_numpy(dtype=float)
        hi = df.loc[methods, f"{key}_ci_high"].to_numpy(dtype=float) - mid
        ax.barh(y + off, mid, height=0.32, color=colour, label=label)
        ax.errorbar(mid, y + off, xerr=np.vstack([lo, hi]), fmt="none", ecolor="k",
                    capsize=2, lw=0.8)
    for yi, m in zip(y, methods, strict=True):
        s = st.method_style(m)
        ax.plot(df.loc[m, "dfuel_mean"], yi, marker=s.marker, color=s.colour, ms=7, ls="",
                markeredgecolor="k")
    ax.plot([], [], "ko", ms=5, label="total F - F_K (controller's marker)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, [st.method_style(m).name for m in methods])
    ax.set_xlabel("episode fuel minus Krauss's on the same state (L, the paper's k(v))\n"
                  "black bars: 95 % paired bootstrap intervals", fontsize=8)
    ax.set_title("Where the episode fuel difference comes from: the episode's length or the "
                 "rate", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def copy_study_figures(studies: Path, figures: Path) -> list[Path]:
    """Copy every study's figures ``fig_<name>.png`` into ``figures/`` as
    ``study_<name>.png`` (``fig_<study>.png`` and, where runs have greedy learning curves,
    ``fig_<study>_policy.png``), so the report links them from the figures folder; a copy
    that is already the same is left alone.

    Args:
        studies: the studies folder (``data/results/studies``).
        figures: the figures folder of the profile.

    Returns:
        The copies, by study name in sorted order.
    """
    import shutil

    out = []
    for src in sorted(Path(studies).glob("*/fig_*.png")):
        dst = Path(figures) / f"study_{src.stem.removeprefix('fig_')}.png"
        if not dst.exists() or dst.read_bytes() != src.read_bytes():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
        out.append(dst)
    return out


def plot_policy_curves(curves: pd.DataFrame | str | Path, path: str | Path,
                       title: str = "") -> Path:
    """The greedy policy's held-out timed-out share (left) and reward (right) against real
    steps, in Fig. 4's style.

    One line per variant: the mean over seeds of each run's share of held-out episodes that
    time out, and of their mean reward, at each evaluation point, with 95 % bootstrap bands
    over seeds.

    Args:
        curves: a study's ``policy_curves.csv`` (columns ``variant``, ``step``,
            ``timeout_share_mean``, ``timeout_share_ci_low``, ``timeout_share_ci_high``) or the
            table.
        path: PNG file to write.
        title: figure title.
    """
    c = _read(curves)
    fig = _new_figure(10.0, 4.0)
    ax, ax_r = fig.subplots(1, 2)
    for variant, g in c.groupby("variant", sort=False):
        g = g.sort_values("step")
        n = f"{int(g['seeds'].min())}" if "seeds" in g else "?"
        if "seeds" in g and g["seeds"].max() != g["seeds"].min():
            n += f"-{int(g['seeds'].max())}"
        line, = ax.plot(g["step"], 100 * g["timeout_share_mean"], lw=1.2,
                        label=f"{variant} ({n} seeds)")
        ax.fill_between(g["step"], 100 * g["timeout_share_ci_low"],
                        100 * g["timeout_share_ci_high"], color=line.get_color(), alpha=0.2,
                        lw=0)
        if "reward_mean" in g:
            ax_r.plot(g["step"], g["reward_mean"], lw=1.2, color=line.get_color())
            ax_r.fill_between(g["step"], g["reward_ci_low"], g["reward_ci_high"],
                              color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("real training steps")
    ax.set_ylabel("held-out episodes timed out, %\n(greedy policy, mean and 95 % CI over seeds)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax_r.set_xlabel("real training steps")
    ax_r.set_ylabel("held-out episode reward\n(greedy policy, mean and 95 % CI over seeds)")
    ax_r.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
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
    measures = (("tts_vehh", "total time spent, % less than Krauss"),
                ("fuel_corrected_L", "fuel, backlog charged idling, % less than Krauss"))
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
    fig.suptitle(f"The road's limit: every plan against Krauss over {window:g} s "
                 f"({n} held-out states, 95 % paired intervals)", fontsize=10)
    return _save(fig, path)
