"""An upper bound on what any controller of the one platoon can save of the road's time.

The road's total time spent over a window of ``T`` steps from the reset (every human-driven
vehicle on the road or waiting to be inserted; :func:`replication.studies.evaluation.road_totals`)
is ``TTS = dt * sum_t N(t)`` with ``N(t) = N(0) + L(t) - D(t)``: ``L(t)`` vehicles loaded by
the demand since the reset (the same for every controller: the demand's departures are fixed)
and ``D(t)`` vehicles that have left the end of the road. So for any controller ``c`` against
Krauss on the same warm-up state (the identity the report's rows already test)::

    TTS_krauss - TTS_c = dt * sum_t (D_c(t) - D_krauss(t))

and a controller saves time only by letting vehicles leave sooner. No controller can make
them leave faster than two limits allow:

* **the exit's envelope** ``E(k)``: no more than ``E(k)`` vehicles leave in any ``k``
  consecutive steps. :func:`envelope` measures it as the most ever seen to leave in ``k``
  steps over a set of recorded windows (every controller of the evaluation on every held-out
  state: Krauss, the trained policies, full speed, standing, no platoon);
  :func:`headway_envelope` is the looser one of Krauss's minimum time headway alone
  (``tau + (length + minGap) / v_max`` per lane, SUMO's road-capacity formula).
* **presence**: a vehicle leaves only once it is there: by step ``t`` at most the vehicles on
  the road at the reset, plus those waiting or loaded since that can have crossed the whole
  road at the speed limit (``road_length / speed_limit`` seconds after their insertion, at
  the earliest one step after the reset).

The largest departure curve both allow is their min-plus closure (:func:`departure_bound`):
``D_ub(t) = min(P(t), min_{s < t} D_ub(s) + E(t - s))``, and every controller's ``D_c <=
D_ub`` step by step, so ``TTS_c >= TTS_krauss - dt * sum_t (D_ub(t) - D_krauss(t))``
(:func:`tts_lower_bound`). The bound with the measured envelope holds as far as no
controller makes the exit pass more vehicles in ``k`` steps than the most seen in the
recorded windows (the test replays searched plans against it and the committed trials are
all checked); the headway bound needs only Krauss's headway rule. docs/assumptions.md, "Issue
35: the limit from both sides", states both.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["departures", "loaded", "envelope", "headway_envelope", "departure_bound",
           "presence_cap", "tts_lower_bound"]


def departures(arrived: np.ndarray) -> np.ndarray:
    """Cumulative departures ``D(t)`` from a recording's per-step ``arrived_hdv``.

    Args:
        arrived: vehicles that left the road in each step, rows 0..T (row 0, the warm-up's
            last step, is not counted); shape (T + 1,).

    Returns:
        ``D`` of shape (T + 1,), ``D[0] = 0``.
    """
    a = np.asarray(arrived, dtype=float).copy()
    a[0] = 0.0
    return np.cumsum(a)


def loaded(n_road: np.ndarray, n_pending: np.ndarray, arrived: np.ndarray) -> np.ndarray:
    """Vehicles loaded by the demand since the reset, ``L(t) = N(t) - N(0) + D(t)``.

    Args:
        n_road: human-driven vehicles on the road per step, shape (T + 1,).
        n_pending: vehicles waiting to be inserted per step, shape (T + 1,).
        arrived: per-step departures, shape (T + 1,).

    Returns:
        ``L`` of shape (T + 1,), ``L[0] = 0``; the same for every controller on one state.
    """
    n = np.asarray(n_road, dtype=float) + np.asarray(n_pending, dtype=float)
    return n - n[0] + departures(arrived)


def envelope(curves: Iterable[np.ndarray], horizon: int) -> np.ndarray:
    """The most vehicles seen to leave in ``k`` consecutive steps, ``k = 0..horizon``.

    Args:
        curves: cumulative departure curves (:func:`departures`), each of shape (T_i + 1,);
            lags longer than a curve are measured on the curves long enough for them.
        horizon: the longest lag, steps.

    Returns:
        ``E`` of shape (horizon + 1,), non-decreasing, ``E[0] = 0``; a lag no curve covers
        gets ``E[k - 1]`` plus the largest one-step count (the envelope extended at its
        peak rate, which only loosens the bound).
    """
    E = np.zeros(horizon + 1)
    seen = np.zeros(horizon + 1, dtype=bool)
    seen[0] = True
    for D in curves:
        D = np.asarray(D, dtype=float)
        for k in range(1, min(horizon, len(D) - 1) + 1):
            E[k] = max(E[k], float((D[k:] - D[:-k]).max()))
            seen[k] = True
    step = E[1]
    for k in range(1, horizon + 1):
        if not seen[k]:
            E[k] = E[k - 1] + step
    return np.maximum.accumulate(E)


def headway_envelope(horizon: int, lanes: int, tau: float, length: float, min_gap: float,
                     v_max: float, dt: float) -> np.ndarray:
    """The envelope of Krauss's minimum time headway alone: per lane at most one vehicle
    every ``tau + (length + min_gap) / v_max`` seconds past the exit, plus one already at the
    line (SUMO "Road Capacity": ``3600 / grossTimeHeadway`` veh/h per lane).

    Returns:
        ``E`` of shape (horizon + 1,), ``E[0] = 0``.
    """
    h = tau + (length + min_gap) / v_max
    k = np.arange(horizon + 1)
    E = lanes * (np.floor(k * dt / h) + 1.0)
    E[0] = 0.0
    return E


def departure_bound(presence: np.ndarray, E: np.ndarray) -> np.ndarray:
    """The largest departure curve that presence and the envelope allow (min-plus closure).

    Args:
        presence: ``P(t)``, the most vehicles that can have left by step ``t``, shape
            (T + 1,), ``P[0] = 0``.
        E: the envelope, shape (>= T + 1,).

    Returns:
        ``D_ub`` of shape (T + 1,): ``D_ub[0] = 0`` and ``D_ub[t] = min(P[t], min_{s < t}
        D_ub[s] + E[t - s])``.
    """
    P = np.asarray(presence, dtype=float)
    T = len(P) - 1
    if len(E) < T + 1:
        raise ValueError(f"the envelope covers {len(E) - 1} steps, the window {T}")
    D = np.zeros(T + 1)
    for t in range(1, T + 1):
        D[t] = min(P[t], float((D[:t] + E[t:0:-1]).min()))
    return D


def presence_cap(n_road0: float, n_pending0: float, L: np.ndarray, travel_steps: int
                 ) -> np.ndarray:
    """``P(t)``: the vehicles on the road at the reset, plus those waiting or loaded since
    that can have crossed the road by ``t`` (inserted at the earliest one step after the
    reset, or at loading, and ``travel_steps`` steps on the road).

    Args:
        n_road0: vehicles on the road at the reset.
        n_pending0: vehicles waiting to be inserted at the reset.
        L: loaded since the reset (:func:`loaded`), shape (T + 1,).
        travel_steps: the fewest steps a vehicle needs from insertion to leaving.

    Returns:
        ``P`` of shape (T + 1,), ``P[0] = 0``.
    """
    T = len(L) - 1
    t = np.arange(T + 1)
    later = np.where(t - travel_steps >= 1,
                     n_pending0 + L[np.clip(t - travel_steps, 0, T)], 0.0)
    P = n_road0 + later
    P[0] = 0.0
    return P


def tts_lower_bound(n_road: np.ndarray, n_pending: np.ndarray, arrived: np.ndarray,
                    E: np.ndarray, travel_steps: int, dt: float,
                    windows: Iterable[int]) -> dict[int, dict[str, float]]:
    """The least total time spent any controller can reach, from Krauss's recording.

    Args:
        n_road, n_pending, arrived: the reference's recording (rows 0..T, :data:`NETWORK_KEYS`
            ``n_hdv``, ``n_pending``, ``arrived_hdv``), shape (T + 1,).
        E: the exit's envelope, shape (>= T + 1,).
        travel_steps: the fewest steps from insertion to leaving the road.
        dt: step, s.
        windows: window lengths in steps (each <= T).

    Returns:
        Per window: ``tts_vehh`` (the reference's, veh h), ``tts_bound_vehh`` (the least
        any controller can reach), ``gain_bound_pct`` (``100 * (1 - bound / tts)``) and
        ``violations``: steps at which the reference itself left more than the bound allows
        (0 for a valid envelope; the measured one contains the reference's own curve).
    """
    D = departures(arrived)
    L = loaded(n_road, n_pending, arrived)
    P = presence_cap(float(n_road[0]), float(n_pending[0]), L, travel_steps)
    D_ub = departure_bound(P, E)
    N = np.asarray(n_road, dtype=float) + np.asarray(n_pending, dtype=float)
    hours = dt / 3600.0
    out = {}
    for w in windows:
        tts = float(N[1:w + 1].sum()) * hours
        gain = float((D_ub - D)[1:w + 1].sum()) * hours
        out[int(w)] = {"tts_vehh": tts, "tts_bound_vehh": tts - gain,
                       "gain_bound_pct": 100.0 * gain / tts,
                       "violations": int((D[1:w + 1] > D_ub[1:w + 1]).sum())}
    return out
