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

__all__ = ["plot_speed_error", "plot_multistep", "plot_road", "plot_capacity",
           "plot_density_heatmaps", "plot_learning_curves", "plot_fuel_rate",
           "plot_fuel_rate_all", "plot_trajectories", "plot_network_sweep"]

_PARAM_STYLE = {
    "kalman": {"label": "Kalman-updated parameters", "color": "tab:blue"},
    "untrained": {"label": "untrained parameters", "color": "tab:red"},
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
    ax.axvline(cfg.bottleneck_position, color="tab:red", lw=1.2, ls="--")
    ax.text(cfg.bottleneck_position + 5, -7.5, "lane drop (bottleneck)", color="tab:red",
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


def plot_density_heatmaps(panels: Mapping[str, np.ndarray], path: str | Path,
                          threshold: float = 10.0, vmax: float | None = None) -> Path:
    """Fig. 6: density heat maps (cell x time step), side by side on one colour scale.

    Args:
        panels: title -> densities of shape (T, n_cells), veh/cell.
        path: PNG file to write.
        threshold: congestion threshold drawn as a contour, veh/cell.
        vmax: top of the colour scale (default: the largest density of all panels).
    """
    vmax = vmax or max(float(np.nanmax(r)) for r in panels.values())
    fig = _new_figure(4.2 * len(panels) + 0.8, 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    im = None
    for ax, (title, rho) in zip(axes, panels.items(), strict=True):
        rho = np.asarray(rho, dtype=float)
        im = ax.imshow(rho.T, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=vmax,
                       extent=(0, rho.shape[0], 0.5, rho.shape[1] + 0.5),
                       interpolation="nearest")
        if np.nanmax(rho) > threshold:
            ax.contour(np.arange(rho.shape[0]) + 0.5, np.arange(1, rho.shape[1] + 1), rho.T,
                       levels=[threshold], colors="w", linewidths=0.8)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time step (s)")
        ax.set_ylabel("cell")
    fig.colorbar(im, ax=list(axes), label="density (veh/cell)")
    return _save(fig, path)


def plot_learning_curves(curves: Mapping[str, pd.DataFrame], path: str | Path,
                         timeout_line: float = -3000.0) -> Path:
    """Fig. 4: episode reward against training steps, mean over seeds with a min-max band.

    Args:
        curves: method -> table of :func:`replication.studies.analysis.curves_over_seeds`.
        path: PNG file to write.
        timeout_line: rewards below this mean a timeout (Sec. 4.4).
    """
    fig = _new_figure(6.4, 4.0)
    ax = fig.add_subplot()
    for name, c in curves.items():
        line = ax.plot(c["step"], c["mean"], label=name)[0]
        ax.fill_between(c["step"], c["min"], c["max"], color=line.get_color(), alpha=0.2)
    ax.axhline(timeout_line, color="k", ls="--", lw=0.8, label="timeout (-3000)")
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
        ax.plot(g.index, g["mean"].to_numpy(), label=f"{name} ({len(frames)} episodes)")
    ax.set_xlabel(f"time step (s); each curve while >= {100 * min_share:.0f} % of its "
                  "episodes run")
    ax.set_ylabel("fuel consumption rate (L/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


_METHOD_STYLE = {
    "krauss": ("Krauss", "k"), "dyna": ("Dyna-Q", "tab:blue"), "dqn": ("DQN", "tab:orange"),
    "random": ("random", "tab:gray"), "no_platoon": ("no platoon", "tab:green"),
    "max_accel": ("max. acceleration", "tab:red"), "speed_hold": ("speed hold", "tab:purple"),
}


def _method_label(method: str) -> tuple[str, str | None]:
    return _METHOD_STYLE.get(method, (method, None))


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
        ax1.fill_between(ep["step"], ep["mean"] - half, ep["mean"] + half, color=color, alpha=0.2)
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
                      dx: float, threshold: float = 10.0) -> Path:
    """The platoon's trajectory over the density heat map of one window, side by side.

    Args:
        panels: title -> recording of :func:`replication.sim.rollout.window_rollout` (columns
            ``step``, ``in_episode``, ``x_p``, ``v_p``, ``rho_1..n``).
        path: PNG file to write.
        x0: position of the first cell's upstream boundary, m.
        dx: cell length, m.
        threshold: congestion threshold drawn as a contour, veh/cell.
    """
    rhos = {t: df[[c for c in df.columns if c.startswith("rho_")]].to_numpy(dtype=float)
            for t, df in panels.items()}
    vmax = max(float(np.nanmax(r)) for r in rhos.values())
    fig = _new_figure(4.2 * len(panels) + 0.8, 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    im = None
    for ax, (title, df) in zip(axes, panels.items(), strict=True):
        rho = rhos[title]
        im = ax.imshow(rho.T, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=vmax,
                       extent=(0, rho.shape[0], 0.5, rho.shape[1] + 0.5),
                       interpolation="nearest")
        if np.nanmax(rho) > threshold:
            ax.contour(np.arange(rho.shape[0]) + 0.5, np.arange(1, rho.shape[1] + 1), rho.T,
                       levels=[threshold], colors="w", linewidths=0.6)
        ep = df[(df["step"] == 0) | df["in_episode"].astype(bool)]
        cell = (ep["x_p"].to_numpy(dtype=float) - x0) / dx + 0.5
        ax.plot(ep["step"], cell, color="r", lw=1.4, label="platoon front")
        stand = ep["v_p"].to_numpy(dtype=float) < 0.5
        ax.plot(ep["step"][stand], cell[stand], "o", ms=2, color="orange",
                label="platoon standing")
        ax.set_ylim(0.5, rho.shape[1] + 0.5)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time since the platoon's entry (s)")
        ax.set_ylabel("cell")
        ax.legend(fontsize=6, loc="lower right")
    fig.colorbar(im, ax=list(axes), label="density (veh/cell)")
    return _save(fig, path)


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
    methods = [m for m in sweep["method"].unique() if m != "krauss"]
    fig = _new_figure(6.4, 3.8)
    ax = fig.add_subplot()
    width = 40.0
    for k, method in enumerate(methods):
        g = sweep[sweep["method"] == method].sort_values("inflow")
        label, color = _method_label(method)
        x = g["inflow"].to_numpy() + (k - (len(methods) - 1) / 2) * width
        y = g[measure].to_numpy()
        err = np.vstack([y - g[f"{measure}_ci_low"].to_numpy(),
                         g[f"{measure}_ci_high"].to_numpy() - y])
        ax.errorbar(x, y, yerr=err, fmt="o", ms=3, capsize=2, color=color, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("demand (veh/h)")
    ax.set_ylabel("total time spent: reduction vs Krauss (%)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# The model against persistence ("nothing changes", issue 13 item 5)
# --------------------------------------------------------------------------------------

__all__ += ["plot_speed_error_predictors", "plot_predictor_horizons"]

_PREDICTOR_STYLE = {
    "kalman": {"label": "model, Kalman-updated online", "color": "tab:blue"},
    "kalman_final": {"label": "model, Kalman parameters at the episode's end (in-sample)",
                     "color": "tab:cyan"},
    "untrained": {"label": "model, untrained parameters", "color": "tab:red"},
    "persistence": {"label": "persistence: nothing changes", "color": "0.3"},
}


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
    ax.set_ylabel("episode reward (rolling mean of 10)")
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


def plot_policy_curves(curves: pd.DataFrame | str | Path, path: str | Path,
                       title: str = "") -> Path:
    """The greedy policy's held-out timed-out share against real steps, in Fig. 4's style.

    One line per variant: the mean over seeds of each run's share of held-out episodes that
    time out at each evaluation point, with its 95 % bootstrap band over seeds.

    Args:
        curves: a study's ``policy_curves.csv`` (columns ``variant``, ``step``,
            ``timeout_share_mean``, ``timeout_share_ci_low``, ``timeout_share_ci_high``) or the
            table.
        path: PNG file to write.
        title: figure title.
    """
    c = _read(curves)
    fig = _new_figure(6.5, 4.0)
    ax = fig.subplots()
    for variant, g in c.groupby("variant", sort=False):
        g = g.sort_values("step")
        line, = ax.plot(g["step"], 100 * g["timeout_share_mean"], lw=1.2, label=str(variant))
        ax.fill_between(g["step"], 100 * g["timeout_share_ci_low"],
                        100 * g["timeout_share_ci_high"], color=line.get_color(), alpha=0.2,
                        lw=0)
    ax.set_xlabel("real training steps")
    ax.set_ylabel("held-out episodes timed out, %\n(greedy policy, mean and 95 % CI over seeds)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
