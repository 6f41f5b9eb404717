"""The one module that imports libsumo: a thin wrapper over one SUMO simulation.

libsumo runs one simulation per process (a second ``start`` would silently replace the
first), so a :class:`Simulation` owns the process's libsumo, and starting one while another
is open raises :class:`replication.sim.simslot.SimulationInUseError`; parallel runs use processes.

SUMO errors surface as :class:`SumoError` carrying SUMO's own message; after one the
simulation is closed and can be started again.
"""

from __future__ import annotations

import bisect
import functools
import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replication.config import ScenarioConfig
from replication.sim.caches import sumo_error_text, sumo_messages
from replication.sim.scenario import (
    EMISSION_CLASS,
    HDV_TYPE,
    PLATOON_ID,
    ScenarioFiles,
    sumo_binary,
)
from replication.sim.simslot import check_free

__all__ = ["Simulation", "SumoError", "Snapshot", "Cells", "NetworkMeasures", "TripMeasures",
           "SPEED_MODE_SAFE", "idle_fuel_rate_ml_s", "bare_step_seconds"]

SPEED_MODE_SAFE = 31
"""SUMO speed mode with every safety check on (safe speed, max accel/decel, right of way)."""

_ACTIVE: list[Simulation] = []


class SumoError(RuntimeError):
    """An error raised by SUMO, with SUMO's message."""


@dataclass
class Snapshot:
    """All vehicles on the road at one time.

    Attributes:
        time: simulation time, s.
        pos: road positions of the human-driven vehicles' fronts, m, shape (n,).
        speed: their speeds, m/s, shape (n,).
        platoon_pos: road position of the platoon's front, m (nan before it departs,
            ``road_length`` after it arrives).
        platoon_speed: its speed, m/s (nan before departure).
        platoon_state: ``pending``, ``running`` or ``arrived``.
    """

    time: float
    pos: NDArray[np.float64]
    speed: NDArray[np.float64]
    platoon_pos: float
    platoon_speed: float
    platoon_state: str


@dataclass
class Cells:
    """The state's cells now, read and binned in one pass (:meth:`Simulation.cells`).

    Attributes:
        rho: human-driven vehicles whose front is in each cell (plus the platoon if counted),
            shape (n_cells,), float64.
        vbar: their mean speed per cell, m/s (``empty_speed`` where a cell is empty).
        platoon_pos: as :attr:`Snapshot.platoon_pos`.
        platoon_speed: as :attr:`Snapshot.platoon_speed`.
        platoon_state: as :attr:`Snapshot.platoon_state`.
    """

    rho: NDArray[np.float64]
    vbar: NDArray[np.float64]
    platoon_pos: float
    platoon_speed: float
    platoon_state: str


@dataclass
class NetworkMeasures:
    """What the whole road experienced in the last step (issue 10's network evaluation).

    Attributes:
        n_hdv: human-driven vehicles on the road (every edge, the preheating section too).
        n_pending: vehicles of the demand waiting to be inserted (SUMO's insertion queue).
        fuel_hdv: fuel of all human-driven vehicles in the step, ml (SUMO's emission model,
            ``HDV_EMISSION_CLASS``).
        fuel_platoon: fuel of the platoon in the step, ml (0 when it is not on the road).
        arrived_hdv: human-driven vehicles that left the end of the road in the step.
        n_hdv_drop: human-driven vehicles past the lane drop (on the two-lane edge).
    """

    n_hdv: int
    n_pending: int
    fuel_hdv: float
    fuel_platoon: float
    arrived_hdv: int
    n_hdv_drop: int


@dataclass
class TripMeasures:
    """The fixed trip set in the last step (issue 21): the human-driven vehicles loaded while
    :meth:`Simulation.begin_trips` collects (their desired departure in the window), followed
    until they leave the road.

    Attributes:
        loaded: trip-set vehicles loaded in the step (their desired departure).
        n_pending: trip-set vehicles waiting to be inserted (SUMO's insertion backlog).
        n_road: trip-set vehicles on the road.
        fuel: their fuel in the step, ml (SUMO's emission model, on the road only).
        arrived: trip-set vehicles that left the end of the road in the step.
    """

    loaded: int
    n_pending: int
    n_road: int
    fuel: float
    arrived: int


_LIBSUMO: list[Any] = []


