"""The road's limit: what any controller of the one platoon could achieve.

A **plan** is a target speed by position on the controlled road (piecewise linear between a
few knots) and any number of stops (a position and a duration; a duration of at least the
time limit stands until the episode times out). A deterministic **tracker**
(:func:`plan_policy`) turns a plan into the environment's discrete actions, so a plan
replays exactly: the same plan from the same warm-up state gives the same actions, the same
SUMO trajectory and the same measures.

Per held-out state, :func:`search_state` searches the plan family with hindsight against that
state's own window (the traffic replays from the same warm-up state and SUMO seed), with
Optuna's seeded TPE sampler, minimising the road's total time spent over a window long enough
for the platoon's effect to clear (1200 s by default; the 600 s and 900 s measures are the
first steps of the same window). Each best plan is then replayed with small perturbations of
its knot speeds, stop position and stop duration (:func:`perturb_plan`): a gain that holds
under them is the road's, one that vanishes came from a lucky random stream.

Every window is measured exactly as the evaluation measures every controller
(:func:`replication.sim.rollout.window_rollout` from the warm-up state, then
:func:`replication.studies.evaluation.episode_metrics`). docs/assumptions.md, "Issue 21: the
limit", states the family, the objective and the perturbation check.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from replication.config import ConfigError, EnvConfig, EvalConfig, _check, _check_int

__all__ = ["Plan", "SearchConfig", "plan_policy", "full_speed_plan", "stand_plan",
           "perturb_plan", "plan_from_params", "window_measures", "corrected_fuel",
           "search_state", "REFERENCE_PLANS", "reference_policy", "APPROACH_DECEL",
           "STOP_REACH", "WINDOW_KEYS", "reference_measures", "SEED_PLAN_NAMES", "seed_plan",
           "SEARCH_METHODS", "cmaes_plan"]

Policy = Callable[[np.ndarray], int]

APPROACH_DECEL = 2.0
"""Deceleration the tracker plans with when approaching a stop, m/s^2: the target speed is
at most ``sqrt(2 * APPROACH_DECEL * distance to the stop)``."""
STOP_REACH = 1.0
"""A stop begins when the platoon's front is within this distance of the stop position (or
past it), m; from then on the platoon is commanded to stand for the stop's duration."""

WINDOW_KEYS = ("tts_vehh", "tts_road_vehh", "fuel_all_L", "fuel_hdv_L", "fuel_platoon_L",
               "discharged", "pending_mean", "pending_vs", "steps", "travel_time",
               "timed_out", "stand_three", "stand_two")
"""Measures kept of every window (those of :func:`replication.studies.evaluation.episode_metrics`
plus ``pending_vs``, the vehicle-seconds spent waiting to be inserted)."""


