"""The macroscopic PDE-ODE model of Sec. 2: cell transmission, platoon ODE, Kalman filter.

Pure numpy (no SUMO, no torch). The physics is written once, as pure functions that are
vectorised over any leading batch axes (``...``); :class:`MacroModel` is a thin stateful
wrapper that holds the per-segment parameters V, R and covariances P, predicts batches of
transitions for Dyna-Q planning and updates its parameters from observed SUMO states.

Symbols follow the paper: ``rho`` density (vehicles per cell, not per lane), ``V`` maximal
speed (m/s), ``R`` maximal density (veh/cell), ``F`` interface flows, ``D``/``S`` demand
and supply, ``P`` Kalman covariance, ``K`` gain, ``phi = [V, V/R]`` Kalman state,
``h = [1, -rho]`` observation vector.

Units: with ``rho`` in veh/cell and ``V`` in m/s, a flow ``f = V rho (1 - rho/R)`` is in
veh*m/s per cell, and ``dt/dx * F`` is vehicles per step. A flow of ``q`` veh/s is
``q * dx`` in these units.

State layout (see :mod:`replication.core.reward`): ``s = [x_p, v_p, rho_1..rho_n, vbar_1..vbar_n]``
with ``x_p`` the platoon front in m from the start of the road and the cells running
from ``x0 = scenario.preheat_length`` to ``road_length``.

Why one module of about 700 lines: the model's equations (cell transmission, the platoon
ODE, the Kalman filter) share their symbols and state layout, and the paper states them as one
model; they are kept where the equation numbers can be read side by side.
"""

from __future__ import annotations

import copy as _copy
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replication.config import ConfigError, EnvConfig, ModelConfig
from replication.core.reward import cell_index, reward, split_state
from replication.core.state import StateLayout

__all__ = [
    "speed",
    "flow",
    "critical_density",
    "max_flow",
    "demand",
    "supply",
    "inflow_to_flow",
    "interface_flows",
    "density_update",
    "ctm_step",
    "platoon_step",
    "cell_speed",
    "predict_step",
    "kalman_update",
    "MacroModel",
    "FrozenModel",
    "PersistenceModel",
]

Array = NDArray[np.float64]

_DEFAULT_MODEL_CFG = ModelConfig()


# --------------------------------------------------------------------------------------
# Fundamental diagram (Sec. 2.1)
# --------------------------------------------------------------------------------------


def speed(rho: ArrayLike, V: ArrayLike, R: ArrayLike) -> Array:
    """Linear speed-density relation v(rho) = V (1 - rho/R), Eq. (2).

    Not clipped: negative for ``rho > R`` (callers clip where a speed is meant).

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speeds, m/s, broadcastable to ``rho``.
        R: maximal densities, veh/cell, broadcastable to ``rho``.

    Returns:
        Speeds in m/s, the broadcast shape.
    """
    rho = np.asarray(rho, dtype=np.float64)
    # Eq. (2): v(rho) = V (1 - rho / R)
    return np.asarray(V) * (1.0 - rho / np.asarray(R))


def flow(rho: ArrayLike, V: ArrayLike, R: ArrayLike) -> Array:
    """Flow function f(rho) = V rho (1 - rho/R) of Sec. 2.1, veh*m/s per cell.

    Densities are clipped to [0, R] first, so that ``f >= 0`` even when an observed count
    exceeds the current estimate of R (then the cell is jammed: f = 0).

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speeds, m/s, broadcastable to ``rho``.
        R: maximal densities, veh/cell, broadcastable to ``rho``.

    Returns:
        Flows, the broadcast shape.
    """
    R = np.asarray(R, dtype=np.float64)
    rho_c = np.clip(np.asarray(rho, dtype=np.float64), 0.0, R)
    # Sec. 2.1: f(rho) = V rho (1 - rho / R)
    return np.asarray(V) * rho_c * (1.0 - rho_c / R)


def critical_density(R: ArrayLike) -> Array:
    """Critical density rho_cr = R/2 of the linear diagram (Sec. 2.1), veh/cell."""
    # Sec. 2.1: rho_cr = 0.5 R
    return 0.5 * np.asarray(R, dtype=np.float64)


