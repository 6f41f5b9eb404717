"""The reward of Sec. 3.1 and the fuel polynomial k(v), as pure batched numpy.

The environment (on SUMO's states) and the macroscopic model (on its predicted states)
both call :func:`reward`, so the two can never disagree.

State layout (``n`` cells, ``2 + 2n`` numbers, the paper's Sec. 3.1)::

    s = [x_p, v_p, rho_1 .. rho_n, vbar_1 .. vbar_n]

with ``x_p`` the platoon front's position in m from the start of the road, ``v_p`` its
speed in m/s, ``rho_i`` vehicles in cell ``i`` and ``vbar_i`` their mean speed in m/s.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replication.config import EnvConfig, RewardConfig
from replication.core.state import StateLayout

__all__ = ["FUEL_COEFFS", "fuel_rate", "step_fuel", "split_state", "cell_index", "reward",
           "reward_one", "road_term", "REWARD_KEYS"]

# Sec. 3.1 (after Ramadan et al. 2017): k(v) in L/s, highest power first (for np.polyval)
FUEL_COEFFS = np.array([5.7e-12, -3.6e-9, 7.6e-7, -6.1e-5, 1.9e-3, 1.6e-2, 0.99])

REWARD_KEYS = ("r_fc", "r_bonus", "r_ot", "r_acc")


def fuel_rate(v: ArrayLike) -> NDArray[np.float64]:
    """Fuel consumption rate k(v) of Sec. 3.1, L/s, elementwise.

    Args:
        v: speeds in m/s, any shape.

    Returns:
        k(v) with the shape of ``v``.
    """
    # Sec. 3.1: k(v) = 5.7e-12 v^6 - 3.6e-9 v^5 + 7.6e-7 v^4 - 6.1e-5 v^3 + 1.9e-3 v^2
    #                  + 1.6e-2 v + 0.99
    v = np.asarray(v, dtype=np.float64)
    k = np.full_like(v, FUEL_COEFFS[0])
    for c in FUEL_COEFFS[1:]:  # Horner's scheme (np.polyval is slow on small arrays)
        k = k * v + c
    return k


@functools.cache
def _layout(dim: int) -> StateLayout:
    """The layout of states of ``dim`` numbers (cached: the environment asks every step)."""
    return StateLayout((dim - 2) // 2)


def split_state(s: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Split states into (x_p, v_p, rho, vbar).

    Args:
        s: states of shape (..., 2 + 2n).

    Returns:
        x_p (...,), v_p (...,), rho (..., n), vbar (..., n).
    """
    return StateLayout.of(s).split(s)


def step_fuel(s_next: ArrayLike, mode: str, dt: float) -> NDArray[np.float64]:
    """Fuel of one step, in L, from the state at the end of the step.

    Args:
        s_next: states of shape (..., 2 + 2n).
        mode: ``network_mean`` (k of the vehicle-weighted mean speed of the cells; the
            speed limit's k where the road is empty), ``platoon`` (k of the platoon's
            speed) or ``vehicles`` (sum over cells of rho_i * k(vbar_i): every vehicle).
        dt: step length, s.

    Returns:
        Fuel per state, shape (...,).
    """
    _, v_p, rho, vbar = split_state(s_next)
    if mode == "platoon":
        return fuel_rate(v_p) * dt
    if mode == "vehicles":
        return (rho * fuel_rate(vbar)).sum(axis=-1) * dt
    if mode == "network_mean":
        n_veh = rho.sum(axis=-1)
        mean_v = np.where(n_veh > 0, (rho * vbar).sum(axis=-1) / np.maximum(n_veh, 1e-12),
                          vbar.max(axis=-1))
        return fuel_rate(mean_v) * dt
    raise ValueError(f"fuel_mode must be one of 'network_mean', 'platoon', 'vehicles'; "
                     f"got {mode!r}")


def cell_index(x: ArrayLike, start: float, dx: float, n_cells: int) -> NDArray[np.int64]:
    """Index of the cell that contains position ``x`` (-1 before the cells, n after).

    Args:
        x: positions in m, any shape.
        start: position of the first cell's upstream boundary, m.
        dx: cell length, m.
        n_cells: number of cells.
    """
    idx = np.floor((np.asarray(x, dtype=np.float64) - start) / dx).astype(np.int64)
    return np.clip(idx, -1, n_cells)