def _libsumo():  # imported lazily so that nothing loads SUMO at import time
    if not _LIBSUMO:  # once: an import statement per call costs more than the getters
        import libsumo

        _LIBSUMO.append(libsumo)
    return _LIBSUMO[0]


def simulation_mark() -> tuple[float, int, int] | None:
    """This process's simulation as a guest's call must leave it: (time, vehicles on the
    road, vehicles still expected); None when no simulation runs (closed, or never
    started). A call that steps, closes, loads or restores the simulation changes it
    (:func:`replication.studies.evaluation.checked_policy` compares it around every call
    of a user's policy)."""
    ls = _libsumo()
    try:
        return (float(_raw(ls, "simulation_getTime", "simulation", "getTime")()),
                int(ls.vehicle.getIDCount()), int(ls.simulation.getMinExpectedNumber()))
    except Exception:  # noqa: BLE001 - libsumo's "not connected" / "no network" errors
        return None


def _raw(ls, raw: str, domain: str, name: str):
    """libsumo's compiled function ``raw`` (no Python wrapper), else ``ls.<domain>.<name>``."""
    return getattr(getattr(ls, "_libsumo", None), raw, None) or getattr(getattr(ls, domain), name)


_GETTERS = {"edge_fuel": ("edge_getFuelConsumption", "edge", "getFuelConsumption"),
            "count": ("vehicle_getIDCount", "vehicle", "getIDCount"),
            "veh_fuel": ("vehicle_getFuelConsumption", "vehicle", "getFuelConsumption"),
            "arrived": ("simulation_getArrivedIDList", "simulation", "getArrivedIDList"),
            "edge_n": ("edge_getLastStepVehicleNumber", "edge", "getLastStepVehicleNumber"),
            "road": ("vehicle_getRoadID", "vehicle", "getRoadID"),
            "pending": ("simulation_getPendingVehicles", "simulation", "getPendingVehicles"),
            "loaded": ("simulation_getLoadedIDList", "simulation", "getLoadedIDList"),
            "departed": ("simulation_getDepartedIDList", "simulation", "getDepartedIDList")}
"""The getters of :meth:`Simulation.network_measures`: (compiled name, domain, name)."""

_READERS = {"edge_ids": ("edge_getLastStepVehicleIDs", "edge", "getLastStepVehicleIDs"),
            "pos": ("vehicle_getLanePosition", "vehicle", "getLanePosition"),
            "speed": ("vehicle_getSpeed", "vehicle", "getSpeed"),
            "time": ("simulation_getTime", "simulation", "getTime")}
"""The getters of :meth:`Simulation.snapshot` and :meth:`Simulation.cells`."""


