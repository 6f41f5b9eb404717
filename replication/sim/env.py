"""The platoon MDP of Sec. 3.1 as a Gymnasium environment over SUMO (libsumo).

See :class:`PlatoonEnv` for the full specification.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from replication.config import ConfigError, EnvConfig, ScenarioConfig, from_dict, to_dict
from replication.core.cells import bin_cells
from replication.core.reward import reward_one
from replication.core.state import StateLayout
from replication.io import atomic_path
from replication.sim.caches import warmup_ok, write_warmup_hash
from replication.sim.scenario import ScenarioFiles, build_scenario
from replication.sim.simslot import bind
from replication.sim.sumo_sim import Simulation, SumoError

__all__ = ["PlatoonEnv", "make_env", "obs_bounds"]


def obs_bounds(cfg: EnvConfig) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Lower and upper bounds of the observation, each of shape (2 + 2n,).

    Density is bounded by twice the jam density of the cell (lanes * dx / hdv_length) and
    speeds by the speed limit; observations are clipped into these bounds.
    """
    sc = cfg.scenario
    lay = StateLayout(sc.n_cells)
    lanes = np.asarray(sc.cell_lanes, dtype=np.float32)
    rho_max = 2.0 * lanes * sc.dx / sc.hdv_length
    low = np.zeros(lay.dim, dtype=np.float32)
    high = lay.pack(sc.road_length, sc.speed_limit, rho_max, np.full(sc.n_cells, sc.speed_limit),
                    dtype=np.float32)
    return low, high