def max_flow(V: ArrayLike, R: ArrayLike) -> Array:
    """Maximal flow f_max = f(rho_cr) = V R / 4 (Sec. 2.1), veh*m/s per cell."""
    # Sec. 2.1: f_max = f(R/2) = V R / 4
    return np.asarray(V, dtype=np.float64) * np.asarray(R, dtype=np.float64) / 4.0


def demand(rho: ArrayLike, V: ArrayLike, R: ArrayLike) -> Array:
    """Demand D(rho): f(rho) below the critical density, f_max above (Sec. 2.1).

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speeds, m/s, broadcastable to ``rho``.
        R: maximal densities, veh/cell, broadcastable to ``rho``.

    Returns:
        Demands, the broadcast shape.
    """
    rho = np.asarray(rho, dtype=np.float64)
    # Sec. 2.1: D_i = f(rho_i) if rho_i < rho_cr else f_max
    return np.where(rho < critical_density(R), flow(rho, V, R), max_flow(V, R))


def supply(rho: ArrayLike, V: ArrayLike, R: ArrayLike) -> Array:
    """Supply S(rho): f_max below the critical density, f(rho) above (Sec. 2.1).

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speeds, m/s, broadcastable to ``rho``.
        R: maximal densities, veh/cell, broadcastable to ``rho``.

    Returns:
        Supplies, the broadcast shape.
    """
    rho = np.asarray(rho, dtype=np.float64)
    # Sec. 2.1: S_i = f_max if rho_i < rho_cr else f(rho_i)
    return np.where(rho < critical_density(R), max_flow(V, R), flow(rho, V, R))


def inflow_to_flow(inflow_veh_h: float, dx: float) -> float:
    """Convert a demand in veh/h into the model's flow units (veh*m/s per cell)."""
    # Sec. 2.1 units: q [veh/s] * dx [m] = flow in veh*m/s, comparable to f(rho)
    return float(inflow_veh_h) / 3600.0 * float(dx)


# --------------------------------------------------------------------------------------
# Cell transmission (Sec. 2.1, Eq. 4) and boundary conditions
# --------------------------------------------------------------------------------------


def interface_flows(rho: ArrayLike, V: ArrayLike, R: ArrayLike, upstream: str = "inflow",
                    inflow_flow: float = 0.0) -> Array:
    """Flows through the ``n + 1`` cell interfaces (Sec. 2.1), veh*m/s.

    ``F[..., 0]`` enters cell 1 from upstream, ``F[..., i]`` goes from cell i to cell i+1,
    ``F[..., n]`` leaves the last cell. Interior: F_i = min(D_{i-1}, S_i) with each cell's
    own V and R. Boundaries (the paper is silent; docs/assumptions.md, M4):

    - ``upstream="inflow"``: F_0 = min(inflow_flow, S_1), the scenario's demand;
    - ``upstream="zero_gradient"``: F_0 = min(D_1, S_1), a ghost cell equal to cell 1;
    - downstream ``free``: F_n = D_n, the last cell discharges its demand.

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speed of each cell, m/s, broadcastable to ``rho``.
        R: maximal density of each cell, veh/cell, broadcastable to ``rho``.
        upstream: ``inflow`` or ``zero_gradient``.
        inflow_flow: upstream demand for ``inflow``, veh*m/s (see :func:`inflow_to_flow`).

    Returns:
        Interface flows of shape (..., n + 1).
    """
    rho = np.asarray(rho, dtype=np.float64)
    V = np.broadcast_to(np.asarray(V, dtype=np.float64), rho.shape)
    R = np.broadcast_to(np.asarray(R, dtype=np.float64), rho.shape)
    D = demand(rho, V, R)
    S = supply(rho, V, R)
    if upstream == "inflow":
        # Sec. 2.1 with an upstream demand equal to the scenario inflow
        D_up = np.full(rho.shape[:-1] + (1,), float(inflow_flow))
    elif upstream == "zero_gradient":
        # ghost cell 0 equal to cell 1: D_0 = D_1
        D_up = D[..., :1]
    else:
        raise ValueError(f"upstream must be 'inflow' or 'zero_gradient'; got {upstream!r}")
    # Sec. 2.1: F_i = min(D_{i-1}, S_i) for the upstream boundary and interior interfaces
    F_in = np.minimum(np.concatenate([D_up, D[..., :-1]], axis=-1), S)
    # free downstream boundary: the last cell discharges its demand
    F_out_last = D[..., -1:]
    return np.concatenate([F_in, F_out_last], axis=-1)


