"""The model's figures: its speed error over time (Fig. 3), against the naive predictors,
and its open-loop error by horizon."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from replication.pipeline import style as st
from replication.pipeline.plots.canvas import _new_figure, _read, _save

_PARAM_STYLE = {
    "kalman": {"label": "Kalman-updated parameters", "color": st.PREDICTORS["kalman"]["color"]},
    "untrained": {"label": "untrained parameters",
                  "color": st.PREDICTORS["untrained"]["color"]},
}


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