class PlatoonEnv(gym.Env):
    """Control of a 30 m CAV platoon through a lane-drop bottleneck in SUMO (Sec. 3.1, 4.1).

    The road is 1000 m: a 200 m preheating section, a 500 m three-lane section and a 300 m
    two-lane section (the bottleneck at 700 m), with human-driven vehicles (SUMO's Krauss
    model) entering at ``inflow`` veh/h. The platoon departs at ``platoon_depart`` (plus any
    ``warmup``) at maximum speed; the episode starts when its front enters the three-lane
    section. SUMO advances ``dt`` = 1 s per step.

    **Observation** ``Box(float32, shape=(2 + 2n,))``, n = 16 cells of ``dx`` = 50 m from
    200 m to 1000 m (cells 1-10 three-lane, 11-16 two-lane):

    ======  ==============  =========================================  =======  ==============
    index   symbol          meaning                                    unit     bounds
    ======  ==============  =========================================  =======  ==============
    0       x_p             position of the platoon's front from the   m        [0, 1000]
                            start of the road
    1       v_p             platoon speed                              m/s      [0, 15]
    2..17   rho_1..rho_16   human-driven vehicles whose front is in    veh/cell [0, 2*jam]
                            the cell (plus the platoon if
                            ``count_platoon``)
    18..33  vbar_1..vbar_16 mean speed of those vehicles; an empty     m/s      [0, 15]
                            cell reports the speed limit (free flow,
                            v(0) = V), or 0 if ``empty_cell_speed``
                            is ``zero``
    ======  ==============  =========================================  =======  ==============

    **Actions** ``Discrete(9)``: action ``k`` commands the acceleration ``a = a_min + k``,
    i.e. -5, -4, ..., 3 m/s^2 for k = 0..8. The commanded speed ``clip(v_p + a*dt, 0, 15)``
    is sent with SUMO's safety checks on (speed mode 31): SUMO may drive slower to keep a
    safe gap. With ``platoon_control="krauss"`` the action is ignored and SUMO's Krauss
    model drives the platoon (the baseline).

    **Reward** ``r = r_fc + r_bonus + r_ot + r_acc`` (:func:`replication.core.reward.reward`):
    ``r_fc = -fuel_weight * fuel`` with the fuel of the step from the polynomial k(v);
    ``r_bonus = bonus_cell`` per cell boundary crossed, ``+ bonus_end`` on reaching the end;
    ``r_ot = -(timeout_base + timeout_per_m * metres left)`` when truncated;
    ``r_acc = -acc_weight * a^2`` (``a`` commanded; realised under Krauss control). With
    ``road_weight`` > 0 (not the paper's) the total also has ``r_road = -road_weight * dt *
    sum(rho')``, the road's vehicle-seconds on the controlled road (issue 21).
    ``info`` holds each component under its name, the step's ``fuel`` in L, ``time`` (s),
    ``accel`` and ``speed_cmd``.

    **Termination**: the platoon's front reaches the end of the road (SUMO removes it).
    **Truncation**: ``time_limit`` steps after control started (a timeout).

    **Starting state**: one of ``n_warmup_states`` saved SUMO states (the simulation up to the
    platoon's entry into the three-lane section, simulated once per SUMO seed and cached on
    disk beside the scenario), drawn with the generator seeded by ``reset(seed=...)``.

    Args:
        config: the environment config; if given, keyword arguments override its fields.
        variant: scenario variant name (default ``calibrated``); only without ``config``
            (both given: :class:`ConfigError`).
        render_mode: Gymnasium's keyword, accepted and ignored (nothing is rendered).
        **kwargs: any field of :class:`EnvConfig`, :class:`ScenarioConfig` or
            :class:`RewardConfig` by name, e.g. ``inflow=3000, time_limit=300``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, variant: str | None = None,
                 render_mode: str | None = None, **kwargs: Any) -> None:
        super().__init__()
        # Gymnasium's keyword, accepted so that wrappers that pass it (SB3's make_vec_env
        # asks for "rgb_array") work; nothing is rendered (open the scenario in sumo-gui)
        self.render_mode = render_mode
        if config is not None and not isinstance(config, EnvConfig):
            raise ConfigError(f"config must be an EnvConfig or None, got {config!r} (type "
                              f"{type(config).__name__}); pass fields by name instead")
        if config is not None and variant is not None:
            raise ConfigError(f"variant={variant!r} and config= both given: the scenario is "
                              f"config's ({config.scenario.variant!r}); pass one of them, or "
                              f"scenario keywords to change config's scenario")
        if config is None or kwargs:
            config = EnvConfig.from_kwargs(variant=variant, base=config, **kwargs)
        self.config = config
        sc = config.scenario
        low, high = obs_bounds(config)
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.action_space = spaces.Discrete(config.n_actions)
        self._files: ScenarioFiles | None = None
        self._sim: Simulation | None = None
        self._obs: NDArray[np.float32] | None = None
        self._steps = 0
        self._needs_reset = True
        self._n = sc.n_cells
        self._layout = StateLayout(sc.n_cells)
        self._n_actions = config.n_actions
        self._empty_speed = sc.speed_limit if config.empty_cell_speed == "speed_limit" else 0.0

    # -- warm-up states ---------------------------------------------------------------------
    @property
    def files(self) -> ScenarioFiles:
        """The generated scenario files (built on first use)."""
        if self._files is None:
            self._files = build_scenario(self.config.scenario, self.config.time_limit)
        return self._files

    def warmup_state(self, index: int) -> Path:
        """Path of warm-up state ``index``, simulating and caching it if missing.

        Each state is simulated in a fresh worker process: SUMO keeps some random number
        generators (the route handler's, which draws speed factors) across ``load`` and
        ``close``/``start`` within one process, so a state made after other simulations
        would depend on the process's history (measured with SUMO 1.28).
        """
        sc = self.config.scenario
        path = self.files.folder / "warmup" / f"state-seed{sc.seed + index}.xml.gz"
        if not warmup_ok(path):  # missing, or damaged and deleted (replication.sim.caches)
            arg = json.dumps({"scenario": to_dict(sc), "time_limit": self.config.time_limit,
                              "folder": str(self.files.folder.parent), "seed": sc.seed + index,
                              "path": str(path)})
            proc = subprocess.run(
                [sys.executable, "-c", "import sys; from replication.sim.env import _warmup_main; "
                 "_warmup_main(sys.argv[1])", arg], capture_output=True, text=True, check=False)
            if proc.returncode != 0 or not path.exists():
                lines = proc.stderr.strip().splitlines()
                raise SumoError(f"warm-up simulation for SUMO seed {sc.seed + index} failed: "
                                f"{lines[-1] if lines else proc.returncode}")
        return path

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode from a warm-up state drawn with the seeded generator.

        Args:
            seed: seeds the generator that draws the warm-up state.
            options: ``{"warmup_index": i}`` selects warm-up state ``i`` explicitly.
        """
        super().reset(seed=seed)
        if options and "warmup_index" in options:
            index = options["warmup_index"]
            if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or \
                    not 0 <= index < self.config.n_warmup_states:
                raise ConfigError(f"warmup_index must be an integer in "
                                  f"[0, {self.config.n_warmup_states - 1}], got {index!r}")
            index = int(index)
        else:
            index = int(self.np_random.integers(self.config.n_warmup_states))
        path = self.warmup_state(index)
        if self._sim is None:
            self._sim = Simulation(self.files, self.config.scenario)
            bind(self._sim, self)  # one open PlatoonEnv per process (replication.sim.simslot)
        sim = self._sim
        try:
            sim.load_state(path)  # starts SUMO, or reloads the running one, from the state
        except SumoError:
            sim.load_state(path)  # once more, from a fresh SUMO, after a broken simulation
        if self.config.platoon_control == "agent":
            sim.set_platoon_speed(float(sim.snapshot().platoon_speed))
        self._steps = 0
        self._needs_reset = False
        self._obs = self._observe(None)
        return self._obs.copy(), {"time": sim.time(), "warmup_index": index}

    def step(self, action: int) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply one action for ``dt`` seconds; see the class docstring."""
        if self._needs_reset or self._obs is None:
            raise RuntimeError("call reset() before step() (and after an episode ends or a "
                               "SUMO error)")
        if isinstance(action, (bool, np.bool_)) or (
                isinstance(action, np.ndarray) and action.dtype == np.bool_) or not (
                (isinstance(action, (int, np.integer)) and 0 <= action < self._n_actions)
                or self.action_space.contains(action)):
            raise ValueError(f"action must be an integer in [0, {self.config.n_actions - 1}], "
                             f"got {action!r}")
        cfg = self.config
        sc = cfg.scenario
        sim = self._sim
        assert sim is not None
        v_p = float(self._obs[1])
        if cfg.platoon_control == "agent":
            accel = float(cfg.action_to_accel(int(action)))
            speed_cmd = min(max(v_p + accel * sc.dt, 0.0), float(sc.speed_limit))  # np.clip
        else:
            accel, speed_cmd = np.nan, np.nan
        try:
            if cfg.platoon_control == "agent":
                sim.set_platoon_speed(speed_cmd)
            sim.step()
            obs = self._observe(v_p)
        except SumoError:
            self._needs_reset = True
            raise
        self._steps += 1
        terminated = bool(sim.platoon_arrived)
        truncated = (not terminated) and self._steps >= cfg.time_limit
        if cfg.platoon_control == "krauss":
            accel = (float(obs[1]) - v_p) / sc.dt
        comps = reward_one(self._obs, accel, obs, terminated, truncated, cfg)  # = reward()
        self._obs = obs
        if terminated or truncated:
            self._needs_reset = True
        info = {k: v for k, v in comps.items() if k != "reward"}
        info.update(time=sim.time(), accel=accel, speed_cmd=speed_cmd)
        return obs.copy(), float(comps["reward"]), terminated, truncated, info

    def _observe(self, v_prev: float | None) -> NDArray[np.float32]:
        """The observation now: SUMO's vehicles read and binned in one pass
        (:meth:`replication.sim.sumo_sim.Simulation.cells`, the numbers of
        :func:`replication.core.cells.bin_cells` on the snapshot, to the bit)."""
        sc = self.config.scenario
        cells = self._sim.cells(sc.preheat_length, sc.dx,  # type: ignore[union-attr]
                                self._n, self._empty_speed, self.config.count_platoon)
        return self._pack(cells.platoon_state, cells.platoon_pos, cells.platoon_speed,
                          cells.rho, cells.vbar, v_prev)

    def _pack(self, state: str, x_p: float, v_p: float, rho: NDArray[np.float64],
              vbar: NDArray[np.float64], v_prev: float | None) -> NDArray[np.float32]:
        """The observation from the platoon's state, position (m) and speed (m/s) and the
        cells' density and mean speed, shapes (n,): an arrived platoon is at the road's end
        at its last speed; clipped to the observation space."""
        sc = self.config.scenario
        if state == "arrived":
            x_p, v_p = sc.road_length, (v_prev if v_prev is not None else sc.speed_limit)
        lay = self._layout
        obs = np.empty(lay.dim, dtype=np.float32)  # = lay.pack(...).astype(float32)
        obs[lay.X_P], obs[lay.V_P] = x_p, v_p
        obs[lay.rho] = rho
        obs[lay.vbar] = vbar
        # = np.clip(obs, low, high), without np.clip's Python-level overhead
        np.maximum(obs, self.observation_space.low, out=obs)
        return np.minimum(obs, self.observation_space.high, out=obs)

    def _observe_reference(self, v_prev: float | None) -> NDArray[np.float32]:
        """:meth:`_observe` as it was computed before issue 34 (the snapshot's arrays
        binned by :func:`replication.core.cells.bin_cells`): the reference of
        ``tests/test_sumo_sim.py``."""
        sc = self.config.scenario
        snap = self._sim._snapshot_reference(include_preheat=False)  # type: ignore[union-attr]
        pos, speed = snap.pos, snap.speed
        if self.config.count_platoon and snap.platoon_state == "running":
            pos = np.append(pos, snap.platoon_pos)
            speed = np.append(speed, snap.platoon_speed)
        rho, vbar = bin_cells(pos, speed, sc.preheat_length, sc.dx, self._n, self._empty_speed)
        return self._pack(snap.platoon_state, snap.platoon_pos, snap.platoon_speed, rho, vbar,
                          v_prev)

    def close(self) -> None:
        """Close SUMO."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None
        self._needs_reset = True

    # -- beyond the episode: the whole road over a fixed window (issue 10) -------------------
    def _live_sim(self) -> Simulation:
        if self._sim is None or not self._sim.running:
            raise RuntimeError("call reset() first: no simulation is running")
        return self._sim

    def remove_platoon(self) -> None:
        """Take the platoon off the road now (the "no platoon" reference); the episode is over
        and the cells keep being observed by :meth:`advance`."""
        self._live_sim().remove_platoon()
        self._needs_reset = True

    def release_platoon(self) -> None:
        """Hand the platoon back to SUMO's car-following (after a timeout, in the window)."""
        self._live_sim().release_platoon()

    def advance(self, observe: bool = True) -> NDArray[np.float32] | None:
        """Step SUMO one ``dt`` outside the episode (after it ended, or with the platoon
        removed) and return the observation, laid out as in :meth:`step`; with ``observe``
        False the cells are not read and None is returned (SUMO steps the same: reading
        changes nothing in it). Once unobserved, later observations report an arrived
        platoon's speed as the last one observed."""
        sim = self._live_sim()
        sim.step()
        self._needs_reset = True
        if not observe:
            return None
        v_prev = float(self._obs[1]) if self._obs is not None else None
        self._obs = self._observe(v_prev)
        return self._obs.copy()

    def network_measures(self) -> dict[str, float]:
        """What the whole road experienced in the last step
        (:class:`replication.sim.sumo_sim.NetworkMeasures` as a dict)."""
        return dict(vars(self._live_sim().network_measures()))

    # -- the fixed trip set (issue 21): :meth:`replication.sim.sumo_sim.Simulation.begin_trips`
    def begin_trips(self) -> None:
        """Vehicles loaded from the next step on join the trip set (after :meth:`reset`)."""
        self._live_sim().begin_trips()

    def end_trip_loading(self) -> None:
        """Vehicles loaded from the next step on do not join the trip set."""
        self._live_sim().end_trip_loading()

    def trips_left(self) -> int:
        """Trip-set vehicles not yet off the road."""
        return self._live_sim().trips_left()

    def trip_measures(self) -> dict[str, float]:
        """The trip set in the last step (:class:`replication.sim.sumo_sim.TripMeasures`)."""
        return dict(vars(self._live_sim().trip_measures()))


def _warmup_main(arg: str) -> None:
    """Entry point of the warm-up worker process (see :meth:`PlatoonEnv.warmup_state`).

    Simulates until the platoon's front enters the controlled road and saves the state there,
    atomically; it ends with its parent, whatever the signal
    (:func:`replication.procs.guard_worker`).
    """
    from replication.procs import guard_worker

    guard_worker()
    spec = json.loads(arg)
    sc = from_dict(ScenarioConfig, spec["scenario"])
    files = build_scenario(sc, spec["time_limit"], root=Path(spec["folder"]))
    seed, path = int(spec["seed"]), Path(spec["path"])
    sim = Simulation(files, sc)
    sim.start(seed=seed)
    limit = sc.control_start_time + 3600.0
    try:
        while True:
            sim.step()
            snap = sim.snapshot(include_preheat=False)
            if snap.platoon_state == "running" and snap.platoon_pos >= sc.preheat_length:
                break
            if snap.platoon_state == "arrived" or snap.time > limit:
                raise SumoError(f"the platoon never entered the three-lane section by t = "
                                f"{snap.time:g} s (state {snap.platoon_state})")
        with atomic_path(path) as tmp:  # a cached state is complete or absent
            sim.save_state(tmp)
            write_warmup_hash(tmp, path)  # first the hash, then the state it describes
    finally:
        sim.close()


def make_env(config: EnvConfig | None = None, **kwargs: Any) -> PlatoonEnv:
    """Build a :class:`PlatoonEnv` (a picklable factory for worker processes)."""
    return PlatoonEnv(config, **kwargs)