def density_update(rho: ArrayLike, F: ArrayLike, dt: float, dx: float) -> Array:
    """Conservative density update, Eq. (4).

    Args:
        rho: densities at step k, veh/cell, shape (..., n).
        F: interface flows, shape (..., n + 1) (:func:`interface_flows`).
        dt: time step, s.
        dx: cell length, m.

    Returns:
        Densities at step k + 1, shape (..., n).
    """
    rho = np.asarray(rho, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    # Eq. (4): rho_i(k+1) = rho_i(k) - dt/dx (F_{i+1/2}(k) - F_{i-1/2}(k))
    return rho - dt / dx * (F[..., 1:] - F[..., :-1])


def ctm_step(rho: ArrayLike, V: ArrayLike, R: ArrayLike, dt: float, dx: float,
             upstream: str = "inflow", inflow_flow: float = 0.0) -> tuple[Array, Array]:
    """One cell-transmission step: interface flows then Eq. (4).

    Args:
        rho: densities, veh/cell, shape (..., n).
        V: maximal speed of each cell, broadcastable to ``rho``.
        R: maximal density of each cell, broadcastable to ``rho``.
        dt: time step, s.
        dx: cell length, m.
        upstream: upstream boundary (:func:`interface_flows`).
        inflow_flow: upstream demand for ``inflow``, veh*m/s.

    Returns:
        ``(rho_next (..., n), F (..., n + 1))``. ``dt/dx * (F[..., 0] - F[..., -1])`` is the
        change of the total number of vehicles.
    """
    F = interface_flows(rho, V, R, upstream, inflow_flow)
    return density_update(rho, F, dt, dx), F


# --------------------------------------------------------------------------------------
# Platoon ODE (Sec. 2.2) and cell speeds
# --------------------------------------------------------------------------------------


def platoon_step(x: ArrayLike, v: ArrayLike, a: ArrayLike, v_ahead: ArrayLike, dt: float,
                 v_max: float) -> tuple[Array, Array]:
    """Move the platoon's front one step (Sec. 2.2).

    The commanded speed is V_d = clip(v + a dt, 0, v_max); the platoon cannot go faster
    than the traffic just ahead of its front, v_d = min(V_d, v(rho ahead)) (Sec. 2.1); the
    position integrates the speed with the trapezoidal rule,
    x' = x + (v + v') / 2 * dt. When unconstrained this is x + v dt + a dt^2 / 2: the
    paper's Sec. 2.2 prints ``a * dt / 2``, a typo for ``a * dt^2 / 2`` (the same number
    at dt = 1 s).

    Args:
        x: platoon front positions, m, shape (...,).
        v: platoon speeds, m/s, shape (...,).
        a: commanded accelerations, m/s^2, shape (...,).
        v_ahead: speed v(rho) of the traffic ahead of the front, m/s, shape (...,)
            (negative values are treated as 0).
        dt: time step, s.
        v_max: speed limit, m/s.

    Returns:
        ``(x_next, v_next)``, each of shape (...,).
    """
    x = np.asarray(x, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    # Sec. 2.2: V_d = v_p + a_p dt, with V_d in [0, V]
    V_d = np.clip(v + np.asarray(a, dtype=np.float64) * dt, 0.0, v_max)
    # Sec. 2.1: v_d = min(V_d, v(rho(z_d+))), v_p = v_d
    v_next = np.minimum(V_d, np.maximum(np.asarray(v_ahead, dtype=np.float64), 0.0))
    # Sec. 2.2: x_p(k+1) = x_p + v_p dt + a dt^2 / 2 (trapezoid of v_p(k), v_p(k+1))
    x_next = x + 0.5 * (v + v_next) * dt
    return x_next, v_next


def cell_speed(rho: ArrayLike, V: ArrayLike, R: ArrayLike, v_max: float) -> Array:
    """Predicted cell speeds vbar_i = V_n (1 - rho_i / R_n), clipped to [0, v_max] (Sec. 2.2).

    Args:
        rho: (predicted) densities, veh/cell, shape (..., n).
        V: maximal speed of each cell's segment, broadcastable to ``rho``.
        R: maximal density of each cell's segment, broadcastable to ``rho``.
        v_max: speed limit, m/s.

    Returns:
        Speeds, m/s, shape (..., n).
    """
    # Sec. 2.2, step 3: vbar_i(k+1) = V_n (1 - rho_i(k+1) / R_n)
    return np.clip(speed(rho, V, R), 0.0, v_max)


def predict_step(s: ArrayLike, accel: ArrayLike, V: ArrayLike, R: ArrayLike, *, dt: float,
                 dx: float, x0: float, v_max: float, upstream: str = "inflow",
                 inflow_flow: float = 0.0, count_platoon: bool = False,
                 empty_speed: float | None = None) -> tuple[Array, NDArray[np.bool_]]:
    """One-step prediction of Sec. 2.2 for a batch of states.

    1. cell densities by the cell-transmission model (Eq. 4);
    2. the platoon's front by the ODE (:func:`platoon_step`), limited by v(rho) of the cell
       that contains its front at step k, evaluated at the predicted density rho(k+1);
    3. cell speeds from the predicted densities (:func:`cell_speed`).

    If ``count_platoon`` (the environment counts the platoon as one vehicle in the cell of
    its front), the platoon's count is taken out of that cell before the traffic step and
    put into the cell of its new front afterwards, so that the traffic model never moves
    the platoon as fluid; the platoon's own count does not limit its speed.

    Args:
        s: states, shape (..., 2 + 2n).
        accel: commanded accelerations, m/s^2, shape (...,).
        V: maximal speed of each cell (its segment's V), shape (n,) or (..., n).
        R: maximal density of each cell, shape (n,) or (..., n).
        dt: time step, s.
        dx: cell length, m.
        x0: position of the first cell's upstream boundary, m.
        v_max: speed limit, m/s.
        upstream: upstream boundary (:func:`interface_flows`).
        inflow_flow: upstream demand, veh*m/s.
        count_platoon: whether the densities include the platoon.
        empty_speed: speed reported for a cell whose predicted density is 0 (the
            environment's convention for an empty cell); ``None`` keeps V_n.

    Returns:
        ``(s_next (..., 2 + 2n), terminated (...,))`` with ``terminated`` true once the
        front reaches the end of the road, ``x0 + n dx``.
    """
    s = np.asarray(s, dtype=np.float64)
    x, v, rho, _ = split_state(s)
    n = rho.shape[-1]
    road_end = x0 + n * dx
    V = np.broadcast_to(np.asarray(V, dtype=np.float64), rho.shape)
    R = np.broadcast_to(np.asarray(R, dtype=np.float64), rho.shape)
    cells = np.arange(n)

    idx = np.clip(cell_index(x, x0, dx, n), 0, n - 1)
    if count_platoon:
        on_road = (x >= x0) & (x < road_end)
        here = (cells == idx[..., None]) & on_road[..., None]
        rho = rho - here * np.minimum(rho, 1.0)

    # Sec. 2.2, step 2 / Eq. (4): cell densities
    rho_next, _ = ctm_step(rho, V, R, dt, dx, upstream, inflow_flow)

    # Sec. 2.2, step 1 with v_d = min(V_d, v(rho ahead)) at the predicted density
    take = idx[..., None]
    v_ahead = speed(np.take_along_axis(rho_next, take, axis=-1)[..., 0],
                    np.take_along_axis(V, take, axis=-1)[..., 0],
                    np.take_along_axis(R, take, axis=-1)[..., 0])
    x_next, v_next = platoon_step(x, v, accel, v_ahead, dt, v_max)
    terminated = x_next >= road_end

    if count_platoon:
        idx_next = np.clip(cell_index(x_next, x0, dx, n), 0, n - 1)
        on_road = (x_next >= x0) & (x_next < road_end)
        rho_next = rho_next + ((cells == idx_next[..., None]) & on_road[..., None])

    # Sec. 2.2, step 3: vbar_i(k+1) = V_n (1 - rho_i(k+1) / R_n), clipped to [0, v_max]
    vbar_next = cell_speed(rho_next, V, R, v_max)
    if empty_speed is not None:
        vbar_next = np.where(rho_next <= 0.0, empty_speed, vbar_next)

    s_next = StateLayout(n).pack(x_next, v_next, rho_next, vbar_next)
    return s_next, terminated


# --------------------------------------------------------------------------------------
# Simplified Kalman filter (Sec. 2.2, Eq. 6)
# --------------------------------------------------------------------------------------


def kalman_update(phi: ArrayLike, P: ArrayLike, h: ArrayLike, y: ArrayLike,
                  r: ArrayLike = 1.0) -> tuple[Array, Array]:
    """One scalar-observation update of the simplified Kalman filter, Eq. (6), batched.

    F = I, G = 0, Q = 0 (the parameters are constants of the road), so::

        K = P h (r + h^T P h)^-1
        P = (I - K h^T) P
        phi = phi + K (y - h^T phi)

    With ``phi = [V, V/R]`` and ``h = [1, -rho]``, ``h^T phi = V (1 - rho/R)`` is the
    predicted speed of a cell of density ``rho`` and ``y`` its observed speed.

    Args:
        phi: Kalman states, shape (..., 2).
        P: covariances, shape (..., 2, 2).
        h: observation vectors, shape (..., 2).
        y: observations, shape (...,).
        r: measurement noise, scalar or shape (...,).

    Returns:
        ``(phi, P)`` after the update, shapes (..., 2) and (..., 2, 2).
    """
    phi = np.asarray(phi, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    Ph = np.einsum("...ij,...j->...i", P, h)
    # Eq. (6a): K = P h (r + h^T P h)^-1
    K = Ph / (np.asarray(r, dtype=np.float64) + np.einsum("...i,...i->...", h, Ph))[..., None]
    # Eq. (6b): P = (I - K h^T) P = P - K (h^T P)
    hP = np.einsum("...i,...ij->...j", h, P)
    P_new = P - K[..., :, None] * hP[..., None, :]
    # Eq. (6c): phi = phi + K (y - h^T phi)
    phi_new = phi + K * (y - np.einsum("...i,...i->...", h, phi))[..., None]
    return phi_new, P_new


# --------------------------------------------------------------------------------------
# Stateful wrapper
# --------------------------------------------------------------------------------------


class MacroModel:
    """The macroscopic model with per-segment parameters, for Dyna-Q planning (Sec. 2.2, 4.2).

    Attributes:
        V: maximal speed of each segment, m/s, shape (n_seg,).
        R: maximal density of each segment, veh/cell, shape (n_seg,).
        P: Kalman covariance of each segment, shape (n_seg, 2, 2).
        segment_of_cell: segment index of each cell, shape (n,).
        n_cells, n_segments: sizes.
    """

    def __init__(self, env_cfg: EnvConfig, model_cfg: ModelConfig = _DEFAULT_MODEL_CFG) -> None:
        """Build the model and set its parameters to their initial values (Sec. 4.2).

        Raises:
            ConfigError: the initial V0 violates the CFL condition 2 V0 dt <= dx.
        """
        model_cfg = ModelConfig() if model_cfg is None else model_cfg
        self.env_cfg = env_cfg
        self.cfg = model_cfg
        sc = env_cfg.scenario
        # Eq. (CFL), Sec. 2.1: 2 V dt <= dx
        if 2.0 * model_cfg.V0 * sc.dt > sc.dx + 1e-9:
            raise ConfigError(
                f"model V0 violates the CFL condition 2*V0*dt <= dx: 2*{model_cfg.V0:g}*"
                f"{sc.dt:g} = {2 * model_cfg.V0 * sc.dt:g} > dx = {sc.dx:g}; V0 must be in "
                f"(0, {sc.dx / (2 * sc.dt):g}] m/s")
        self.n_cells = sc.n_cells
        cps = model_cfg.cells_per_segment
        self.n_segments = -(-self.n_cells // cps)
        self.segment_of_cell = np.arange(self.n_cells) // cps
        lanes = np.asarray(sc.cell_lanes, dtype=np.float64)
        self._seg_lanes = np.array([lanes[self.segment_of_cell == g].mean()
                                    for g in range(self.n_segments)])
        # cells of each segment, padded with -1: shape (n_seg, cps)
        cell_of = np.arange(self.n_segments)[:, None] * cps + np.arange(cps)[None, :]
        self._seg_cells = np.where(cell_of < self.n_cells, cell_of, -1)
        # the CFL condition also caps every estimated V
        self.V_max_est = min(model_cfg.V_bounds[1], sc.dx / (2.0 * sc.dt))
        self._inflow_flow = inflow_to_flow(sc.inflow, sc.dx)
        self._empty_speed = sc.speed_limit if env_cfg.empty_cell_speed == "speed_limit" else 0.0
        self.reset_params()

    # -- parameters -----------------------------------------------------------------------
    def reset_params(self) -> None:
        """Set V = V0, R = R0_per_lane * lanes, P = P0 * I for every segment (Sec. 4.2)."""
        self.V = np.full(self.n_segments, float(self.cfg.V0))
        self.R = self.cfg.R0_per_lane * self._seg_lanes
        self.P = np.tile(self.cfg.P0 * np.eye(2), (self.n_segments, 1, 1))

    def params(self) -> dict[str, Array]:
        """Copies of the current ``V`` and ``R`` (shape (n_seg,) each)."""
        return {"V": self.V.copy(), "R": self.R.copy()}

    def state_dict(self) -> dict[str, Array]:
        """Copies of ``V``, ``R`` and ``P``, for checkpoints."""
        return {"V": self.V.copy(), "R": self.R.copy(), "P": self.P.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore parameters saved by :meth:`state_dict` (shapes are checked)."""
        shapes = {"V": (self.n_segments,), "R": (self.n_segments,),
                  "P": (self.n_segments, 2, 2)}
        for key, shape in shapes.items():
            value = np.array(state[key], dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{key} must have shape {shape}, got {value.shape}")
            setattr(self, key, value)

    def copy(self) -> MacroModel:
        """An independent copy (configs shared, arrays copied)."""
        new = _copy.copy(self)
        new.load_state_dict(self.state_dict())
        return new

    @property
    def V_cell(self) -> Array:
        """V of each cell's segment, shape (n,)."""
        return self.V[self.segment_of_cell]

    @property
    def R_cell(self) -> Array:
        """R of each cell's segment, shape (n,)."""
        return self.R[self.segment_of_cell]

    # -- prediction -----------------------------------------------------------------------
    def predict(self, s: ArrayLike, accel: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Predict the next states (Sec. 2.2) for commanded accelerations.

        Args:
            s: states of shape (B, 2 + 2n), or one state (2 + 2n,).
            accel: commanded accelerations in m/s^2, shape (B,) (or a scalar, broadcast).

        Returns:
            ``(s_next, terminated)``: shapes (B, 2 + 2n) and (B,) bool, or (2 + 2n,) and a
            scalar bool for a single state.
        """
        s = np.asarray(s, dtype=np.float64)
        single = s.ndim == 1
        s2 = s[None, :] if single else s
        if s2.ndim != 2 or s2.shape[1] != 2 + 2 * self.n_cells:
            raise ValueError(f"states must have shape (B, {2 + 2 * self.n_cells}), got {s.shape}")
        a = np.broadcast_to(np.asarray(accel, dtype=np.float64), s2.shape[:1])
        sc = self.env_cfg.scenario
        s_next, term = predict_step(
            s2, a, self.V_cell, self.R_cell, dt=sc.dt, dx=sc.dx, x0=sc.preheat_length,
            v_max=sc.speed_limit, upstream=self.cfg.upstream, inflow_flow=self._inflow_flow,
            count_platoon=self.env_cfg.count_platoon, empty_speed=self._empty_speed)
        if single:
            return s_next[0], term[0]
        return s_next, term

    def transition(self, s: ArrayLike, action: ArrayLike
                   ) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Predicted (reward, next state, terminated) of discrete actions: Dyna-Q planning.

        Args:
            s: states of shape (B, 2 + 2n), or one state (2 + 2n,).
            action: action indices 0 .. n_actions - 1, shape (B,) (or a scalar);
                the commanded acceleration is ``a_min + action``.

        Returns:
            ``(reward (B,), s_next (B, 2 + 2n), terminated (B,))`` (unbatched for one state);
            the reward is :func:`replication.core.reward.reward` with ``truncated=False``.
        """
        action = np.asarray(action)
        if not np.issubdtype(action.dtype, np.integer):
            if not np.all(action == np.round(action)):
                raise ValueError(f"actions must be integers, got {action!r}")
            action = action.astype(np.int64)
        if np.any(action < 0) or np.any(action >= self.env_cfg.n_actions):
            raise ValueError(f"actions must be in [0, {self.env_cfg.n_actions - 1}]")
        accel = (self.env_cfg.a_min + action).astype(np.float64)
        s_next, term = self.predict(s, accel)
        a_b = np.broadcast_to(accel, np.shape(term))
        r = reward(s, a_b, s_next, term, False, self.env_cfg)["reward"]
        return r, s_next, term

    # -- Kalman update ----------------------------------------------------------------------
    def update(self, s_obs: ArrayLike) -> None:
        """One Kalman update of every segment from an observed state (Sec. 2.2, Eq. 6).

        Each cell i of a segment is one scalar observation, ``h = [1, -rho_i]`` and
        ``y = vbar_i``, applied one after the other (cells in road order). With
        ``kalman_cells="nonempty"`` cells with ``rho_i == 0`` are skipped, since an empty
        cell's speed is a convention, not a measurement. Afterwards V and R are clipped to
        ``V_bounds`` (and the CFL cap dx / (2 dt)) and ``R_bounds``.

        Args:
            s_obs: one observed state, shape (2 + 2n,) (the true state after a real step).
        """
        _, _, rho, vbar = split_state(np.asarray(s_obs, dtype=np.float64))
        if rho.shape != (self.n_cells,):
            raise ValueError(f"observed state must have shape ({2 + 2 * self.n_cells},), "
                             f"got {np.shape(s_obs)}")
        # Sec. 2.2: phi = [V, V/R]
        phi = np.stack([self.V, self.V / self.R], axis=-1)
        P = self.P
        for j in range(self._seg_cells.shape[1]):
            cell = self._seg_cells[:, j]
            valid = cell >= 0
            rho_j = np.where(valid, rho[np.maximum(cell, 0)], 0.0)
            y_j = np.where(valid, vbar[np.maximum(cell, 0)], 0.0)
            if self.cfg.kalman_cells == "nonempty":
                valid = valid & (rho_j > 0)
            # Sec. 2.2: h = [1, -rho], y = observed cell speed
            h = np.stack([np.ones_like(rho_j), -rho_j], axis=-1)
            phi_u, P_u = kalman_update(phi, P, h, y_j, self.cfg.r)
            phi = np.where(valid[:, None], phi_u, phi)
            P = np.where(valid[:, None, None], P_u, P)
        V_lo, _ = self.cfg.V_bounds
        R_lo, R_hi = self.cfg.R_bounds
        V = np.clip(phi[:, 0], V_lo, self.V_max_est)
        # R = V / phi_2; a non-positive slope means no density limit was seen: R_hi
        with np.errstate(divide="ignore", invalid="ignore"):
            R = np.where(phi[:, 1] > 0, phi[:, 0] / phi[:, 1], R_hi)
        self.V = V
        self.R = np.clip(R, R_lo, R_hi)
        self.P = P


# --------------------------------------------------------------------------------------
# Planning models for the ablations (issue 13): AgentConfig.planning_model
# --------------------------------------------------------------------------------------


class FrozenModel:
    """A model whose parameters never change (``planning_model="untrained"``).

    Wraps a model (a :class:`MacroModel` at its initial V0, R0 and P0) and turns
    :meth:`update` into a no-op; prediction, state and every other attribute (``params``,
    ``V``, ``R``, ...) are the wrapped model's.
    """

    def __init__(self, model: Any) -> None:
        self.model = model

    def transition(self, s: ArrayLike, action: ArrayLike) -> Any:
        return self.model.transition(s, action)

    def update(self, s_obs: ArrayLike) -> None:
        """No Kalman update: the parameters stay at their initial values."""

    def state_dict(self) -> dict[str, Any]:
        return self.model.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state)

    def __getattr__(self, name: str) -> Any:
        if name == "model":  # not yet set (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.model, name)


class PersistenceModel:
    """"Nothing changes" (``planning_model="persistence"``): the naive predictor.

    The cells keep their densities and speeds, ``rho(k+1) = rho(k)``,
    ``vbar(k+1) = vbar(k)``; the platoon moves by its own kinematics with no traffic ahead,
    v' = clip(v + a dt, 0, speed limit) and x' = x + (v + v') / 2 dt, which is
    x + v dt + a dt^2 / 2 whenever the speed is not clipped (as :func:`platoon_step`, M1);
    terminal once x' reaches the road end. The reward is :func:`replication.core.reward.reward`
    with ``truncated=False``, as in :meth:`MacroModel.transition`. With
    ``EnvConfig.count_platoon`` the platoon's count stays in the cell it was in. It has no
    parameters: :meth:`update` does nothing and the state is empty.
    """

    def __init__(self, env_cfg: EnvConfig, model_cfg: ModelConfig | None = None) -> None:
        self.env_cfg = env_cfg
        self.n_cells = env_cfg.scenario.n_cells

    def predict(self, s: ArrayLike, accel: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Next states (cells unchanged, platoon moved) and terminal flags; the shapes of
        :meth:`MacroModel.predict`."""
        s = np.asarray(s, dtype=np.float64)
        lay = StateLayout(self.n_cells)
        if s.shape[-1] != lay.dim or s.ndim not in (1, 2):
            raise ValueError(f"states must have shape (B, {lay.dim}), got {s.shape}")
        sc = self.env_cfg.scenario
        x, v = s[..., lay.X_P], s[..., lay.V_P]
        a = np.broadcast_to(np.asarray(accel, dtype=np.float64), x.shape)
        x_next, v_next = platoon_step(x, v, a, np.full(x.shape, np.inf), sc.dt, sc.speed_limit)
        s_next = s.copy()
        s_next[..., lay.X_P] = x_next
        s_next[..., lay.V_P] = v_next
        return s_next, x_next >= sc.road_length

    def transition(self, s: ArrayLike, action: ArrayLike
                   ) -> tuple[Array, Array, NDArray[np.bool_]]:
        """(reward, next state, terminated) of discrete actions, as
        :meth:`MacroModel.transition`."""
        action = np.asarray(action)
        if np.any(action < 0) or np.any(action >= self.env_cfg.n_actions):
            raise ValueError(f"actions must be in [0, {self.env_cfg.n_actions - 1}]")
        accel = (self.env_cfg.a_min + action).astype(np.float64)
        s_next, term = self.predict(s, accel)
        a_b = np.broadcast_to(accel, np.shape(term))
        r = reward(s, a_b, s_next, term, False, self.env_cfg)["reward"]
        return r, s_next, term

    def update(self, s_obs: ArrayLike) -> None:
        """Nothing to fit."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Nothing to restore."""