class Simulation:
    """One SUMO simulation of a generated scenario, driven through libsumo.

    Args:
        files: the scenario files from :func:`replication.sim.scenario.build_scenario`.
        cfg: the scenario config (geometry for road positions).
        extra_args: further SUMO options for every start, e.g. ``("--summary-output",
            path)`` (outputs only: an option that changes the dynamics changes every result).
    """

    def __init__(self, files: ScenarioFiles, cfg: ScenarioConfig,
                 extra_args: tuple[str, ...] = ()) -> None:
        self.files = files
        self.cfg = cfg
        self.extra_args = tuple(str(a) for a in extra_args)
        self._edge_pos_cache: dict[str, list[tuple[str, float]]] = {}
        self.running = False
        self.platoon_arrived = False
        self.platoon_departed = False
        self._speed_mode_set = False
        self._arrived: tuple[str, ...] | None = None
        self._getters: dict | None = None
        self._trips: dict[str, Any] | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def start(self, seed: int | None = None, state: Path | None = None) -> None:
        """Start SUMO, optionally with a seed or from a saved state.

        If this process already runs a simulation it is replaced through ``libsumo.load``
        (no new process start). Starting from a state uses SUMO's ``--load-state`` at load
        time, which restores the random number generators exactly; ``simulation.loadState``
        on a running simulation does not (measured with SUMO 1.28: the Krauss dawdling
        then differs between two loads of the same state).
        """
        ls = _libsumo()
        args = ["-c", str(self.files.sumocfg), "--no-step-log", "true", "--no-warnings", "true",
                "--save-state.rng", "true"]
        # fuel in ml (SUMO's own conversion of its HBEFA4 mass rates), for network_measures
        args += ["--emissions.volumetric-fuel", "true"]
        if seed is not None:
            args += ["--seed", str(int(seed))]
        if state is not None:
            args += ["--load-state", str(state)]
        args += list(self.extra_args)
        check_free(self, _ACTIVE)  # one open owner per process (replication.sim.simslot)
        reuse = bool(_ACTIVE) and _ACTIVE[-1].running
        for other in list(_ACTIVE):
            if other is not self:
                other.running = False
                _ACTIVE.remove(other)
        failure: Exception | None = None
        with sumo_messages() as said:  # libsumo's exception only says "Process Error"
            try:
                if reuse:
                    ls.load(args)
                else:
                    ls.start([sumo_binary("sumo"), *args])
            except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
                failure = exc
        if failure is not None:
            self.running = True
            self.close()
            raise SumoError(f"SUMO failed to start {self.files.sumocfg}"
                            f"{' from ' + str(state) if state is not None else ''}: "
                            f"{sumo_error_text(said['text']) or 'SUMO gave no message'} "
                            f"(libsumo: {failure})") from failure
        self.running = True
        self.platoon_arrived = False
        self._speed_mode_set = False
        self._arrived = None
        self._trips = None
        ids = set(ls.vehicle.getIDList()) if state is not None else set()
        self.platoon_departed = PLATOON_ID in ids
        if self not in _ACTIVE:
            _ACTIVE.append(self)

    def close(self) -> None:
        """Close the simulation (idempotent)."""
        if self.running:
            try:
                _libsumo().close()
            except Exception:  # noqa: BLE001 - closing a broken simulation
                pass
            self.running = False
        if self in _ACTIVE:
            _ACTIVE.remove(self)

    def save_state(self, path: Path) -> None:
        """Save the full simulation state (with the random number generators) to ``path``."""
        self._call(_libsumo().simulation.saveState, str(path))

    def load_state(self, path: Path) -> None:
        """Restart the simulation from a state saved by :meth:`save_state` (deterministic)."""
        self.start(state=path)

    def _call(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc

    # -- stepping -------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one step of ``dt``."""
        self._call(_libsumo().simulationStep)  # with libsumo's step listeners, if any
        self._arrived = None
        if self.platoon_arrived:
            return
        g = self._getter_fns()
        if not self.platoon_departed:
            departed = g["departed"]()
            if departed and PLATOON_ID in departed:
                self.platoon_departed = True
        if self.platoon_departed:
            self._arrived = g["arrived"]()
            if PLATOON_ID in self._arrived:
                self.platoon_arrived = True

    def time(self) -> float:
        """Current simulation time, s."""
        return float(self._getter_fns()["time"]())

    # -- platoon --------------------------------------------------------------------------
    def set_platoon_speed(self, v: float) -> None:
        """Command the platoon's speed for the next step, with SUMO's safety checks on.

        SUMO may drive slower than commanded (safe gap, deceleration limits).
        """
        ls = _libsumo()
        if not self._speed_mode_set:
            self._call(ls.vehicle.setSpeedMode, PLATOON_ID, SPEED_MODE_SAFE)
            self._speed_mode_set = True
        self._call(ls.vehicle.setSpeed, PLATOON_ID, float(v))

    # -- observation ----------------------------------------------------------------------
    def _edge_offsets(self, include_preheat: bool) -> list[tuple[str, float]]:
        """(edge id, road position of its start) in driving order, internal edges included."""
        key = ("with_pre" if include_preheat else "no_pre")
        cached = self._edge_pos_cache.get(key)
        if cached is None:
            c = self.cfg
            cached = [(":n_main_0", c.preheat_length), ("e_main", c.preheat_length),
                      (":n_drop_0", c.bottleneck_position), ("e_drop", c.bottleneck_position)]
            if include_preheat:
                cached = [("e_pre", 0.0), *cached]
            self._edge_pos_cache[key] = cached
        return cached

    def snapshot(self, include_preheat: bool = True) -> Snapshot:
        """Positions and speeds of the vehicles now.

        The human-driven vehicles come edge by edge in driving order, each edge's in SUMO's
        order (``edge.getLastStepVehicleIDs``), their values from libsumo's compiled getters
        (``getLanePosition``, ``getSpeed``; subscriptions return the same doubles but cost
        more, docs/benchmarks.md, issue 34).

        Args:
            include_preheat: also list the human-driven vehicles on the preheating section
                (the state's cells start after it, so the environment skips them).
        """
        g = self._getter_fns()
        get_ids, get_pos, get_speed = g["edge_ids"], g["pos"], g["speed"]
        pos: list[float] = []
        speed: list[float] = []
        p_pos = p_speed = math.nan
        try:
            for edge, off in self._edge_offsets(include_preheat):
                ids = get_ids(edge)
                if not ids:
                    continue
                if PLATOON_ID in ids:
                    p_pos, p_speed = off + get_pos(PLATOON_ID), get_speed(PLATOON_ID)
                    ids = [vid for vid in ids if vid != PLATOON_ID]
                # one comprehension per edge instead of two appends per vehicle
                pos += [off + get_pos(vid) for vid in ids]
                speed += [get_speed(vid) for vid in ids]
            if math.isnan(p_pos) and self.platoon_departed and not self.platoon_arrived:
                p_pos, p_speed = self._platoon_off_cells(g)
            now = g["time"]()
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        if self.platoon_arrived:
            state = "arrived"
            p_pos = self.cfg.road_length
        elif math.isnan(p_pos):
            state = "pending"
        else:
            state = "running"
        return Snapshot(float(now), np.array(pos), np.array(speed), float(p_pos),
                        float(p_speed), state)

    def _platoon_off_cells(self, g: dict[str, Any]) -> tuple[float, float]:
        """Road position and speed of the platoon when it is on none of the listed edges
        (on the preheating section, which the cells skip)."""
        edge = g["road"](PLATOON_ID)
        off = dict(self._edge_offsets(True)).get(edge, 0.0)
        return off + g["pos"](PLATOON_ID), g["speed"](PLATOON_ID)

    def cells(self, start: float, dx: float, n_cells: int, empty_speed: float,
              count_platoon: bool = False) -> Cells:
        """The state's cells now: :meth:`snapshot` (without the preheating section) binned by
        :func:`replication.core.cells.bin_cells`, in one pass and the same numbers to the bit.

        Each vehicle's cell is ``floor((position - start) / dx)`` and each cell's speed sum
        adds its vehicles' speeds in the snapshot's order (bin_cells' ``np.bincount``
        adds in array order), the platoon last when counted, so the float64 values are
        those of ``bin_cells(snapshot.pos, snapshot.speed, ...)`` (``tests/test_sumo_sim.py``);
        the speed of a vehicle outside the cells is not read.

        Args:
            start: upstream boundary of the first cell, m.
            dx: cell length, m.
            n_cells: number of cells.
            empty_speed: speed reported for an empty cell, m/s.
            count_platoon: the platoon, while running, counts in its cell.
        """
        g = self._getter_fns()
        get_ids, get_pos, get_speed = g["edge_ids"], g["pos"], g["speed"]
        floor = math.floor
        count = [0] * n_cells
        vsum = [0.0] * n_cells
        p_pos = p_speed = math.nan
        # on none of the edges before it departs and after it arrived (or was removed):
        # then no edge's list is searched for it
        on_road = self.platoon_departed and not self.platoon_arrived
        try:
            for edge, off in self._edge_offsets(False):
                ids = get_ids(edge)
                if not ids:
                    continue
                if on_road and PLATOON_ID in ids:
                    p_pos, p_speed = off + get_pos(PLATOON_ID), get_speed(PLATOON_ID)
                    ids = [vid for vid in ids if vid != PLATOON_ID]
                for vid in ids:
                    c = floor((off + get_pos(vid) - start) / dx)
                    if 0 <= c < n_cells:
                        count[c] += 1
                        vsum[c] += get_speed(vid)
            if math.isnan(p_pos) and on_road:
                p_pos, p_speed = self._platoon_off_cells(g)
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        if self.platoon_arrived:
            state = "arrived"
            p_pos = self.cfg.road_length
        elif math.isnan(p_pos):
            state = "pending"
        else:
            state = "running"
            if count_platoon:
                c = floor((float(p_pos) - start) / dx)
                if 0 <= c < n_cells:
                    count[c] += 1
                    vsum[c] += float(p_speed)
        empty = float(empty_speed)
        vbar = [s / k if k else empty for s, k in zip(vsum, count, strict=True)]
        return Cells(np.array(count, dtype=np.float64), np.array(vbar, dtype=np.float64),
                     float(p_pos), float(p_speed), state)

    def _snapshot_reference(self, include_preheat: bool = True) -> Snapshot:
        """:meth:`snapshot` as it was read before issue 34 (the reference of
        ``tests/test_sumo_sim.py``): positions and speeds of the vehicles now.

        Args:
            include_preheat: also list the human-driven vehicles on the preheating section
                (the state's cells start after it, so the environment skips them).
        """
        ls = _libsumo()
        veh = ls.vehicle
        # the compiled getters behind libsumo's thin Python wrappers, where available: this
        # loop runs for every vehicle at every step
        raw = getattr(ls, "_libsumo", None)
        get_ids = getattr(raw, "edge_getLastStepVehicleIDs", ls.edge.getLastStepVehicleIDs)
        get_pos = getattr(raw, "vehicle_getLanePosition", veh.getLanePosition)
        get_speed = getattr(raw, "vehicle_getSpeed", veh.getSpeed)
        pos: list[float] = []
        speed: list[float] = []
        p_pos = np.nan
        p_speed = np.nan
        try:
            for edge, off in self._edge_offsets(include_preheat):
                ids = get_ids(edge)
                if not ids:
                    continue
                if PLATOON_ID in ids:
                    p_pos, p_speed = off + get_pos(PLATOON_ID), get_speed(PLATOON_ID)
                    ids = [vid for vid in ids if vid != PLATOON_ID]
                # one comprehension per edge instead of two appends per vehicle
                pos += [off + get_pos(vid) for vid in ids]
                speed += [get_speed(vid) for vid in ids]
            if (np.isnan(p_pos) and self.platoon_departed and not self.platoon_arrived):
                edge = veh.getRoadID(PLATOON_ID)
                off = dict(self._edge_offsets(True)).get(edge, 0.0)
                p_pos, p_speed = off + get_pos(PLATOON_ID), get_speed(PLATOON_ID)
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        if self.platoon_arrived:
            state = "arrived"
            p_pos = self.cfg.road_length
        elif np.isnan(p_pos):
            state = "pending"
        else:
            state = "running"
        return Snapshot(self.time(), np.array(pos), np.array(speed), float(p_pos),
                        float(p_speed), state)

    # -- the whole road (issue 10) -----------------------------------------------------------
    def _getter_fns(self) -> dict[str, Any]:
        """libsumo's compiled getters of :data:`_GETTERS` and :data:`_READERS`, looked up
        once per simulation object (module functions of libsumo: ``load`` keeps them)."""
        if self._getters is None:
            ls = _libsumo()
            self._getters = {name: _raw(ls, raw, *py)
                             for name, (raw, *py) in {**_GETTERS, **_READERS}.items()}
        return self._getters

    def network_measures(self) -> NetworkMeasures:
        """Counts and fuel of the whole road in the last step (a few edge-level getters,
        called through libsumo's compiled functions)."""
        g = self._getter_fns()
        try:
            fuel = 0  # the same order of additions as sum() over the edges
            for e, _ in self._edge_offsets(True):
                fuel = fuel + g["edge_fuel"](e)
            fuel = fuel * self.cfg.dt
            n_all = g["count"]()
            on_road = self.platoon_departed and not self.platoon_arrived
            fuel_p = g["veh_fuel"](PLATOON_ID) * self.cfg.dt if on_road else 0.0
            arrived = self._arrived if self._arrived is not None else g["arrived"]()
            n_drop = g["edge_n"]("e_drop")
            if on_road and g["road"](PLATOON_ID) == "e_drop":
                n_drop -= 1
            pending = len(g["pending"]())
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        return NetworkMeasures(
            n_hdv=int(n_all - (1 if on_road else 0)), n_pending=int(pending),
            fuel_hdv=float(fuel - fuel_p), fuel_platoon=float(fuel_p),
            arrived_hdv=len(arrived) - (PLATOON_ID in arrived), n_hdv_drop=int(n_drop))

    # -- the fixed trip set (issue 21) ----------------------------------------------------------
    def begin_trips(self) -> None:
        """From the next step on, every human-driven vehicle SUMO loads (its desired departure
        time reached) joins the trip set, until :meth:`end_trip_loading`; each is followed
        until it leaves the road. Call :meth:`trip_measures` after every step."""
        # "order": the trip vehicles on the road, sorted (kept so, instead of sorted per step)
        self._trips = {"collect": True, "pending": set(), "road": set(), "order": []}

    def end_trip_loading(self) -> None:
        """Vehicles loaded from the next step on do not join the trip set."""
        if self._trips is None:
            raise RuntimeError("begin_trips() first")
        self._trips["collect"] = False

    def trips_left(self) -> int:
        """Trip-set vehicles not yet off the road (waiting to be inserted or on it)."""
        t = self._trips
        return 0 if t is None else len(t["pending"]) + len(t["road"])

    def trip_measures(self) -> TripMeasures:
        """The trip set in the last step (:class:`TripMeasures`); once after every step.

        The fuel adds the trip vehicles' ``getFuelConsumption`` in the sorted order of
        their IDs (a fixed order of additions), from a list kept sorted as they depart
        and arrive."""
        t = self._trips
        if t is None:
            raise RuntimeError("begin_trips() first")
        g = self._getter_fns()
        pending, road, order = t["pending"], t["road"], t["order"]
        try:
            loaded = 0
            if t["collect"]:
                new = [v for v in g["loaded"]() if v != PLATOON_ID]
                pending.update(new)
                loaded = len(new)
            for v in g["departed"]():
                if v in pending:
                    pending.discard(v)
                    road.add(v)
                    bisect.insort(order, v)
            arrived = 0
            for v in (self._arrived if self._arrived is not None else g["arrived"]()):
                if v in road:
                    road.discard(v)
                    del order[bisect.bisect_left(order, v)]
                    arrived += 1
            fuel = 0.0
            for f in map(g["veh_fuel"], order):  # = sorted(road), one addition at a time
                fuel += f
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        return TripMeasures(loaded=loaded, n_pending=len(pending), n_road=len(road),
                            fuel=float(fuel * self.cfg.dt), arrived=arrived)

    def _trip_measures_reference(self, t: dict[str, Any]) -> TripMeasures:
        """:meth:`trip_measures` as it was computed before issue 34, on the trip set ``t``
        (``{"collect": bool, "pending": set, "road": set}``, kept by the caller): the
        reference of ``tests/test_sumo_sim.py``."""
        g = self._getter_fns()
        pending, road = t["pending"], t["road"]
        try:
            loaded = 0
            if t["collect"]:
                new = [v for v in g["loaded"]() if v != PLATOON_ID]
                pending.update(new)
                loaded = len(new)
            for v in g["departed"]():
                if v in pending:
                    pending.discard(v)
                    road.add(v)
            arrived = 0
            for v in (self._arrived if self._arrived is not None else g["arrived"]()):
                if v in road:
                    road.discard(v)
                    arrived += 1
            fuel = 0.0
            for v in sorted(road):  # a fixed order of additions
                fuel += g["veh_fuel"](v)
        except Exception as exc:
            self.close()
            raise SumoError(str(exc)) from exc
        return TripMeasures(loaded=loaded, n_pending=len(pending), n_road=len(road),
                            fuel=float(fuel * self.cfg.dt), arrived=arrived)

    def remove_platoon(self) -> None:
        """Take the platoon off the road now (the "no platoon" reference of the evaluation);
        afterwards the simulation reports it as arrived."""
        if self.platoon_departed and not self.platoon_arrived:
            self._call(_libsumo().vehicle.remove, PLATOON_ID)
        self.platoon_departed = True
        self.platoon_arrived = True

    def release_platoon(self) -> None:
        """Hand the platoon back to SUMO's own car-following (no commanded speed)."""
        if self.platoon_departed and not self.platoon_arrived:
            self._call(_libsumo().vehicle.setSpeed, PLATOON_ID, -1.0)


# -- SUMO's idling fuel rate (issue 21) ---------------------------------------------------------
_IDLE_PROBE = "idle_probe"
_IDLE_STEPS = 5


def idle_fuel_rate_ml_s(files: ScenarioFiles) -> float:
    """SUMO's fuel rate of a human-driven vehicle standing still, ml per vehicle-second.

    A vehicle of the human-driven vType (emission class :data:`EMISSION_CLASS`) is added at
    rest 100 m from the start of the scenario's road, held at speed 0 with zero
    acceleration, and its ``getFuelConsumption`` read after a few steps, with
    ``--emissions.volumetric-fuel true`` as every simulation of the project runs (SUMO 1.28,
    HBEFA4/PC_petrol_Euro-4: 0.6646 ml/s, docs/assumptions.md, issue 21). The evaluation charges
    it to every vehicle waiting in SUMO's insertion backlog, which SUMO itself charges nothing.

    It is measured in a child process (libsumo runs one simulation per process, and the caller
    may have one open) and cached per process: it is a constant of the emission class and the
    SUMO version, whatever the scenario's demand.

    Args:
        files: a generated scenario (its network and vType), from
            :func:`replication.sim.scenario.build_scenario`.

    Raises:
        SumoError: if SUMO fails, with its message.
    """
    import sumo

    return _idle_rate(str(files.sumocfg), EMISSION_CLASS, str(getattr(sumo, "__version__", "")))


@functools.cache
def _idle_rate(sumocfg: str, emission_class: str, version: str) -> float:
    """The measurement behind :func:`idle_fuel_rate_ml_s` (cached by class and version)."""
    del emission_class, version  # part of the cache's key only
    proc = subprocess.run([sys.executable, "-c", "import sys; from replication.sim.sumo_sim "
                           "import _idle_main; _idle_main(sys.argv[1])", sumocfg],
                          capture_output=True, text=True, check=False)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        err = proc.stderr.strip().splitlines()
        raise SumoError(f"measuring the idle fuel rate on {sumocfg} failed: "
                        f"{err[-1] if err else proc.returncode}")
    return float(json.loads(lines[-1])["idle_fuel_ml_s"])


def _idle_main(sumocfg: str) -> None:
    """Child process of :func:`idle_fuel_rate_ml_s`: prints ``{"idle_fuel_ml_s": rate}``
    (it ends with its parent, whatever the signal: :func:`replication.procs.guard_worker`)."""
    from replication.procs import guard_worker

    guard_worker()
    ls = _libsumo()
    ls.start([sumo_binary("sumo"), "-c", sumocfg, "--no-step-log", "true", "--no-warnings",
              "true", "--emissions.volumetric-fuel", "true"])
    try:
        ls.vehicle.add(_IDLE_PROBE, "r0", typeID=HDV_TYPE, depart="now", departLane="0",
                       departPos="100", departSpeed="0")
        rates = []
        for _ in range(_IDLE_STEPS):
            ls.simulationStep()
            ls.vehicle.setSpeed(_IDLE_PROBE, 0.0)
            if ls.vehicle.getSpeed(_IDLE_PROBE) != 0.0 or \
                    ls.vehicle.getAcceleration(_IDLE_PROBE) != 0.0:
                raise SumoError("the idle probe moved")
            rates.append(ls.vehicle.getFuelConsumption(_IDLE_PROBE))
        if ls.vehicle.getEmissionClass(_IDLE_PROBE) != EMISSION_CLASS or len(set(rates)) != 1:
            raise SumoError(f"the idle probe's fuel rate is not constant: {rates}")
    finally:
        ls.close()
    print(json.dumps({"idle_fuel_ml_s": float(rates[-1])}))


# -- bare stepping (issue 34: the main command's floor) ------------------------------------------


def bare_step_seconds(files: ScenarioFiles, state: Path, steps: int) -> float:
    """CPU seconds SUMO alone takes for ``steps`` steps from the saved ``state``: bare
    ``libsumo.simulationStep``, nothing read, the platoon left to SUMO, with the options every
    simulation of the project starts with. Measured in a child process (libsumo runs one
    simulation per process), the start excluded.

    Raises:
        SumoError: if SUMO fails, with its message.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    proc = subprocess.run([sys.executable, "-c", "import sys; from replication.sim.sumo_sim "
                           "import _bare_main; _bare_main(*sys.argv[1:])", str(files.sumocfg),
                           str(state), str(int(steps))],
                          capture_output=True, text=True, check=False)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        err = proc.stderr.strip().splitlines()
        raise SumoError(f"bare stepping of {files.sumocfg} from {state} failed: "
                        f"{err[-1] if err else proc.returncode}")
    return float(json.loads(lines[-1])["cpu_s"])


def _bare_main(sumocfg: str, state: str, steps: str) -> None:
    """Child process of :func:`bare_step_seconds`: prints ``{"cpu_s": seconds}``."""
    import time

    from replication.procs import guard_worker

    guard_worker()
    ls = _libsumo()
    ls.start([sumo_binary("sumo"), "-c", sumocfg, "--no-step-log", "true", "--no-warnings",
              "true", "--save-state.rng", "true", "--emissions.volumetric-fuel", "true",
              "--load-state", state])
    try:
        t0 = time.process_time()
        for _ in range(int(steps)):
            ls.simulationStep()
        cpu = time.process_time() - t0
    finally:
        ls.close()
    print(json.dumps({"cpu_s": cpu}))
