"""The learning figures: the training runs' learning curves (Fig. 4), each study's curves
and steps to timeout-free, and the greedy policies' held-out curves."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from replication.pipeline import style as st
from replication.pipeline.plots.canvas import _new_figure, _read, _save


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


def plot_survival(km: pd.DataFrame | str | Path, path: str | Path, budget: float,
                  title: str = "", censor_from: float | None = None) -> Path:
    """Kaplan-Meier curves of "still timing out" against real steps, one step line per
    variant with its 95 % band (issue 36: the last timeout as a time-to-event).

    Args:
        km: a study's ``survival.csv`` (:data:`replication.studies.survival.KM_COLUMNS`) or
            the table.
        path: PNG file to write.
        budget: the runs' budget (the x axis ends there; censored runs end at it).
        title: figure title.
        censor_from: where censoring starts (drawn as a dashed line; None: not drawn).
    """
    c = _read(km)
    fig = _new_figure(6.4, 4.0)
    ax = fig.add_subplot()
    for variant, g in c.groupby("variant", sort=False):
        g = g.sort_values("step")
        x = np.concatenate([[0.0], g["step"].to_numpy(dtype=float), [budget]])
        y = 100 * np.concatenate([[1.0], g["still_timing_out"].to_numpy(dtype=float),
                                  [g["still_timing_out"].iloc[-1]]])
        lo = 100 * np.concatenate([[1.0], g["ci_low"].to_numpy(dtype=float),
                                   [g["ci_low"].iloc[-1]]])
        hi = 100 * np.concatenate([[1.0], g["ci_high"].to_numpy(dtype=float),
                                   [g["ci_high"].iloc[-1]]])
        n = int(g["at_risk"].max()) if "at_risk" in g else 0
        line, = ax.step(x, y, where="post", lw=1.2, label=f"{variant} ({n} runs)")
        ax.fill_between(x, lo, hi, step="post", color=line.get_color(), alpha=0.15, lw=0)
    if censor_from is not None:
        ax.axvline(censor_from, color="0.5", ls="--", lw=0.8,
                   label="censored: still timing out after here")
    ax.set_xlim(0, budget)
    ax.set_ylim(-2, 102)
    ax.set_xlabel("real training steps")
    ax.set_ylabel("runs still timing out, %\n(Kaplan-Meier, 95 % band)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)
