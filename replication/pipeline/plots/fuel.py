"""The evaluation's figures: the fuel rate over the episode (Fig. 5), every controller's
change against Krauss (the forest) and the fuel difference split into length and rate."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from replication.pipeline import style as st
from replication.pipeline.plots.canvas import _new_figure, _read, _save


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


FOREST_MEASURES: tuple[tuple[str, str], ...] = (
    ("fuel_reduction_of_means_pct", "(a) the paper's episode fuel, k(v)\n"
     + st.REDUCTION + " (%)"),
    ("fuel_all_backlog_L_reduction_pct", "(b) the road's fuel, backlog charged, window\n"
     + st.REDUCTION + " (%)"),
    ("tts_vehh_reduction_pct", "(c) the road's total time spent, window\n"
     + st.REDUCTION + " (%)"),
    ("discharged_diff", "(d) vehicles past the lane drop, window\n" + st.GAIN + " (veh)"),
)
"""The forest plot's panels: (summary column, axis label). Every panel reads as the summary
column does, positive = better (:data:`replication.pipeline.style.SIGN_CONVENTION`); panel
(b) is the fuel N-fuel's verdict uses (the insertion backlog's idling charged)."""


def _forest_rows(summary: pd.DataFrame) -> list[str]:
    present = set(summary["method"]) - {"krauss"}
    return [m for m in st.METHOD_ORDER if m in present] + sorted(present - set(st.METHOD_ORDER))


def plot_forest(summary: pd.DataFrame | str | Path, path: str | Path,
                paper_fuel_pct: float | None = None, window: float | None = None) -> Path:
    """The headline: every controller against Krauss (positive = better), with its 95 %
    paired bootstrap interval, on the paper's episode fuel, the road's fuel with the
    insertion backlog charged (N-fuel's measure), the road's total time spent and the
    discharge past the lane drop.

    Args:
        summary: ``evaluation_summary.csv`` (columns ``method`` and, for every measure of
            :data:`FOREST_MEASURES`, ``<m>``, ``<m>_ci_low``, ``<m>_ci_high``), or the table.
        path: PNG file to write.
        paper_fuel_pct: the paper's fuel reduction (10.11 %), drawn on panel (a); None: not
            drawn.
        window: the evaluation's window, s, named in the title (the road's panels are over
            it; None: not named).
    """
    df = _read(summary).copy().set_index("method")
    methods = _forest_rows(df.reset_index())
    measures = [m for m in FOREST_MEASURES if m[0] in df.columns]
    fig = _new_figure(3.0 * max(len(measures), 1) + 1.2, 0.45 * len(methods) + 1.6)
    axes = fig.subplots(1, max(len(measures), 1), sharey=True, squeeze=False)[0]
    y = np.arange(len(methods))[::-1]
    for ax, (col, label) in zip(axes, measures, strict=False):
        for yi, m in zip(y, methods, strict=True):
            if m not in df.index or not np.isfinite(df.loc[m, col]):
                continue
            s = st.method_style(m)
            mid = df.loc[m, col]
            lo, hi = df.loc[m, f"{col}_ci_low"], df.loc[m, f"{col}_ci_high"]
            ax.errorbar([mid], [yi], xerr=[[mid - lo], [hi - mid]] if np.isfinite(lo) else None,
                        fmt=s.marker, color=s.colour, ms=6, capsize=3, lw=1.4)
        ax.axvline(0.0, color="k", lw=0.8)
        if paper_fuel_pct is not None and col == "fuel_reduction_of_means_pct":
            ax.axvline(paper_fuel_pct, **st.PAPER_MARK,
                       label=f"paper: Dyna-Q {paper_fuel_pct:.2f} % less")
            ax.legend(fontsize=7, loc="lower left")
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(y, [st.method_style(m).name for m in methods])
    axes[0].set_ylim(-0.7, len(methods) - 0.3)
    n = int(df["n"].max()) if "n" in df.columns else 0
    fig.suptitle("Every controller against Krauss, positive = better: mean with its 95 % "
                 "paired bootstrap interval"
                 + (f" (up to {n} episodes per controller" if n else "")
                 + (f"; the road's panels over the {window:g} s window" if window else "")
                 + (")" if n else ""),
                 fontsize=10)
    return _save(fig, path)


def plot_fuel_decomposition(summary: pd.DataFrame | str | Path, path: str | Path) -> Path:
    """R-fuel decomposed: each controller's episode fuel saving against Krauss, F_K - F
    (positive = better), split into the part of the episode's length, (S_K - S) r_K, and the
    part of the rate, S (r_K - r), with their 95 % paired intervals.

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
    for key, label, off, colour in (("dfuel_length", "length: (S_K - S) r_K", 0.17, "0.35"),
                                    ("dfuel_rate", "rate: S (r_K - r)", -0.17, "tab:olive")):
        # the columns are F - F_K; drawn as the saving F_K - F (positive = better)
        mid = -df.loc[methods, f"{key}_mean"].to_numpy(dtype=float)
        lo = mid + df.loc[methods, f"{key}_ci_high"].to_numpy(dtype=float)
        hi = -df.loc[methods, f"{key}_ci_low"].to_numpy(dtype=float) - mid
        ax.barh(y + off, mid, height=0.32, color=colour, label=label)
        ax.errorbar(mid, y + off, xerr=np.vstack([lo, hi]), fmt="none", ecolor="k",
                    capsize=2, lw=0.8)
    for yi, m in zip(y, methods, strict=True):
        s = st.method_style(m)
        ax.plot(-df.loc[m, "dfuel_mean"], yi, marker=s.marker, color=s.colour, ms=7, ls="",
                markeredgecolor="k")
    ax.plot([], [], "ko", ms=5, label="total F_K - F (controller's marker)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, [st.method_style(m).name for m in methods])
    ax.set_xlabel(st.reduction_label("episode fuel on the same state", "L, the paper's k(v)")
                  + "\nblack bars: 95 % paired bootstrap intervals", fontsize=8)
    ax.set_title("Where the episode fuel saving comes from: the episode's length or the "
                 "rate (positive = better)", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)