@dataclass(frozen=True)
class Plan:
    """Target speeds by position and stops: one controller of the platoon, fixed in advance.

    Attributes:
        knot_positions: road positions of the knots (from the start of the road), m,
            strictly increasing, each in ``[preheat_length, road_length]``; shape (K,).
        knot_speeds: target speed at each knot, m/s, each in ``[0, speed_limit]``; between
            knots the target is interpolated linearly, before the first and after the last
            it is the first's and the last's; shape (K,).
        stops: ``(position, duration)`` pairs in driving order: the platoon stops at
            ``position`` (m, in ``[preheat_length, road_length)``, increasing) and stands for
            ``duration`` seconds (>= 0; at least ``time_limit``: until the timeout).
    """

    knot_positions: tuple[float, ...]
    knot_speeds: tuple[float, ...]
    stops: tuple[tuple[float, float], ...] = ()

    def check(self, cfg: EnvConfig) -> None:
        """Raise :class:`ConfigError` naming the field and its range unless the plan fits the
        road of ``cfg`` (before any simulation)."""
        sc = cfg.scenario
        lo, hi = float(sc.preheat_length), float(sc.road_length)
        if not isinstance(self.knot_positions, tuple) or not self.knot_positions:
            raise ConfigError(f"knot_positions must be a non-empty tuple of road positions in "
                              f"[{lo:g}, {hi:g}] m, got {self.knot_positions!r}")
        if not isinstance(self.knot_speeds, tuple) or \
                len(self.knot_speeds) != len(self.knot_positions):
            raise ConfigError(f"knot_speeds must be a tuple of {len(self.knot_positions)} "
                              f"speeds (one per knot), got {self.knot_speeds!r}")
        for x in self.knot_positions:
            _check("knot_positions", x, lo, hi, unit="m")
        kp = self.knot_positions
        if any(b <= a for a, b in zip(kp[:-1], kp[1:], strict=True)):
            raise ConfigError(f"knot_positions must be strictly increasing, got "
                              f"{self.knot_positions!r}")
        for v in self.knot_speeds:
            _check("knot_speeds", v, 0.0, float(sc.speed_limit), unit="m/s")
        if not isinstance(self.stops, tuple):
            raise ConfigError(f"stops must be a tuple of (position, duration) pairs, got "
                              f"{self.stops!r}")
        last = -math.inf
        for stop in self.stops:
            if not isinstance(stop, tuple) or len(stop) != 2:
                raise ConfigError(f"stops must hold (position, duration) pairs, got {stop!r}")
            pos, dur = stop
            _check("stop position", pos, lo, hi, hi_open=True, unit="m")
            _check("stop duration", dur, 0.0, None, unit="s")
            if pos < last:
                raise ConfigError(f"stop positions must be in driving order (increasing), got "
                                  f"{[s[0] for s in self.stops]!r}")
            last = pos

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (:meth:`from_dict` reads it back)."""
        return {"knot_positions": list(self.knot_positions),
                "knot_speeds": list(self.knot_speeds),
                "stops": [list(s) for s in self.stops]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Plan:
        """The plan of :meth:`to_dict`."""
        return cls(tuple(float(x) for x in d["knot_positions"]),
                   tuple(float(v) for v in d["knot_speeds"]),
                   tuple((float(p), float(t)) for p, t in d.get("stops", ())))

    def describe(self, time_limit: int) -> str:
        """One line: the knots and the stops (``until the timeout`` for a long stop)."""
        knots = ", ".join(f"{v:.1f} m/s at {x:g} m" for x, v in
                          zip(self.knot_positions, self.knot_speeds, strict=True))
        stops = "; ".join(f"stop at {p:.0f} m for "
                          + ("the rest of the episode" if t >= time_limit else f"{t:.0f} s")
                          for p, t in self.stops)
        return knots + (f"; {stops}" if stops else "; no stop")


def plan_policy(plan: Plan, cfg: EnvConfig) -> Policy:
    """The deterministic tracker of ``plan``: observation -> action index.

    At every step the target speed is the plan's speed at the platoon's position, capped on
    the approach to the next stop by ``sqrt(2 * APPROACH_DECEL * distance)``; once the front
    is within :data:`STOP_REACH` of the stop (or past it) the target is 0 for the stop's
    duration (counted in steps from there), then the plan resumes. The action is the one
    whose commanded speed ``clip(v_p + a * dt, 0, speed_limit)`` is closest to the target,
    ties going to the smallest ``|a|``. The tracker keeps the stop's clock, so make one per
    episode.

    Raises:
        ConfigError: the plan does not fit the road (:meth:`Plan.check`).
    """
    plan.check(cfg)
    sc = cfg.scenario
    dt, vmax = float(sc.dt), float(sc.speed_limit)
    accels = np.asarray([float(cfg.action_to_accel(k)) for k in range(cfg.n_actions)])
    order = np.argsort(np.abs(accels), kind="stable")  # gentlest first: ties go to it
    xp = np.asarray(plan.knot_positions, dtype=float)
    fp = np.asarray(plan.knot_speeds, dtype=float)
    stops = list(plan.stops)
    clock = {"next": 0, "stood": -1}  # next stop's index; steps stood there (-1: not yet)

    def target(x: float) -> float:
        v = float(np.interp(x, xp, fp))
        while clock["next"] < len(stops):
            pos, dur = stops[clock["next"]]
            if clock["stood"] < 0 and x < pos - STOP_REACH:
                return min(v, math.sqrt(2.0 * APPROACH_DECEL * (pos - x)))
            clock["stood"] = max(clock["stood"], 0)
            if clock["stood"] < dur / dt:
                clock["stood"] += 1
                return 0.0
            clock["next"] += 1
            clock["stood"] = -1
        return v

    def policy(obs: np.ndarray) -> int:
        x, v = float(obs[0]), float(obs[1])
        goal = target(x)
        cmd = np.clip(v + accels[order] * dt, 0.0, vmax)
        return int(order[int(np.argmin(np.abs(cmd - goal)))])

    return policy


def full_speed_plan(cfg: EnvConfig) -> Plan:
    """The speed limit everywhere, no stop: the commanded speeds of the ``max_accel``
    reference step for step (the family's Krauss-like extreme: the platoon drives as fast as
    SUMO's safety checks let it)."""
    sc = cfg.scenario
    v = float(sc.speed_limit)
    return Plan((float(sc.preheat_length), float(sc.road_length)), (v, v))


def stand_plan(cfg: EnvConfig, position: float, duration: float | None = None) -> Plan:
    """Stand at ``position`` for ``duration`` seconds (default: until the timeout), at the
    speed limit otherwise (``position = preheat_length``: "stand at the entry")."""
    base = full_speed_plan(cfg)
    dur = float(cfg.time_limit * cfg.scenario.dt) if duration is None else float(duration)
    plan = dataclasses.replace(base, stops=((float(position), dur),))
    plan.check(cfg)
    return plan


SEARCH_METHODS = ("tpe", "cmaes")
"""Search methods of :class:`SearchConfig` (``method``)."""

SEED_PLAN_NAMES = ("full_speed", "hold_8", "crawl_4", "stand_entry", "stand_before_drop")
"""Names of :meth:`SearchConfig.seed_plans`, in their order (trials 0-4 of every search): each
is a fixed rule, the same on every state, so its trial is that rule's evaluation."""


@dataclass(frozen=True)
class SearchConfig:
    """How the limit is searched (not part of any hashed training or environment config).

    Attributes:
        trials: plans tried per state (>= 1), the first of them :meth:`seed_plans`.
        perturbations: perturbed replays of each best plan (>= 0).
        window: seconds of the window the search minimises over (>= the time limit).
        report_windows: shorter windows also measured (the first steps of the same window).
        knots: road positions of the searched plans' knots, m.
        speed_range: range of the searched knot speeds, m/s.
        max_stops: 0 or 1 searched stop.
        jitter_speed: standard deviation of a perturbation of each knot speed, m/s.
        jitter_position: of the stop position, m.
        jitter_duration: of the stop duration, s.
        seed: seed of the sampler (plus the state's index) and of the perturbations.
        idle_rate_ml_s: fuel of a vehicle idling, ml/s, charged per vehicle-second waiting to
            be inserted in the corrected fuel (:func:`corrected_fuel`).
        method: ``tpe`` (Optuna's seeded TPE sampler) or ``cmaes`` (CMA-ES of the ``cmaes``
            library over the same family, issue 35: a second search method); both start with
            :meth:`seed_plans`.
    """

    trials: int = 50
    perturbations: int = 6
    window: float = 1200.0
    report_windows: tuple[float, ...] = (600.0, 900.0)
    knots: tuple[float, ...] = (200.0, 450.0, 700.0, 1000.0)
    speed_range: tuple[float, float] = (1.0, 15.0)
    max_stops: int = 1
    jitter_speed: float = 0.5
    jitter_position: float = 10.0
    jitter_duration: float = 10.0
    seed: int = 0
    idle_rate_ml_s: float = 0.0
    method: str = "tpe"

    def check(self, cfg: EnvConfig) -> None:
        """Raise :class:`ConfigError` naming the field and its range (before any simulation)."""
        _check_int("trials (the search budget per state)", self.trials, 1)
        _check_int("perturbations", self.perturbations, 0)
        longest = float(cfg.time_limit * cfg.scenario.dt)
        _check("window", self.window, longest, None, unit="s")
        for w in self.report_windows:
            _check("report_windows", w, longest, self.window, unit="s")
        Plan(tuple(self.knots), tuple(0.0 for _ in self.knots)).check(cfg)
        lo, hi = self.speed_range
        _check("speed_range low", lo, 0.0, float(cfg.scenario.speed_limit), unit="m/s")
        _check("speed_range high", hi, lo, float(cfg.scenario.speed_limit), unit="m/s")
        _check_int("max_stops", self.max_stops, 0, 1)
        for name in ("jitter_speed", "jitter_position", "jitter_duration", "idle_rate_ml_s"):
            _check(name, getattr(self, name), 0.0, None)
        _check_int("seed", self.seed, 0)
        if self.method not in SEARCH_METHODS:
            raise ConfigError(f"method must be one of {', '.join(map(repr, SEARCH_METHODS))}; "
                              f"got {self.method!r}")

    def seed_plans(self, cfg: EnvConfig) -> list[dict[str, Any]]:
        """The first trials (Optuna's ``enqueue_trial``): full speed, a slow three-lane
        section, holding 8 m/s to the lane drop, standing at the entry and just before the
        lane drop until the timeout, each in the search's parameters."""
        hi, limit = self.speed_range[1], float(cfg.time_limit * cfg.scenario.dt)
        out: list[dict[str, Any]] = []
        drop = float(cfg.scenario.bottleneck_position)
        for speeds in ((hi,) * len(self.knots),
                       tuple(min(max(8.0 if x <= drop else hi, self.speed_range[0]), hi)
                             for x in self.knots),
                       tuple(min(max(4.0 if x < drop else hi, self.speed_range[0]), hi)
                             for x in self.knots)):
            out.append({**{f"v{k}": v for k, v in enumerate(speeds)}, "stop": False})
        if self.max_stops:
            full = {f"v{k}": hi for k in range(len(self.knots))}
            for pos in (float(cfg.scenario.preheat_length), drop - 50.0):
                out.append({**full, "stop": True, "stop_position": pos,
                            "stop_duration": limit})
        return out[:self.trials]


def plan_from_params(params: dict[str, Any], search: SearchConfig, cfg: EnvConfig) -> Plan:
    """The plan of one Optuna trial's parameters (``v0..v{K-1}``, ``stop``,
    ``stop_position``, ``stop_duration``)."""
    speeds = tuple(float(params[f"v{k}"]) for k in range(len(search.knots)))
    stops: tuple[tuple[float, float], ...] = ()
    if params.get("stop"):
        stops = ((float(params["stop_position"]), float(params["stop_duration"])),)
    plan = Plan(tuple(float(x) for x in search.knots), speeds, stops)
    plan.check(cfg)
    return plan


def _suggest(trial: Any, search: SearchConfig, cfg: EnvConfig) -> Plan:
    sc = cfg.scenario
    lo, hi = search.speed_range
    params: dict[str, Any] = {f"v{k}": trial.suggest_float(f"v{k}", lo, hi)
                              for k in range(len(search.knots))}
    if search.max_stops:
        params["stop"] = trial.suggest_categorical("stop", [False, True])
        if params["stop"]:
            params["stop_position"] = trial.suggest_float(
                "stop_position", float(sc.preheat_length), float(sc.road_length) - 5.0)
            params["stop_duration"] = trial.suggest_float(
                "stop_duration", 0.0, float(cfg.time_limit * sc.dt))
    return plan_from_params(params, search, cfg)


def perturb_plan(plan: Plan, search: SearchConfig, cfg: EnvConfig,
                 rng: np.random.Generator) -> Plan:
    """``plan`` with each knot speed, stop position and stop duration moved by a normal draw
    of standard deviation ``jitter_*`` (clipped into their ranges, a stop position before the
    entry reflected at it; a stop that lasts until the timeout keeps doing so)."""
    sc = cfg.scenario
    vmax = float(sc.speed_limit)
    speeds = tuple(float(np.clip(v + rng.normal(0.0, search.jitter_speed), 0.0, vmax))
                   for v in plan.knot_speeds)
    limit = float(cfg.time_limit * sc.dt)
    stops = []
    for pos, dur in plan.stops:
        lo, hi = float(sc.preheat_length), float(sc.road_length) - 1.0
        p = pos + rng.normal(0.0, search.jitter_position)
        p = float(np.clip(lo + abs(p - lo) if p < lo else p, lo, hi))  # reflected at the entry
        d = dur if dur >= limit else float(np.clip(dur + rng.normal(0.0, search.jitter_duration),
                                                   0.0, limit))
        stops.append((p, d))
    out = Plan(plan.knot_positions, speeds, tuple(sorted(stops)))
    out.check(cfg)
    return out


def corrected_fuel(fuel_all_L: float, pending_vs: float, idle_rate_ml_s: float) -> float:
    """The network fuel plus what the vehicles waiting to be inserted would burn idling:
    ``fuel_all_L + pending_vs * idle_rate_ml_s / 1000`` (L; the evaluation's
    :func:`~replication.studies.evaluation.idling_fuel_L`)."""
    from replication.studies.evaluation import idling_fuel_L

    return float(fuel_all_L) + idling_fuel_L(pending_vs, idle_rate_ml_s)


def window_measures(df: pd.DataFrame, cfg: EnvConfig, windows: Sequence[float]
                    ) -> dict[str, dict[str, float]]:
    """The evaluation's measures of the first ``w`` seconds of a window recording, per ``w``.

    Args:
        df: a recording of :func:`replication.sim.rollout.window_rollout` (with or without
            the evaluation's identity columns), at least ``max(windows)`` long.
        cfg: the environment.
        windows: window lengths, s.

    Returns:
        ``{f"{w:g}": {key: value for key in WINDOW_KEYS}}``.
    """
    from replication.studies.evaluation import episode_metrics

    df = df.copy()
    ident = {"controller": "plan", "method": "plan", "algo": "", "seed": -1, "run_dir": "",
             "episode": 0}
    for k, (col, value) in enumerate(ident.items()):
        if col not in df:
            df.insert(k, col, value)
    dt = float(cfg.scenario.dt)
    out = {}
    for w in windows:
        steps = round(w / dt)
        if steps + 1 > len(df):
            raise ValueError(f"the recording has {len(df) - 1} steps, fewer than the window "
                             f"of {w:g} s")
        part = df.iloc[:steps + 1]
        m = episode_metrics(part, cfg, EvalConfig(window=w, long_windows=()))
        m["pending_vs"] = float(part["n_pending"].iloc[1:].sum()) * dt
        out[f"{w:g}"] = {k: float(m[k]) if k in m else float("nan") for k in WINDOW_KEYS}
    return out


@dataclass
class _Runner:
    """Replays plans on one warm-up state over the search's window (one SUMO)."""

    cfg: EnvConfig
    state: int
    search: SearchConfig
    env: Any = None
    cache: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    exits: Any = None
    """The exit's envelope over every plan replayed (:func:`replication.studies.bound.
    envelope` of their departure curves), shape (window steps + 1,)."""

    def measure(self, plan: Plan) -> dict[str, dict[str, float]]:
        from replication.sim.env import PlatoonEnv
        from replication.sim.rollout import window_rollout

        key = repr(plan)
        if key not in self.cache:
            if self.env is None:
                self.env = PlatoonEnv(dataclasses.replace(self.cfg, platoon_control="agent"))
            steps = round(self.search.window / self.cfg.scenario.dt)
            df = window_rollout(self.env, plan_policy(plan, self.cfg), steps, self.state,
                                seed=self.state)
            windows = (*self.search.report_windows, self.search.window)
            self.cache[key] = window_measures(df, self.cfg, windows)
            from replication.studies import bound

            E = bound.envelope([bound.departures(df["arrived_hdv"].to_numpy(dtype=float))],
                               steps)
            self.exits = E if self.exits is None else np.maximum(self.exits, E)
        return self.cache[key]

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


def search_state(cfg: EnvConfig, state: int, search: SearchConfig,
                 progress: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Search the plan family on one held-out state and replay the best plans perturbed.

    Args:
        cfg: the environment of the held-out states (its warm-up state ``state``).
        state: the warm-up state's index.
        search: budget, window, family and perturbations.
        progress: called with (trial number, its total time spent) after every trial.

    Returns:
        A JSON-ready dict: ``trials`` (every plan tried and its measures per window),
        ``best`` (the plan of least total time spent over ``search.window``, its measures),
        ``best_fuel`` (the one of least corrected fuel among the trials), and for each of
        the two ``perturbed``: ``search.perturbations`` replays of perturbed copies;
        ``plan_envelope``: the exit's envelope over every plan replayed (vehicles that left
        in ``k`` steps at most, ``k = 0..window steps``).

    Raises:
        ConfigError: a search setting out of range (before any simulation).
    """
    search.check(cfg)
    _check_int("state", state, 0, cfg.n_warmup_states - 1)
    wkey = f"{search.window:g}"
    runner = _Runner(cfg, state, search)
    trials: list[dict[str, Any]] = []
    try:
        def objective_of(plan: Plan) -> float:
            m = runner.measure(plan)
            trials.append({"number": len(trials), "plan": plan.to_dict(), "measures": m})
            if progress is not None:
                progress(len(trials) - 1, m[wkey]["tts_vehh"])
            return m[wkey]["tts_vehh"]

        if search.method == "cmaes":
            _search_cmaes(objective_of, cfg, state, search)
        else:
            _search_tpe(objective_of, cfg, state, search)
        best = min(trials, key=lambda t: (t["measures"][wkey]["tts_vehh"], t["number"]))

        def fuel_of(t: dict[str, Any]) -> float:
            m = t["measures"][wkey]
            return corrected_fuel(m["fuel_all_L"], m["pending_vs"], search.idle_rate_ml_s)

        best_fuel = min(trials, key=lambda t: (fuel_of(t), t["number"]))
        out: dict[str, Any] = {"state": int(state), "trials": trials}
        for name, chosen, salt in (("best", best, 1), ("best_fuel", best_fuel, 2)):
            plan = Plan.from_dict(chosen["plan"])
            if name == "best_fuel" and chosen["number"] == best["number"]:
                replays = out["best"]["perturbed"]  # the same plan: the same check
            else:
                rng = np.random.default_rng([search.seed, state, salt])
                replays = []
                for _ in range(search.perturbations):
                    p = perturb_plan(plan, search, cfg, rng)
                    replays.append({"plan": p.to_dict(), "measures": runner.measure(p)})
            out[name] = {"number": chosen["number"], "plan": chosen["plan"],
                         "describe": plan.describe(cfg.time_limit),
                         "measures": chosen["measures"], "perturbed": replays}
        # the most vehicles any plan replayed here let leave in k steps (issue 35: on a road
        # with a capacity drop a plan can discharge faster than every reference)
        out["plan_envelope"] = [int(round(x)) for x in runner.exits]
        return out
    finally:
        runner.close()


def _search_tpe(objective_of: Callable[[Plan], float], cfg: EnvConfig, state: int,
                search: SearchConfig) -> None:
    """Optuna's TPE, seeded with ``search.seed + state``, the fixed rules enqueued first."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=search.seed + state)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    for params in search.seed_plans(cfg):
        study.enqueue_trial(params)
    study.optimize(lambda trial: objective_of(_suggest(trial, search, cfg)),
                   n_trials=search.trials)


def cmaes_plan(x: np.ndarray, search: SearchConfig, cfg: EnvConfig) -> Plan:
    """The plan of one CMA-ES point ``x`` in [0, 1]^(K + 2): K knot speeds across
    ``speed_range``, then the stop's position across the controlled road and its duration
    across ``[0, time limit]``; a duration below :data:`CMAES_NO_STOP` of the range (or
    ``max_stops`` 0) is no stop, so the family is TPE's without a categorical parameter."""
    sc = cfg.scenario
    lo, hi = search.speed_range
    k = len(search.knots)
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    params: dict[str, Any] = {f"v{j}": lo + float(x[j]) * (hi - lo) for j in range(k)}
    params["stop"] = bool(search.max_stops) and float(x[k + 1]) >= CMAES_NO_STOP
    if params["stop"]:
        first, last = float(sc.preheat_length), float(sc.road_length) - 5.0
        params["stop_position"] = first + float(x[k]) * (last - first)
        params["stop_duration"] = float(x[k + 1]) * float(cfg.time_limit * sc.dt)
    return plan_from_params(params, search, cfg)


CMAES_NO_STOP = 0.02
"""Below this share of the time limit a CMA-ES point's stop duration means no stop."""


def _search_cmaes(objective_of: Callable[[Plan], float], cfg: EnvConfig, state: int,
                  search: SearchConfig) -> None:
    """CMA-ES (``cmaes.CMA``, seeded with ``search.seed + state``) over :func:`cmaes_plan`'s
    box, from its centre with a step of 0.3 of each side, after the fixed rules; generations
    are told whole, the last one cut at the budget."""
    from cmaes import CMA

    seeds = [plan_from_params(p, search, cfg) for p in search.seed_plans(cfg)]
    for plan in seeds:
        objective_of(plan)
    left = search.trials - len(seeds)
    dim = len(search.knots) + 2
    opt = CMA(mean=np.full(dim, 0.5), sigma=0.3, bounds=np.tile([0.0, 1.0], (dim, 1)),
              seed=search.seed + state)
    while left > 0:
        told = []
        for _ in range(opt.population_size):
            if left == 0:
                break
            x = opt.ask()
            told.append((x, objective_of(cmaes_plan(x, search, cfg))))
            left -= 1
        if len(told) == opt.population_size:
            opt.tell(told)


def reference_measures(cfg: EnvConfig, state: int, search: SearchConfig,
                       controllers: Sequence[Any], root: Any = None
                       ) -> dict[str, dict[str, dict[str, float]]]:
    """The evaluation's controllers on one state over the search's window, measured as the
    plans are (:func:`window_measures`); their recordings are the evaluation's own
    (:func:`replication.studies.evaluation.load_window` with the search's window: reused
    when intact, simulated otherwise).

    Returns:
        ``{controller name: {window: measures}}``.
    """
    from replication.studies.evaluation import load_window

    ev = EvalConfig(window=search.window, long_windows=())
    windows = (*search.report_windows, search.window)
    return {c.name: window_measures(load_window(cfg, c, state, ev, root), cfg, windows)
            for c in controllers}


def seed_plan(name: str, cfg: EnvConfig, search: SearchConfig | None = None) -> Plan:
    """The fixed rule ``name`` of :data:`SEED_PLAN_NAMES` as the search tries it (trial
    ``SEED_PLAN_NAMES.index(name)`` of every state)."""
    search = search if search is not None else SearchConfig()
    if name not in SEED_PLAN_NAMES:
        raise ConfigError(f"seed plan must be one of {', '.join(map(repr, SEED_PLAN_NAMES))}; "
                          f"got {name!r}")
    params = dataclasses.replace(search, trials=len(SEED_PLAN_NAMES)).seed_plans(cfg)
    return plan_from_params(params[SEED_PLAN_NAMES.index(name)], search, cfg)


REFERENCE_PLANS: dict[str, Callable[[EnvConfig], Plan]] = {
    "stand_entry": lambda cfg: seed_plan("stand_entry", cfg),
    "crawl_three": lambda cfg: seed_plan("crawl_4", cfg),
}
"""Reference controllers the limit's search suggests, each a fixed plan (name -> plan of an
environment), joining the evaluation through :func:`reference_policy`: ``stand_entry`` stands
just past the entry until the timeout (what most best plans do: data/results/limit/plans.csv),
``crawl_three`` drives 4 m/s through the three-lane section's first 250 m, rising to the speed
limit at the lane drop. Both are trials 3 and 2 of every state's search, so their measures on
the searched states are in the committed results."""


def reference_policy(name: str, cfg: EnvConfig) -> Policy:
    """A fresh tracker of reference plan ``name`` (:data:`REFERENCE_PLANS`) for one episode:
    the factory the evaluation calls per held-out state (``make_policy``)."""
    if name not in REFERENCE_PLANS:
        raise ConfigError(f"reference plan must be one of {', '.join(map(repr, REFERENCE_PLANS))}"
                          f"; got {name!r}")
    return plan_policy(REFERENCE_PLANS[name](cfg), cfg)