def reward(s: ArrayLike, a: ArrayLike, s_next: ArrayLike, terminated: ArrayLike,
           truncated: ArrayLike, cfg: EnvConfig) -> dict[str, NDArray[np.float64]]:
    """Reward components of Sec. 3.1 for a batch of transitions.

    r = r_fc + r_bonus + r_ot + r_acc (+ r_road), with (constants in :class:`RewardConfig`)

    - r_fc = -fuel_weight * fuel of the step (:func:`step_fuel`);
    - r_bonus = bonus_cell * (cell boundaries crossed by the platoon's front)
      + bonus_end * terminated;
    - r_ot = -(timeout_base + timeout_per_m * (road_length - x_p')) if truncated, else 0;
    - r_acc = -acc_weight * a^2 (a: commanded acceleration, m/s^2);
    - r_road = -road_weight * dt * sum(rho') (the road's vehicle-seconds on the controlled
      road), added to the total only when ``road_weight`` > 0 (not the paper's; issue 21).

    Args:
        s: states before the step, shape (B, 2 + 2n) or (2 + 2n,).
        a: commanded accelerations in m/s^2 (not action indices), shape (B,) or ().
        s_next: states after the step, shape of ``s``.
        terminated: the platoon reached the end of the road, shape (B,) or ().
        truncated: the time limit was reached, shape (B,) or ().
        cfg: the environment config (reward constants and geometry).

    Returns:
        ``{"r_fc", "r_bonus", "r_ot", "r_acc", "reward", "fuel"}``, each of shape (B,) or ().
    """
    rc: RewardConfig = cfg.reward
    sc = cfg.scenario
    x, _, _, _ = split_state(s)
    x_next, _, _, _ = split_state(s_next)
    a = np.asarray(a, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)

    fuel = step_fuel(s_next, rc.fuel_mode, sc.dt)
    r_fc = -rc.fuel_weight * fuel
    # a cell is entered when the front crosses its upstream boundary; reaching the end counts
    # through bonus_end instead of as an entered cell
    c0 = cell_index(x, sc.preheat_length, sc.dx, sc.n_cells)
    c1 = np.minimum(cell_index(x_next, sc.preheat_length, sc.dx, sc.n_cells), sc.n_cells - 1)
    crossed = np.maximum(c1 - np.maximum(c0, 0), 0)
    r_bonus = rc.bonus_cell * crossed + rc.bonus_end * terminated
    remaining = np.maximum(sc.road_length - x_next, 0.0)
    r_ot = np.where(truncated & ~terminated,
                    -(rc.timeout_base + rc.timeout_per_m * remaining), 0.0)
    r_acc = -rc.acc_weight * a**2
    total = r_fc + r_bonus + r_ot + r_acc
    if rc.road_weight:
        _, _, rho_next, _ = split_state(s_next)
        total = total + road_term(rho_next, rc.road_weight, sc.dt)
    return {"r_fc": r_fc, "r_bonus": np.asarray(r_bonus, dtype=np.float64), "r_ot": r_ot,
            "r_acc": r_acc, "reward": total, "fuel": fuel}


def road_term(rho_next: ArrayLike, road_weight: float, dt: float) -> NDArray[np.float64]:
    """r_road = -road_weight * dt * sum over cells of rho' (issue 21's reward of the road).

    Args:
        rho_next: vehicles per cell after the step, shape (B, n) or (n,).
        road_weight: reward per vehicle-second on the controlled road.
        dt: step length, s.

    Returns:
        Shape (B,) or ().
    """
    return -road_weight * dt * np.asarray(rho_next, dtype=np.float64).sum(axis=-1)


_COEFFS = tuple(float(c) for c in FUEL_COEFFS)


def reward_one(s: NDArray, a: float, s_next: NDArray, terminated: bool, truncated: bool,
               cfg: EnvConfig) -> dict[str, float]:
    """:func:`reward` of one transition, as Python floats: the environment's per-step path.

    The same numbers bit for bit (the same float64 operations in the same order: scalars
    as Python floats, the cell sums still numpy reductions over float64 arrays), without
    the batch machinery's array conversions, which cost more than the arithmetic for a
    single state (``tests/test_reward.py`` compares the two).
    """
    rc = cfg.reward
    sc = cfg.scenario
    lay = _layout(s_next.shape[-1])
    x, x_next, v_p = float(s[lay.X_P]), float(s_next[lay.X_P]), float(s_next[lay.V_P])
    if not (math.isfinite(x) and math.isfinite(x_next)):  # math.floor needs finite numbers
        return {k: float(v) for k, v in reward(s, a, s_next, terminated, truncated,
                                                cfg).items()}
    mode = rc.fuel_mode
    if mode == "platoon":
        v = v_p
    elif mode == "network_mean":
        sn = s_next.astype(np.float64)
        rho, vbar = sn[lay.rho], sn[lay.vbar]
        n_veh = float(rho.sum())
        v = float((rho * vbar).sum()) / max(n_veh, 1e-12) if n_veh > 0 else float(vbar.max())
    else:
        v = None
    if v is None:
        fuel = float(step_fuel(s_next, mode, sc.dt))
    else:
        k = _COEFFS[0]
        for c in _COEFFS[1:]:  # Horner, as fuel_rate
            k = k * v + c
        fuel = k * sc.dt
    r_fc = -rc.fuel_weight * fuel
    start, dx, n_cells = sc.preheat_length, sc.dx, sc.n_cells
    c0 = min(max(math.floor((x - start) / dx), -1), n_cells)
    c1 = min(min(max(math.floor((x_next - start) / dx), -1), n_cells), n_cells - 1)
    crossed = max(c1 - max(c0, 0), 0)
    r_bonus = float(rc.bonus_cell * crossed + rc.bonus_end * bool(terminated))
    remaining = max(sc.road_length - x_next, 0.0)
    r_ot = (-(rc.timeout_base + rc.timeout_per_m * remaining)
            if truncated and not terminated else 0.0)
    a = float(a)
    r_acc = -rc.acc_weight * (a * a)  # numpy's a**2 is a*a
    total = r_fc + r_bonus + r_ot + r_acc
    if rc.road_weight:
        total = total + float(road_term(s_next[lay.rho], rc.road_weight, sc.dt))
    return {"r_fc": r_fc, "r_bonus": r_bonus, "r_ot": r_ot, "r_acc": r_acc, "reward": total,
            "fuel": fuel}
