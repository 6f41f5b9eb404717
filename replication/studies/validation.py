"""Validation of the macroscopic model against SUMO (Sec. 4.3: Table 1 and Fig. 3).

One evaluation episode is simulated in SUMO and recorded step by step
(:func:`record_episode`). The macroscopic model of :mod:`replication.core.model` is then fed
the TRUE state ``s_k`` of every step and its one-step prediction ``s_hat_{k+1}`` is
compared with SUMO's ``s_{k+1}`` (:func:`one_step_errors`), for two parameter sets:

- ``kalman``: starts from the initial parameters (or ``initial_params``, e.g. those of a
  training run) and is updated online with :meth:`MacroModel.update` from ``s_{k+1}``
  AFTER predicting step k, as in Algorithm 1 (each prediction uses only past data);
- ``untrained``: the paper's initial parameters (V = 15 m/s, R = 20 veh/cell on three
  lanes, 13.3 on two, Sec. 4.2), never updated.

Error definitions (per step, over the ``n`` cells; ``e_i = pred_i - true_i``):

- ``density_abs``, ``speed_abs``: ``mean_i |e_i|`` (veh/cell, m/s), Table 1's "absolute
  error" and Fig. 3's curve.
- ``density_rel``, ``speed_rel``: ``sum_i |e_i| / sum_i |true_i|``, the error relative to
  the quantity itself. Aggregated over an episode (:func:`table1`) as the ratio of the
  sums over all steps and cells, not as a mean of per-step ratios.
- ``density_rel_max``, ``speed_rel_max``: ``mean_i |e_i| / R0_i`` and ``mean_i |e_i| / V0``,
  the error relative to the quantity's scale (the cell's initial maximal density R0 and
  the initial maximal speed V0).

The paper does not define its relative errors. Its pairs are exactly consistent with the
second definition (0.12 / 20 veh/cell = 0.6 %, 1.5 / 15 m/s = 10 %) but not obviously
with the first (0.12 veh/cell being 0.6 % of the density would need a mean density of
20 veh/cell, the jam density of a three-lane cell, while a 1.5 m/s error being 10 % of
the speed needs a mean speed of 15 m/s, free flow). Both are reported; see
docs/validation.md.

Open-loop predictions over several steps (:func:`multi_step_errors`) go beyond the paper:
they show how fast the model drifts when it plans on its own predictions, as Dyna-Q does
for one step only.

The naive benchmark is persistence, "nothing changes" (:func:`persistence_predict`: the
cells unchanged, the platoon moved by its own kinematics): :func:`compare_predictors` adds
it to Table 1 and Fig. 3 and compares the model with it at horizons h = 1, 5, 10, 30
(:func:`predictor_errors`), on recorded episodes only (no simulation).

:func:`run_validation` caches everything under ``data/validation/<variant>-<hash>/``.
This module imports SUMO only through :mod:`replication.sim.env` and never imports torch.

Why one module of about 900 lines: the recording, the one-step errors, Table 1, Fig. 3's
curves and the calibration of the model's parameters all read the same recorded episode
layout; split, each part would re-derive it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from replication.config import (
    EnvConfig,
    ModelConfig,
    TrainConfig,
    config_hash,
    from_dict,
    to_dict,
    to_json,
)
from replication.core.model import MacroModel, PersistenceModel
from replication.core.state import StateLayout
from replication.io import atomic_to_csv, atomic_write_text
from replication.sim.env import PlatoonEnv
from replication.sim.rollout import record_episodes, rollout, states_from_table
from replication.sim.scenario import data_dir
from replication.studies.baseline import controller_config

__all__ = [
    "PARAM_SETS",
    "PAPER_TABLE1",
    "record_episode",
    "accels_from_table",
    "one_step_errors",
    "final_params",
    "multi_step_errors",
    "PREDICTORS",
    "HORIZONS",
    "PREDICTOR_COLUMNS",
    "persistence_predict",
    "persistence_errors",
    "predictor_errors",
    "pool_predictor_errors",
    "fig3_summary",
    "compare_predictors",
    "predictor_comparison",
    "policy_predictor_comparison",
    "table1",
    "table1_markdown",
    "validation_key",
    "run_validation",
    "load_run",
]

Policy = Callable[[np.ndarray], int]

PARAM_SETS = ("kalman", "untrained")
"""The two parameter sets of Fig. 3: Kalman-updated online, and the initial ones."""

PAPER_TABLE1: dict[str, dict[str, Any]] = {
    "Density": {"unit": "veh/cell", "abs": 0.12, "rel": 0.006},
    "Speed": {"unit": "m/s", "abs": 1.5, "rel": 0.10},
}
"""Table 1 of the paper: mean absolute and relative one-step prediction errors."""

_VERSION = "1"  # bump when the files written by run_validation change for the same inputs


# --------------------------------------------------------------------------------------
# SUMO episodes
# --------------------------------------------------------------------------------------


def record_episode(env_cfg: EnvConfig, policy: Policy | None = None,
                   warmup_index: int = 0) -> pd.DataFrame:
    """Simulate one SUMO evaluation episode and return its per-step table.

    Args:
        env_cfg: the environment. Without a policy its ``platoon_control`` is set to
            ``krauss`` (:func:`replication.studies.baseline.krauss_config`); with one, to ``agent``.
        policy: observation (2 + 2n,) -> action index; ``None`` lets SUMO's Krauss model
            drive the platoon.
        warmup_index: warm-up state the episode starts from (also the reset seed).

    Returns:
        The table of :func:`replication.sim.rollout.rollout` with a leading ``episode`` column:
        T + 1 rows (row 0 the initial state), the state columns, ``accel`` (realised
        acceleration under Krauss, commanded under a policy; NaN in row 0), reward terms.
    """
    cfg = controller_config(env_cfg, policy)
    env = PlatoonEnv(cfg)
    try:
        df = rollout(env, policy, seed=warmup_index, warmup_index=warmup_index)
    finally:
        env.close()
    df.insert(0, "episode", warmup_index)
    return df


def accels_from_table(df: pd.DataFrame) -> NDArray[np.float64]:
    """The platoon acceleration of each step of a rollout table, shape (T,).

    Row k (k >= 1) of the table holds the acceleration of step k-1 -> k: the realised
    ``(v_k - v_{k-1}) / dt`` under Krauss control, the commanded one under a policy.
    """
    return df["accel"].to_numpy(dtype=np.float64)[1:]


# --------------------------------------------------------------------------------------
# Error measures
# --------------------------------------------------------------------------------------


def _check_inputs(states: ArrayLike, accels: ArrayLike, n_cells: int
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    S = np.asarray(states, dtype=np.float64)
    a = np.asarray(accels, dtype=np.float64)
    dim = StateLayout(n_cells).dim
    if S.ndim != 2 or S.shape[1] != dim:
        raise ValueError(f"states must have shape (T + 1, {dim}), got {S.shape}")
    if a.shape != (S.shape[0] - 1,):
        raise ValueError(f"accels must have shape (T,) = ({S.shape[0] - 1},), got {a.shape}")
    if S.shape[0] < 2:
        raise ValueError("need at least two states (one step)")
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(a))):
        raise ValueError("states and accels must be finite")
    return S, a


def _errors(pred: NDArray[np.float64], true: NDArray[np.float64], R0: NDArray[np.float64],
            V0: float) -> dict[str, NDArray[np.float64]]:
    """Error measures of predictions ``pred`` against ``true``, both (..., 2 + 2n).

    Returns a dict of arrays of shape (...,); see the module docstring for definitions.
    """
    lay = StateLayout.of(pred)
    e = np.abs(pred - true)
    e_rho, e_v = e[..., lay.rho], e[..., lay.vbar]
    t_rho, t_v = np.abs(true[..., lay.rho]), np.abs(true[..., lay.vbar])
    with np.errstate(divide="ignore", invalid="ignore"):
        rho_rel = np.where(t_rho.sum(-1) > 0, e_rho.sum(-1) / t_rho.sum(-1), np.nan)
        v_rel = np.where(t_v.sum(-1) > 0, e_v.sum(-1) / t_v.sum(-1), np.nan)
    return {
        "density_abs": e_rho.mean(-1),
        "speed_abs": e_v.mean(-1),
        "density_rel": rho_rel,
        "speed_rel": v_rel,
        "density_rel_max": (e_rho / R0).mean(-1),
        "speed_rel_max": e_v.mean(-1) / V0,
        "density_true": t_rho.mean(-1),
        "speed_true": t_v.mean(-1),
        "x_p_abs": e[..., lay.X_P],
        "v_p_abs": e[..., lay.V_P],
    }


def _model(env_cfg: EnvConfig, model_cfg: ModelConfig | None,
           params: dict[str, ArrayLike] | None) -> MacroModel:
    """A model at the initial parameters, or at ``params`` (``V``, ``R``, optional ``P``)."""
    model = MacroModel(env_cfg, model_cfg if model_cfg is not None else ModelConfig())
    if params is not None:
        state = model.state_dict()
        state.update({k: np.asarray(v, dtype=np.float64) for k, v in params.items()
                      if k in ("V", "R", "P")})
        model.load_state_dict(state)
    return model


def one_step_errors(states: ArrayLike, accels: ArrayLike, env_cfg: EnvConfig,
                    model_cfg: ModelConfig | None = None,
                    initial_params: dict[str, ArrayLike] | None = None) -> pd.DataFrame:
    """One-step prediction errors from the true states, Kalman-updated vs untrained.

    At every step k = 0 .. T-1 each model predicts ``s_hat_{k+1} = model(s_k, a_k)`` from
    SUMO's true state ``s_k``; the error is taken against SUMO's ``s_{k+1}``. Then (and
    only then) the ``kalman`` model is updated with ``s_{k+1}`` (Algorithm 1), so both
    parameter sets coincide at k = 0 when ``initial_params`` is None.

    Args:
        states: SUMO states, shape (T + 1, 2 + 2n)
            (:func:`replication.sim.rollout.states_from_table`).
        accels: platoon acceleration of each step, shape (T,) (:func:`accels_from_table`).
        env_cfg: the environment (geometry, boundary inflow, empty-cell speed).
        model_cfg: the model (initial parameters, Kalman settings); default ``ModelConfig()``.
        initial_params: starting ``V`` (n_seg,), ``R`` (n_seg,) and optionally ``P``
            (n_seg, 2, 2) of the ``kalman`` model, e.g. from a training run; ``None`` starts
            from the initial parameters. The ``untrained`` model always uses the latter.

    Returns:
        Long table of 2 T rows, one per (parameter set, step): ``params`` (``kalman`` or
        ``untrained``), ``step`` (k + 1, the predicted state's row in the rollout table),
        the error measures ``density_abs``, ``speed_abs``, ``density_rel``, ``speed_rel``,
        ``density_rel_max``, ``speed_rel_max`` (module docstring), ``density_true`` and
        ``speed_true`` (mean true value over cells), ``x_p_abs`` and ``v_p_abs`` (platoon),
        and the parameters used for the prediction, ``V_1 .. V_m`` and ``R_1 .. R_m`` per
        segment.
    """
    model_cfg = model_cfg if model_cfg is not None else ModelConfig()
    n = env_cfg.scenario.n_cells
    S, a = _check_inputs(states, accels, n)
    T = len(a)
    models = {"kalman": _model(env_cfg, model_cfg, initial_params),
              "untrained": _model(env_cfg, model_cfg, None)}
    R0 = models["untrained"].R_cell
    V0 = float(model_cfg.V0)
    m = models["kalman"].n_segments
    preds = {k: np.empty((T, S.shape[1])) for k in models}
    V = {k: np.empty((T, m)) for k in models}
    R = {k: np.empty((T, m)) for k in models}
    for k in range(T):
        for name, model in models.items():
            V[name][k], R[name][k] = model.V, model.R
            preds[name][k] = model.predict(S[k], a[k])[0]
        # Algorithm 1: the real transition updates the model after it was used
        models["kalman"].update(S[k + 1])
    frames = []
    for name in PARAM_SETS:
        cols: dict[str, Any] = {"params": name, "step": np.arange(1, T + 1)}
        cols.update(_errors(preds[name], S[1:], R0, V0))
        cols.update({f"V_{j + 1}": V[name][:, j] for j in range(m)})
        cols.update({f"R_{j + 1}": R[name][:, j] for j in range(m)})
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def final_params(errors_df: pd.DataFrame, params: str = "kalman",
                 episode: int | None = None) -> dict[str, NDArray[np.float64]]:
    """The parameters ``V`` and ``R`` (n_seg,) used for the last prediction of a table.

    Args:
        errors_df: a table of :func:`one_step_errors` (optionally with ``episode``).
        params: which parameter set.
        episode: which episode, if the table has an ``episode`` column (default: the last).
    """
    df = errors_df[errors_df["params"] == params]
    if "episode" in df.columns:
        df = df[df["episode"] == (df["episode"].iloc[-1] if episode is None else episode)]
    last = df.sort_values("step").iloc[-1]
    vs = sorted((c for c in df.columns if c.startswith("V_")), key=lambda c: int(c[2:]))
    rs = sorted((c for c in df.columns if c.startswith("R_")), key=lambda c: int(c[2:]))
    return {"V": last[vs].to_numpy(dtype=np.float64), "R": last[rs].to_numpy(dtype=np.float64)}


def multi_step_errors(states: ArrayLike, accels: ArrayLike, env_cfg: EnvConfig,
                      model_cfg: ModelConfig | None = None,
                      horizons: Sequence[int] = (1, 5, 10),
                      params: dict[str, ArrayLike] | None = None) -> pd.DataFrame:
    """Open-loop prediction errors h steps ahead (not in the paper).

    From every start k with k + h <= T the model (fixed parameters) is applied h times to
    its own predictions with the recorded accelerations ``a_k .. a_{k+h-1}`` and compared
    with SUMO's ``s_{k+h}``. For h = 1 this is the one-step error of fixed parameters.

    Args:
        states: SUMO states, shape (T + 1, 2 + 2n).
        accels: platoon accelerations, shape (T,).
        env_cfg: the environment.
        model_cfg: the model; default ``ModelConfig()``.
        horizons: prediction horizons h >= 1, in steps; those longer than T are skipped.
        params: ``V``, ``R`` (n_seg,) (and optionally ``P``); ``None`` uses the initial ones.

    Returns:
        One row per horizon: ``horizon``, ``n_starts`` (number of start states k), the
        means over starts of the error measures of :func:`one_step_errors`
        (``density_abs``, ``speed_abs``, ``density_rel_max``, ``speed_rel_max``,
        ``x_p_abs``, ``v_p_abs``) and the ratio-of-sums ``density_rel``, ``speed_rel``.
    """
    model = _model(env_cfg, model_cfg, params)
    return _open_loop(states, accels, env_cfg, model_cfg, horizons,
                      lambda s, a: model.predict(s, a)[0], _MULTISTEP_COLUMNS)


_MULTISTEP_COLUMNS = ["horizon", "n_starts", "density_abs", "speed_abs", "density_rel",
                      "speed_rel", "density_rel_max", "speed_rel_max", "x_p_abs", "v_p_abs"]


def _horizons(horizons: Sequence[int]) -> list[int]:
    out = [int(h) for h in horizons]
    bad = [h for h in out if h < 1]
    if bad:
        raise ValueError(f"horizons must be >= 1, got {bad[0]}")
    return out


def _horizon_row(h: int, pred: NDArray[np.float64], true: NDArray[np.float64],
                 R0: NDArray[np.float64], V0: float) -> dict[str, Any]:
    """One row of :func:`multi_step_errors` from the h-step predictions of every start."""
    err = _errors(pred, true, R0, V0)
    row: dict[str, Any] = {"horizon": h, "n_starts": len(pred)}
    for key in ("density_abs", "speed_abs", "density_rel_max", "speed_rel_max",
                "x_p_abs", "v_p_abs"):
        row[key] = float(err[key].mean())
    row["density_rel"] = _ratio(err["density_abs"].sum(), err["density_true"].sum())
    row["speed_rel"] = _ratio(err["speed_abs"].sum(), err["speed_true"].sum())
    row["density_true"] = float(err["density_true"].mean())
    row["speed_true"] = float(err["speed_true"].mean())
    return row


def _open_loop(states: ArrayLike, accels: ArrayLike, env_cfg: EnvConfig,
               model_cfg: ModelConfig | None, horizons: Sequence[int],
               predict: Callable[[NDArray[np.float64], NDArray[np.float64]],
                                 NDArray[np.float64]],
               columns: list[str]) -> pd.DataFrame:
    """Open-loop errors of a batched fixed predictor ``predict(states, accels) -> next``."""
    n = env_cfg.scenario.n_cells
    S, a = _check_inputs(states, accels, n)
    T = len(a)
    R0 = _model(env_cfg, model_cfg, None).R_cell
    V0 = float((model_cfg if model_cfg is not None else ModelConfig()).V0)
    rows = []
    for h in _horizons(horizons):
        if h > T:
            continue
        starts = np.arange(T - h + 1)
        s = S[starts]
        for j in range(h):
            s = predict(s, a[starts + j])
        rows.append(_horizon_row(h, s, S[starts + h], R0, V0))
    return pd.DataFrame(rows, columns=columns)


# --------------------------------------------------------------------------------------
# Naive predictors: "nothing changes"
# --------------------------------------------------------------------------------------


def persistence_predict(s: ArrayLike, accel: ArrayLike, env_cfg: EnvConfig
                        ) -> NDArray[np.float64]:
    """The persistence predictor ("nothing changes") for a batch of states.

    The cell densities and speeds are predicted unchanged, ``rho(k+1) = rho(k)`` and
    ``v(k+1) = v(k)``; the platoon moves by its own kinematics
    (:func:`replication.core.model.platoon_step` with the commanded acceleration, limited to
    [0, speed limit] and not by the traffic ahead), so that the platoon's two numbers are
    predicted as well as without any traffic model.

    Args:
        s: states, shape (B, 2 + 2n) or (2 + 2n,).
        accel: platoon accelerations, m/s^2, shape (B,) or ().
        env_cfg: the environment (time step, speed limit).

    Returns:
        The predicted states, the shape of ``s``
        (:meth:`replication.core.model.PersistenceModel.predict`).
    """
    # the same predictor Dyna-Q plans with under planning_model="persistence"
    return PersistenceModel(env_cfg).predict(s, accel)[0]


def persistence_errors(states: ArrayLike, accels: ArrayLike, env_cfg: EnvConfig,
                       model_cfg: ModelConfig | None = None) -> pd.DataFrame:
    """One-step errors of the persistence predictor, in the layout of :func:`one_step_errors`.

    Returns:
        T rows with ``params`` = ``persistence``, ``step`` and the error measures of
        :func:`one_step_errors` (no ``V_j`` / ``R_j`` columns: it has no parameters).
    """
    n = env_cfg.scenario.n_cells
    S, a = _check_inputs(states, accels, n)
    R0 = _model(env_cfg, model_cfg, None).R_cell
    V0 = float((model_cfg if model_cfg is not None else ModelConfig()).V0)
    cols: dict[str, Any] = {"params": "persistence", "step": np.arange(1, len(a) + 1)}
    cols.update(_errors(persistence_predict(S[:-1], a, env_cfg), S[1:], R0, V0))
    return pd.DataFrame(cols)


PREDICTORS = ("kalman", "kalman_final", "untrained", "persistence")
"""The predictors of :func:`predictor_errors`: the model with its parameters Kalman-updated
online (``kalman``, as in Table 1), the model with the Kalman parameters reached at the
episode's end (``kalman_final``, in-sample), the model with the initial parameters
(``untrained``), and "nothing changes" (``persistence``, :func:`persistence_predict`)."""

HORIZONS = (1, 5, 10, 30)
"""The horizons of the predictor comparison, steps."""

PREDICTOR_COLUMNS = ["predictor", "horizon", "n_starts", "density_abs", "speed_abs",
                     "density_rel", "speed_rel", "density_rel_max", "speed_rel_max",
                     "x_p_abs", "v_p_abs", "density_true", "speed_true"]


def _predict_cells(model: MacroModel, s: NDArray[np.float64], accel: NDArray[np.float64],
                   V_cell: NDArray[np.float64], R_cell: NDArray[np.float64]
                   ) -> NDArray[np.float64]:
    """:meth:`MacroModel.predict` of a batch with per-state cell parameters (B, n)."""
    from replication.core.model import predict_step

    sc = model.env_cfg.scenario
    return predict_step(s, accel, V_cell, R_cell, dt=sc.dt, dx=sc.dx, x0=sc.preheat_length,
                        v_max=sc.speed_limit, upstream=model.cfg.upstream,
                        inflow_flow=model._inflow_flow,
                        count_platoon=model.env_cfg.count_platoon,
                        empty_speed=model._empty_speed)[0]


def predictor_errors(states: ArrayLike, accels: ArrayLike, env_cfg: EnvConfig,
                     model_cfg: ModelConfig | None = None,
                     horizons: Sequence[int] = HORIZONS,
                     initial_params: dict[str, ArrayLike] | None = None) -> pd.DataFrame:
    """Open-loop h-step errors of the model and of persistence on one episode.

    From every start k with k + h <= T each predictor is applied h times to its own
    predictions with the recorded accelerations and compared with SUMO's ``s_{k+h}``
    (as :func:`multi_step_errors`). The predictors are :data:`PREDICTORS`; for ``kalman``
    the parameters at start k are those the online filter has after the updates with
    ``s_1 .. s_k`` (Algorithm 1), so its h = 1 row is Table 1's ``kalman`` error, and they
    stay fixed over the h steps. ``kalman_final`` uses the parameters of the episode's last
    online prediction (:func:`final_params`), as the ``kalman`` rows of ``multistep.csv``.

    Args:
        states, accels, env_cfg, model_cfg: as for :func:`one_step_errors`.
        horizons: horizons h >= 1; those longer than T are skipped.
        initial_params: starting parameters of the online ``kalman`` filter.

    Returns:
        One row per (predictor, horizon), columns :data:`PREDICTOR_COLUMNS`: the columns of
        :func:`multi_step_errors` plus ``density_true`` and ``speed_true`` (the mean true
        values over the starts, so that episodes can be pooled into ratios of sums).
    """
    model_cfg = model_cfg if model_cfg is not None else ModelConfig()
    n = env_cfg.scenario.n_cells
    S, a = _check_inputs(states, accels, n)
    T = len(a)
    hs = [h for h in _horizons(horizons) if h <= T]
    cols = PREDICTOR_COLUMNS[1:]
    frames = []
    # online Kalman: the filter's parameters at each start, then fixed over the horizon
    kalman = _model(env_cfg, model_cfg, initial_params)
    R0 = _model(env_cfg, model_cfg, None).R_cell
    V0 = float(model_cfg.V0)
    V_at = np.empty((T, kalman.n_cells))
    R_at = np.empty((T, kalman.n_cells))
    for k in range(T):
        V_at[k], R_at[k] = kalman.V_cell, kalman.R_cell
        final = kalman.params()  # those of the episode's last prediction (final_params)
        kalman.update(S[k + 1])
    rows = []
    for h in hs:
        starts = np.arange(T - h + 1)
        s = S[starts]
        for j in range(h):
            s = _predict_cells(kalman, s, a[starts + j], V_at[starts], R_at[starts])
        rows.append(_horizon_row(h, s, S[starts + h], R0, V0))
    frames.append(pd.DataFrame(rows, columns=cols).assign(predictor="kalman"))
    for name, params in (("kalman_final", final), ("untrained", None)):
        fixed = _model(env_cfg, model_cfg, params)
        df = _open_loop(S, a, env_cfg, model_cfg, hs,
                        lambda s_, a_, m_=fixed: m_.predict(s_, a_)[0], cols)
        frames.append(df.assign(predictor=name))
    df = _open_loop(S, a, env_cfg, model_cfg, hs,
                    lambda s_, a_: persistence_predict(s_, a_, env_cfg), cols)
    frames.append(df.assign(predictor="persistence"))
    return pd.concat(frames, ignore_index=True)[PREDICTOR_COLUMNS]


def pool_predictor_errors(df: pd.DataFrame) -> pd.DataFrame:
    """Pool :func:`predictor_errors` tables of several episodes (``episode`` column).

    Every start state of every episode weighs the same: means are weighted by ``n_starts``
    and the "of value" relative errors are ratios of the pooled sums.

    Returns:
        One row per (predictor, horizon) with the columns of :data:`PREDICTOR_COLUMNS`
        (``n_starts`` summed), plus ``episodes``, and for the model's predictors
        ``density_vs_persistence`` and ``speed_vs_persistence``: the ratio of the
        predictor's mean absolute error to persistence's at the same horizon (< 1: the
        predictor beats persistence).
    """
    means = ["density_abs", "speed_abs", "density_rel_max", "speed_rel_max", "x_p_abs",
             "v_p_abs", "density_true", "speed_true"]
    rows = []
    for (pred, h), sub in df.groupby(["predictor", "horizon"], sort=False):
        w = sub["n_starts"].to_numpy(dtype=np.float64)
        row: dict[str, Any] = {"predictor": pred, "horizon": int(h), "n_starts": int(w.sum())}
        for key in means:
            row[key] = float(np.sum(sub[key].to_numpy() * w) / w.sum())
        row["density_rel"] = _ratio(row["density_abs"], row["density_true"])
        row["speed_rel"] = _ratio(row["speed_abs"], row["speed_true"])
        row["episodes"] = int(sub["episode"].nunique()) if "episode" in sub else 1
        rows.append(row)
    out = pd.DataFrame(rows)[PREDICTOR_COLUMNS + ["episodes"]]
    base = out[out["predictor"] == "persistence"].set_index("horizon")
    for key in ("density", "speed"):
        ref = out["horizon"].map(base[f"{key}_abs"])
        out[f"{key}_vs_persistence"] = out[f"{key}_abs"] / ref
    order = {p: i for i, p in enumerate(PREDICTORS)}
    out = out.sort_values(["horizon", "predictor"], key=lambda c: c.map(order)
                          if c.name == "predictor" else c, kind="stable")
    return out.reset_index(drop=True)


def fig3_summary(errors_df: pd.DataFrame, threshold: float = 1.5) -> pd.DataFrame:
    """Statistics of Fig. 3's curves with and without the first step.

    Fig. 3's curve is, per step, the mean absolute speed error over cells (averaged over
    the episodes of the table). The first step of an episode is predicted with the initial
    parameters, before the Kalman filter has seen any state of the episode (Algorithm 1's
    order: predict, then update), so a peak at step 1 comes from there.

    Args:
        errors_df: :func:`one_step_errors` (and :func:`persistence_errors`) rows, with
            ``params``, ``step``, ``speed_abs`` and ``density_abs``.
        threshold: the paper's bound on the Kalman speed error, m/s.

    Returns:
        One row per (``params``, ``steps``), ``steps`` being ``all`` (the paper's order)
        or ``from step 2`` (the first step left out): ``n_steps``, the curve's
        ``speed_mean``, ``speed_max``, ``speed_max_step`` (step of the maximum),
        ``speed_min``, ``share_above_threshold`` (share of steps whose curve value exceeds
        ``threshold``), ``threshold``, and ``density_mean``.
    """
    rows = []
    for name, sub in errors_df.groupby("params", sort=False):
        curve = sub.groupby("step")[["speed_abs", "density_abs"]].mean()
        for label, c in (("all", curve), ("from step 2", curve[curve.index >= 2])):
            v = c["speed_abs"]
            rows.append({"params": name, "steps": label, "n_steps": len(c),
                         "speed_mean": float(v.mean()), "speed_max": float(v.max()),
                         "speed_max_step": int(v.idxmax()), "speed_min": float(v.min()),
                         "share_above_threshold": float((v > threshold).mean()),
                         "threshold": threshold,
                         "density_mean": float(c["density_abs"].mean())})
    return pd.DataFrame(rows)


def compare_predictors(tables: Mapping[int, pd.DataFrame], env_cfg: EnvConfig,
                       model_cfg: ModelConfig | None = None,
                       horizons: Sequence[int] = HORIZONS,
                       initial_params: dict[str, ArrayLike] | None = None,
                       errors: pd.DataFrame | None = None) -> dict[str, pd.DataFrame]:
    """The model against persistence on recorded SUMO episodes (no simulation).

    Args:
        tables: episode index -> rollout table (:func:`record_episode`, or the per-step
            tables of :mod:`replication.studies.evaluation`, one episode each).
        env_cfg: the environment recorded (the predictions do not depend on who drove).
        model_cfg, initial_params: as for :func:`one_step_errors`.
        horizons: the horizons of the multi-step comparison.
        errors: the episodes' :func:`one_step_errors` (with ``episode``) if already
            computed; otherwise they are computed here.

    Returns:
        - ``errors``: :func:`persistence_errors` of every episode (with ``episode``), the
          persistence rows that Fig. 3 and Table 1 gain;
        - ``table1``: :func:`table1` over ``kalman``, ``untrained`` and ``persistence``;
        - ``fig3``: :func:`fig3_summary` of all three, with and without the first step;
        - ``multistep``: :func:`predictor_errors` per episode (with ``episode``);
        - ``predictors``: :func:`pool_predictor_errors` of it.
    """
    n = env_cfg.scenario.n_cells
    pers, multi, model_err = [], [], []
    for i in sorted(tables):
        df = tables[i].sort_values("step") if "step" in tables[i] else tables[i]
        S, a = states_from_table(df, n), accels_from_table(df)
        if errors is None:
            e = one_step_errors(S, a, env_cfg, model_cfg, initial_params)
            e.insert(0, "episode", i)
            model_err.append(e)
        e = persistence_errors(S, a, env_cfg, model_cfg)
        e.insert(0, "episode", i)
        pers.append(e)
        m = predictor_errors(S, a, env_cfg, model_cfg, horizons, initial_params)
        m.insert(0, "episode", i)
        multi.append(m)
    if errors is None:
        errors = pd.concat(model_err, ignore_index=True)
    pers_df = pd.concat(pers, ignore_index=True)
    multi_df = pd.concat(multi, ignore_index=True)
    combined = pd.concat([errors, pers_df], ignore_index=True)
    return {"errors": pers_df,
            "table1": table1(combined, (*PARAM_SETS, "persistence")),
            "fig3": fig3_summary(combined),
            "multistep": multi_df,
            "predictors": pool_predictor_errors(multi_df)}


def predictor_comparison(paths: dict[str, Path], env_cfg: EnvConfig,
                         model_cfg: ModelConfig | None = None,
                         horizons: Sequence[int] = HORIZONS,
                         initial_params: dict[str, ArrayLike] | None = None
                         ) -> dict[str, pd.DataFrame]:
    """:func:`compare_predictors` on the episodes of a :func:`run_validation` folder.

    Args:
        paths: the output of :func:`run_validation` (its ``errors`` and ``episode-<i>``).
        env_cfg, model_cfg, initial_params: as given to :func:`run_validation`.
        horizons: the horizons of the multi-step comparison.
    """
    tables = {int(k.split("-")[1]): pd.read_csv(v) for k, v in paths.items()
              if k.startswith("episode-")}
    return compare_predictors(tables, env_cfg, model_cfg, horizons, initial_params,
                              errors=pd.read_csv(paths["errors"]))


def policy_predictor_comparison(env_cfg: EnvConfig, runs: Mapping[str, Path],
                                episodes: Sequence[int], algo: str = "dyna",
                                horizons: Sequence[int] = HORIZONS
                                ) -> dict[str, pd.DataFrame]:
    """:func:`compare_predictors` on the trained policies' evaluation episodes.

    The episodes are those of :func:`replication.studies.evaluation.episode_steps` (the same
    recordings, cached under ``data/evaluation/``, that ``04_evaluation`` and
    :func:`replication.pipeline.experiments.policy_model_errors` use: Table 1 as the paper measures
    it); for each run of algorithm ``algo`` (its ``config.json``) the ``kalman`` parameters
    start from those its model ended training with (``model_params.npz``), as there.

    Args:
        env_cfg: the evaluation environment
            (:func:`replication.pipeline.experiments.evaluation_env_config`).
        runs: run name -> finished run folder.
        episodes: warm-up state indices.
        algo: which runs (``dyna`` or ``dqn``).
        horizons: the horizons of the multi-step comparison.

    Returns:
        The tables of :func:`compare_predictors`, each with a ``run`` column (``table1``
        and ``predictors`` pooled over all runs' episodes, ``fig3`` over the steps of all
        runs' episodes).
    """
    from replication.studies.evaluation import episode_steps, trained_controllers

    frames: dict[str, list[pd.DataFrame]] = {"errors": [], "multistep": [], "model": []}
    for ctrl in trained_controllers(dict(runs)):
        if ctrl.algo != algo:
            continue
        name, run_dir = ctrl.name, ctrl.run_path
        steps = episode_steps(env_cfg, ctrl, episodes)
        params_path = run_dir / "model_params.npz"
        params = dict(np.load(params_path)) if params_path.exists() else None
        tables = {int(ep): df.sort_values("step") for ep, df in steps.groupby("episode")}
        n = env_cfg.scenario.n_cells
        model = []
        for ep, df in tables.items():
            e = one_step_errors(states_from_table(df, n), accels_from_table(df), env_cfg,
                                initial_params=params)
            e.insert(0, "episode", ep)
            model.append(e)
        model_df = pd.concat(model, ignore_index=True)
        out = compare_predictors(tables, env_cfg, None, horizons, params, errors=model_df)
        frames["model"].append(model_df.assign(run=name))
        frames["errors"].append(out["errors"].assign(run=name))
        frames["multistep"].append(out["multistep"].assign(run=name))
    if not frames["errors"]:
        raise ValueError(f"no {algo} run among {sorted(runs)}")
    pers = pd.concat(frames["errors"], ignore_index=True)
    model = pd.concat(frames["model"], ignore_index=True)
    multi = pd.concat(frames["multistep"], ignore_index=True)
    combined = pd.concat([model, pers], ignore_index=True)
    pooled = multi.assign(episode=multi["run"] + "/" + multi["episode"].astype(str))
    return {"errors": pers,
            "table1": table1(combined, (*PARAM_SETS, "persistence")),
            "fig3": fig3_summary(combined),
            "multistep": multi,
            "predictors": pool_predictor_errors(pooled)}


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else math.nan


# --------------------------------------------------------------------------------------
# Table 1
# --------------------------------------------------------------------------------------


def table1(errors_df: pd.DataFrame, param_sets: Sequence[str] = PARAM_SETS) -> pd.DataFrame:
    """Table 1: mean absolute and relative one-step errors over all cells and steps.

    Args:
        errors_df: a table of :func:`one_step_errors` (any number of episodes stacked),
            optionally with :func:`persistence_errors` rows.
        param_sets: the ``params`` values tabulated, in order; default :data:`PARAM_SETS`
            (add ``persistence`` for the naive predictor).

    Returns:
        Rows ``Density`` and ``Speed`` (index ``quantity``); columns ``unit``, then for each
        parameter set P in ``param_sets``: ``P_abs`` (mean absolute error over
        all cells and steps), ``P_rel`` (sum of |errors| / sum of true values over all cells
        and steps) and ``P_rel_max`` (mean |error| relative to R0 / V0); then the paper's
        ``paper_abs`` and ``paper_rel``. Relative errors are fractions (0.1 = 10 %).
    """
    rows = []
    for quantity, key in (("Density", "density"), ("Speed", "speed")):
        row: dict[str, Any] = {"quantity": quantity, "unit": PAPER_TABLE1[quantity]["unit"]}
        for name in param_sets:
            df = errors_df[errors_df["params"] == name]
            row[f"{name}_abs"] = float(df[f"{key}_abs"].mean())
            row[f"{name}_rel"] = _ratio(df[f"{key}_abs"].sum(), df[f"{key}_true"].sum())
            row[f"{name}_rel_max"] = float(df[f"{key}_rel_max"].mean())
        row["paper_abs"] = PAPER_TABLE1[quantity]["abs"]
        row["paper_rel"] = PAPER_TABLE1[quantity]["rel"]
        rows.append(row)
    return pd.DataFrame(rows).set_index("quantity")


def table1_markdown(table: pd.DataFrame, digits: int = 3) -> str:
    """Markdown rendering of :func:`table1` (relative errors in %).

    Args:
        table: the output of :func:`table1` (or the same read back from ``table1.csv``
            with ``index_col="quantity"``).
        digits: significant digits of the absolute errors.
    """
    labels = {"abs": "abs. error", "rel": "rel. error (of value)",
              "rel_max": "rel. error (of R0/V0)"}
    names = [c[:-len("_abs")] for c in table.columns if c.endswith("_abs") and c != "paper_abs"]
    cols = [f"{name}_{kind}" for name in (*names, "paper")
            for kind in ("abs", "rel", "rel_max") if f"{name}_{kind}" in table.columns]
    header = ["", "unit"] + [
        "paper: abs. error" if c == "paper_abs" else "paper: rel. error (undefined)"
        if c == "paper_rel" else f"{c.split('_', 1)[0]}: {labels[c.split('_', 1)[1]]}"
        for c in cols]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for quantity, row in table.iterrows():
        cells = [str(quantity), str(row["unit"])]
        for col in cols:
            value = float(row[col])
            if math.isnan(value):
                cells.append("n/a")
            elif col.endswith(("_rel", "_rel_max")):
                cells.append(f"{100 * value:.2f} %")
            else:
                cells.append(f"{value:.{digits}g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# The cached validation run
# --------------------------------------------------------------------------------------

_OUTPUTS = {"errors": "errors.csv", "multistep": "multistep.csv", "table1": "table1.csv",
            "table1_md": "table1.md"}


def _jsonable_params(params: dict[str, ArrayLike] | None) -> dict[str, Any] | None:
    if params is None:
        return None
    return {k: np.asarray(v, dtype=np.float64).round(12).tolist() for k, v in params.items()}


def validation_key(env_cfg: EnvConfig, model_cfg: ModelConfig | None = None,
                   episodes: Iterable[int] = (0,), policy_id: str | None = None,
                   initial_params: dict[str, ArrayLike] | None = None,
                   horizons: Sequence[int] = (1, 5, 10)) -> dict[str, Any]:
    """Everything a validation's results depend on, as saved in its ``config.json``.

    ``env_cfg`` is taken as given (callers pass it through the Krauss/agent switch first).
    """
    return {"env": to_dict(env_cfg),
            "model": to_dict(model_cfg if model_cfg is not None else ModelConfig()),
            "episodes": [int(i) for i in episodes], "policy": policy_id or "krauss",
            "initial_params": _jsonable_params(initial_params),
            "horizons": [int(h) for h in horizons], "version": _VERSION}


def run_validation(env_cfg: EnvConfig, model_cfg: ModelConfig | None = None,
                   episodes: Iterable[int] = (0,), policy: Policy | None = None,
                   out_dir: str | Path | None = None, *, policy_id: str | None = None,
                   initial_params: dict[str, ArrayLike] | None = None,
                   horizons: Sequence[int] = (1, 5, 10)) -> dict[str, Path]:
    """Validate the model on SUMO episodes and write the results (cached).

    Writes, each file atomically, into ``<out_dir>/<variant>-<hash>/`` (``out_dir``
    defaults to ``data/validation``; the hash is that of :func:`validation_key`):

    - ``config.json``: the validation key (environment, model, episodes, policy, ...);
    - ``episode-<i>.csv``: the SUMO rollout table of each episode (:func:`record_episode`);
    - ``errors.csv``: :func:`one_step_errors` of every episode, with an ``episode`` column;
      the ``kalman`` model restarts from ``initial_params`` in every episode;
    - ``multistep.csv``: :func:`multi_step_errors` per episode for the ``untrained``
      parameters and the ``kalman`` parameters at the end of that episode (fitted on the
      same episode: in-sample), with ``episode`` and ``params`` columns;
    - ``table1.csv`` and ``table1.md``: :func:`table1` over all episodes.

    A rerun with the same inputs returns the existing files without simulating; an
    interrupted run resumes from the episode tables already written.

    Args:
        env_cfg: the environment (``platoon_control`` is set to ``krauss`` without a
            policy and to ``agent`` with one).
        model_cfg: the model; default ``ModelConfig()``.
        episodes: warm-up state indices, each in ``[0, env_cfg.n_warmup_states)``.
        policy: observation -> action index; ``None`` for the Krauss-driven platoon.
        out_dir: output root (default ``data/validation``).
        policy_id: a name identifying ``policy`` in the cache key (e.g. the run folder);
            required with a policy.
        initial_params: starting parameters of the ``kalman`` model (see
            :func:`one_step_errors`).
        horizons: horizons of :func:`multi_step_errors`.

    Returns:
        Paths by name: ``folder``, ``config``, ``errors``, ``multistep``, ``table1``,
        ``table1_md`` and ``episode-<i>`` for each episode.

    Raises:
        ValueError: a policy without ``policy_id``, or an episode index out of range.
    """
    if policy is not None and not policy_id:
        raise ValueError("a policy needs a policy_id naming it in the cache key")
    model_cfg = model_cfg if model_cfg is not None else ModelConfig()
    cfg = controller_config(env_cfg, policy)
    episodes = [int(i) for i in episodes]
    for i in episodes:
        if not 0 <= i < cfg.n_warmup_states:
            raise ValueError(f"episodes must be warm-up indices in [0, {cfg.n_warmup_states - 1}]"
                             f", got {i}")
    key = validation_key(cfg, model_cfg, episodes, policy_id if policy else None,
                         initial_params, horizons)
    root = Path(out_dir) if out_dir is not None else data_dir() / "validation"
    folder = root / f"{cfg.scenario.variant}-{config_hash(key)}"
    paths: dict[str, Path] = {"folder": folder, "config": folder / "config.json"}
    paths.update({name: folder / fname for name, fname in _OUTPUTS.items()})
    paths.update({f"episode-{i}": folder / f"episode-{i}.csv" for i in episodes})
    if all(p.exists() for name, p in paths.items() if name != "folder"):
        return paths

    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(paths["config"], to_json(key))
    recorded = record_episodes(cfg, "episode", policy, episodes, folder, "episode-{i}.csv")
    # the same numbers whether fresh or reused
    tables = {i: pd.read_csv(path) for i, path in zip(episodes, recorded, strict=True)}

    errors_df, multi_df = _episode_errors(tables, cfg, model_cfg, initial_params, horizons)
    table = table1(errors_df)
    atomic_to_csv(errors_df, paths["errors"])
    atomic_to_csv(multi_df, paths["multistep"])
    atomic_write_text(paths["table1"], table.to_csv())
    atomic_write_text(paths["table1_md"], table1_markdown(table))  # last: marks completion
    return paths


def _episode_errors(tables: dict[int, pd.DataFrame], cfg: EnvConfig, model_cfg: ModelConfig,
            initial_params: dict[str, ArrayLike] | None, horizons: Sequence[int]
            ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One-step errors of every episode (``episode`` column) and multi-step errors for the
    untrained and each episode's final Kalman parameters (``episode``, ``params`` columns)."""
    n = cfg.scenario.n_cells
    errors, multi = [], []
    for i, df in tables.items():
        S, a = states_from_table(df, n), accels_from_table(df)
        err = one_step_errors(S, a, cfg, model_cfg, initial_params)
        err.insert(0, "episode", i)
        errors.append(err)
        for name, params in (("untrained", None), ("kalman", final_params(err, "kalman"))):
            ms = multi_step_errors(S, a, cfg, model_cfg, horizons, params)
            ms.insert(0, "params", name)
            ms.insert(0, "episode", i)
            multi.append(ms)
    return pd.concat(errors, ignore_index=True), pd.concat(multi, ignore_index=True)


def load_run(run_dir: str | Path) -> tuple[EnvConfig, ModelConfig, Policy, str]:
    """The environment, model config, greedy policy and id of a finished training run.

    The policy is loaded by :func:`replication.training.train.load_policy` (which needs torch; it
    is imported only here, on demand). The id is the run folder's name, which contains
    the hash of the run's config, so it keys :func:`run_validation`'s cache.

    Args:
        run_dir: a run folder holding ``config.json`` and ``policy.pt``.

    Returns:
        ``(env_cfg, model_cfg, policy, policy_id)``.
    """
    from replication.training.train import load_policy

    run_dir = Path(run_dir)
    cfg = from_dict(TrainConfig, json.loads((run_dir / "config.json").read_text()))
    return cfg.env, cfg.model, load_policy(run_dir), run_dir.resolve().name
