"""Frozen configuration dataclasses: every number of the replication lives here.

Each field carries one docstring and, where the paper gives a value, the paper's value
as its default with the section it comes from. Every config validates itself on
construction and raises :class:`ConfigError` (a ``ValueError``) naming the field and
its allowed range before any simulation starts: first each field's type (bools only bools,
tuples from lists, numpy scalars as Python numbers, nested configs only as instances; numbers
normalised, so ``3600`` and ``3600.0`` give the same config and hash), then its range.
``to_json``/``from_json`` round-trip a config, and ``config_hash`` keys caches of generated
files and run folders.

Imports point one way: this module imports nothing from the rest of the package.

Why one module of about 1,000 lines: every field's documentation and range in one place is
the project's contract (one file to read for every number); the dataclasses validate with
shared helpers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import typing
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

__all__ = [
    "ALGOS",
    "MAX_SEEDS",
    "check_seed_count",
    "ConfigError",
    "ScenarioConfig",
    "RewardConfig",
    "EnvConfig",
    "ModelConfig",
    "AgentConfig",
    "TrainConfig",
    "EvalConfig",
    "DropConfig",
    "REFERENCE_CONTROLLERS",
    "VARIANTS",
    "FUEL_MODES",
    "PLANNING_MODELS",
    "scenario_variant",
    "config_hash",
    "to_dict",
    "from_dict",
    "to_json",
    "normalise_field",
    "field_owner",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field and its allowed range."""


BOOLEAN_VARIABLES = ("REPLICATION_FULL_TRACES",)
"""The boolean environment variables the package reads (:func:`env_flag`)."""

_TRUE, _FALSE = ("1", "true", "yes"), ("0", "false", "no")


def env_flag(name: str, default: bool = False) -> bool:
    """The boolean environment variable ``name``, parsed strictly.

    ``0/1/true/false/yes/no`` in any case (surrounding spaces ignored); unset or empty is
    ``default``.

    Raises:
        ConfigError: any other value, naming the variable and the values allowed.
    """
    import os

    value = os.environ.get(name, "")
    text = value.strip().lower()
    if not text:
        return default
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ConfigError(f"{name}={value!r} is not a boolean: use 1, true or yes to turn it on, "
                      f"0, false or no to turn it off (any case), or leave it unset or empty "
                      f"for the default ({'on' if default else 'off'})")


def check_env_flags() -> None:
    """Every variable of :data:`BOOLEAN_VARIABLES` parsed (:func:`env_flag`), so that a bad
    value is refused before a command starts rather than deep inside it."""
    for name in BOOLEAN_VARIABLES:
        env_flag(name)


# --------------------------------------------------------------------------------------
# Types: every field is checked and normalised before its range is (one path for the CLI,
# gymnasium.make keywords, notebook parameters and config JSON)
# --------------------------------------------------------------------------------------


def _is_bool(value: Any) -> bool:
    """True for ``bool`` and numpy's bool scalar (which is no ``numbers.Number``)."""
    t = type(value)
    return isinstance(value, bool) or (t.__module__ == "numpy" and t.__name__ in ("bool_", "bool"))


def _shown(value: Any) -> str:
    return f"{value!r} (type {type(value).__name__})"


def _as_float(name: str, value: Any) -> float:
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a number, got {_shown(value)}")
    try:
        out = float(value)
    except (OverflowError, ValueError, TypeError):
        raise ConfigError(f"{name} must be a finite number, got {_shown(value)}") from None
    if not math.isfinite(out):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return out


def _as_int(name: str, value: Any) -> int:
    if not _is_bool(value) and isinstance(value, numbers.Integral):
        return int(value)
    if not _is_bool(value) and isinstance(value, numbers.Real):
        f = _as_float(name, value)
        if f.is_integer():
            return int(f)
    raise ConfigError(f"{name} must be an integer, got {_shown(value)}")


def _normalise(name: str, hint: Any, value: Any) -> Any:
    """``value`` as the canonical instance of type ``hint``, or :class:`ConfigError`.

    Numbers are normalised (3600 -> 3600.0 in a float field, 400.0 -> 400 in an int field,
    numpy scalars to Python numbers), so that equal values give equal configs and hashes;
    bools are only bools, strings only strings, tuples come from lists or tuples, and a
    nested config must be an instance of its class.
    """
    if hint is bool:
        if _is_bool(value):
            return bool(value)
        raise ConfigError(f"{name} must be a bool (true or false), got {_shown(value)}")
    if hint is float:
        return _as_float(name, value)
    if hint is int:
        return _as_int(name, value)
    if hint is str:
        if isinstance(value, str):
            return str(value)
        raise ConfigError(f"{name} must be a string, got {_shown(value)}")
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            kind, n = args[0], None
        else:
            kind, n = args[0], len(args)
        what = f"a list of {n if n is not None else 'one or more'} " \
               f"{'integers' if kind is int else 'names' if kind is str else 'numbers'}"
        if isinstance(value, (list, tuple)) and (n is None or len(value) == n):
            return tuple(_normalise(f"{name}[{i}]", kind, v) for i, v in enumerate(value))
        raise ConfigError(f"{name} must be {what}, got {_shown(value)}")
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        raise ConfigError(f"{name} is a nested config ({hint.__name__}) and must be one, "
                          f"got {_shown(value)}; set its fields by name instead "
                          f"(e.g. {_EXAMPLE.get(hint.__name__, fields(hint)[0].name)}=...)")
    raise TypeError(f"no normalisation for the type {hint!r} of {name}")  # pragma: no cover


_EXAMPLE = {"ScenarioConfig": "inflow", "RewardConfig": "fuel_mode", "EnvConfig": "time_limit",
            "AgentConfig": "lr", "ModelConfig": "V0"}
_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def normalise_field(cls: type, name: str, value: Any) -> Any:
    """``value`` checked and normalised for field ``name`` of config class ``cls``.

    Raises:
        ConfigError: unknown field or a value of the wrong type (the range is checked when
            the config is built).
    """
    hints = _hints(cls)
    if name not in hints or name not in {f.name for f in fields(cls)}:
        raise ConfigError(f"unknown {cls.__name__} field {name!r}; allowed: "
                          f"{', '.join(sorted(f.name for f in fields(cls)))}")
    return _normalise(name, hints[name], value)


def _normalise_all(cfg: Any) -> None:
    """Replace every field of the frozen ``cfg`` by its normalised value (see above)."""
    hints = _hints(type(cfg))
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        out = _normalise(f.name, hints[f.name], value)
        if out is not value:
            object.__setattr__(cfg, f.name, out)


def _check(name: str, value: float, lo: float | None = None, hi: float | None = None,
           *, lo_open: bool = False, hi_open: bool = False, unit: str = "") -> None:
    """Raise :class:`ConfigError` unless ``lo (<|<=) value (<|<=) hi``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or (
        hi is not None and (value >= hi if hi_open else value > hi))
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        unit_s = f" {unit}" if unit else ""
        raise ConfigError(f"{name} must be in {left}{lo_s}, {hi_s}{right}{unit_s}, got {value!r}")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")


def _check_int(name: str, value: int, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    _check(name, value, lo, hi)


MAX_SEEDS = 1000
"""The most seeds one command trains (``--seeds``, ``--batch-seeds``, a study's seeds): each is
a full training run of its own (a batch of K needs K SUMO processes and K replay memories), so
a larger count is a typo, refused before any list of seeds is built (issue 33)."""


def check_seed_count(name: str, value: object) -> int:
    """``value`` as a seed count in ``[1, MAX_SEEDS]``.

    Raises:
        ConfigError: naming ``name`` and the range, before anything is built from it.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SEEDS:
        raise ConfigError(f"{name} must be an integer in [1, {MAX_SEEDS}] (seeds of one "
                          f"command), got {value!r}")
    return value


# --------------------------------------------------------------------------------------
# Scenario: the SUMO road, traffic and platoon (Sec. 4.1)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScenarioConfig:
    """The 1000 m lane-drop road of Sec. 4.1, its traffic and the platoon.

    Positions are metres from the start of the preheating section. The controlled road
    (the cells of the state) runs from ``preheat_length`` to ``road_length``.
    """

    variant: str = "calibrated"
    """Name of the variant this config was built from (see :data:`VARIANTS`); informative."""

    preheat_length: float = 200.0  # Sec. 4.1
    """Length of the preheating section in m, where vehicles enter and settle."""
    main_length: float = 500.0  # Sec. 4.1
    """Length of the three-lane section in m; the lane drop (bottleneck) is at its end."""
    bottleneck_length: float = 300.0  # Sec. 4.1
    """Length of the two-lane section after the lane drop, in m."""
    preheat_lanes: int = 3  # not given in the paper: assumptions A1
    """Lane count of the preheating section."""
    main_lanes: int = 3  # Sec. 4.1
    """Lane count of the section before the bottleneck."""
    bottleneck_lanes: int = 2  # Sec. 4.1
    """Lane count after the lane drop; must be smaller than ``main_lanes``."""
    speed_limit: float = 15.0  # Sec. 4.1
    """Speed limit of every lane and maximum speed of every vehicle, m/s."""

    inflow: float = 3600.0  # Sec. 4.1
    """Total demand of human-driven vehicles entering the road, veh/h (all lanes)."""
    inflow_process: str = "uniform"
    """Departure times of the demand: ``uniform`` (SUMO ``vehsPerHour``, equally spaced) or
    ``poisson`` (SUMO ``period="exp(rate)"``, exponential gaps with mean rate ``inflow``)."""
    peak_inflow: float = field(default=0.0, metadata={"omit_if_default": True})
    """Demand during the peak ``[peak_begin, peak_end)``, veh/h (0: no peak, ``inflow``
    throughout). Issue 35's demand peak (the paper's Fig. 6: a jam that forms and clears);
    ``omit_if_default``, so the roads without a peak keep their hashes."""
    peak_begin: float = field(default=0.0, metadata={"omit_if_default": True})
    """Simulation time at which the peak's demand begins, s."""
    peak_end: float = field(default=0.0, metadata={"omit_if_default": True})
    """Simulation time at which the peak's demand ends and ``inflow`` resumes, s."""
    hdv_length: float = 5.0  # Sec. 4.1
    """Length of a human-driven vehicle, m."""
    hdv_min_gap: float = 2.5  # SUMO default
    """Standstill gap of a human-driven vehicle, m (SUMO ``minGap``)."""
    hdv_accel: float = 2.6  # SUMO default
    """Maximum acceleration of a human-driven vehicle, m/s^2 (SUMO ``accel``)."""
    hdv_decel: float = 4.5  # SUMO default
    """Comfortable deceleration of a human-driven vehicle, m/s^2 (SUMO ``decel``)."""
    hdv_sigma: float = 0.5  # SUMO default
    """Krauss driver imperfection in [0, 1] (SUMO ``sigma``)."""
    hdv_tau: float = 1.0  # SUMO default
    """Krauss desired time headway, s (SUMO ``tau``)."""
    hdv_speed_dev: float = 0.1  # SUMO default
    """Standard deviation of the drivers' speed factor (SUMO ``speedDev``)."""
    hdv_lc_cooperative: float = 1.0  # SUMO default
    """Lane-change cooperativeness in [0, 1] (SUMO ``lcCooperative``)."""
    hdv_lc_speed_gain: float = 1.0  # SUMO default
    """Eagerness for speed-gain lane changes, >= 0 (SUMO ``lcSpeedGain``)."""
    hdv_lc_assertive: float = 1.0  # SUMO default
    """Acceptance of smaller gaps when changing lanes, > 0 (SUMO ``lcAssertive``)."""
    hdv_lc_pushy: float = 0.0  # SUMO default
    """Willingness to encroach on the target lane while waiting for a gap (``lcPushy``)."""
    hdv_lc_strategic: float = 1.0  # SUMO default
    """Eagerness for strategic lane changes ahead of the lane drop (``lcStrategic``)."""
    depart_lane: str = "best"
    """SUMO ``departLane`` of human-driven vehicles (SUMO 1.28's default is ``best_prob``)."""
    depart_speed: str = "max"
    """SUMO ``departSpeed`` of human-driven vehicles (SUMO 1.28's default is ``avg``)."""

    platoon_length: float = 30.0  # Sec. 4.1
    """Length of the platoon, modelled as one rigid vehicle, m."""
    platoon_accel: float = 3.0  # Sec. 4.1
    """Maximum acceleration of the platoon, m/s^2."""
    platoon_decel: float = 5.0  # Sec. 4.1
    """Maximum deceleration of the platoon, m/s^2."""
    platoon_depart: float = 100.0  # Sec. 4.1
    """Time at which the platoon enters the preheating section, s (after the warm-up)."""
    platoon_depart_lane: str = "best"
    """SUMO ``departLane`` of the platoon (paper: not given). ``first`` is lane 0, the
    rightmost lane, which is the lane that ends at the lane drop."""

    warmup: float = 0.0
    """Extra simulated seconds before the platoon departs, added to ``platoon_depart``."""
    dt: float = 1.0  # Sec. 4.2
    """Simulation and model time step, s."""
    dx: float = 50.0  # Sec. 4.2
    """Cell length, m; ``2 * speed_limit * dt <= dx`` (CFL)."""
    seed: int = 0
    """Seed of SUMO's random number generator (driver imperfection, departures)."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check_choice("variant", self.variant, tuple(VARIANTS))
        for name in ("preheat_length", "main_length", "bottleneck_length"):
            _check(name, getattr(self, name), 0.0, 100_000.0, lo_open=True, unit="m")
        _check_int("preheat_lanes", self.preheat_lanes, 1, 8)
        _check_int("main_lanes", self.main_lanes, 2, 8)
        _check_int("bottleneck_lanes", self.bottleneck_lanes, 1, self.main_lanes - 1)
        _check("speed_limit", self.speed_limit, 0.0, 70.0, lo_open=True, unit="m/s")
        _check("inflow", self.inflow, 0.0, 20_000.0, unit="veh/h")
        _check_choice("inflow_process", self.inflow_process, ("uniform", "poisson"))
        _check("peak_inflow", self.peak_inflow, 0.0, 20_000.0, unit="veh/h")
        _check("peak_begin", self.peak_begin, 0.0, 86_400.0, unit="s")
        if self.peak_inflow > 0:
            _check("peak_end", self.peak_end, self.peak_begin, 86_400.0, lo_open=True, unit="s")
        elif self.peak_begin or self.peak_end:
            raise ConfigError(f"peak_begin and peak_end need a peak_inflow > 0 veh/h, got "
                              f"peak_inflow = {self.peak_inflow:g} with peak_begin = "
                              f"{self.peak_begin:g} s and peak_end = {self.peak_end:g} s")
        _check("hdv_length", self.hdv_length, 0.0, 30.0, lo_open=True, unit="m")
        _check("hdv_min_gap", self.hdv_min_gap, 0.0, 20.0, unit="m")
        _check("hdv_accel", self.hdv_accel, 0.0, 10.0, lo_open=True, unit="m/s^2")
        _check("hdv_decel", self.hdv_decel, 0.0, 10.0, lo_open=True, unit="m/s^2")
        _check("hdv_sigma", self.hdv_sigma, 0.0, 1.0)
        _check("hdv_tau", self.hdv_tau, 0.0, 10.0, lo_open=True, unit="s")
        _check("hdv_speed_dev", self.hdv_speed_dev, 0.0, 1.0)
        _check("hdv_lc_cooperative", self.hdv_lc_cooperative, 0.0, 1.0)
        _check("hdv_lc_speed_gain", self.hdv_lc_speed_gain, 0.0, 100.0)
        _check("hdv_lc_assertive", self.hdv_lc_assertive, 0.0, 100.0, lo_open=True)
        _check("hdv_lc_pushy", self.hdv_lc_pushy, 0.0, 1.0)
        _check("hdv_lc_strategic", self.hdv_lc_strategic, -1.0, 100.0)
        _check_choice("depart_lane", self.depart_lane,
                      ("best", "best_prob", "random", "free", "allowed", "first"))
        _check_choice("depart_speed", self.depart_speed, ("max", "desired", "speedLimit",
                                                          "avg", "last", "random"))
        _check("platoon_length", self.platoon_length, 0.0, 200.0, lo_open=True, unit="m")
        _check("platoon_accel", self.platoon_accel, 0.0, 10.0, lo_open=True, unit="m/s^2")
        _check("platoon_decel", self.platoon_decel, 0.0, 10.0, lo_open=True, unit="m/s^2")
        _check("platoon_depart", self.platoon_depart, 0.0, 86_400.0, unit="s")
        _check_choice("platoon_depart_lane", self.platoon_depart_lane,
                      ("best", "best_prob", "random", "free", "allowed", "first"))
        _check("warmup", self.warmup, 0.0, 86_400.0, unit="s")
        _check("dt", self.dt, 0.0, 10.0, lo_open=True, unit="s")
        _check("dx", self.dx, 0.0, 1_000.0, lo_open=True, unit="m")
        _check_int("seed", self.seed, 0, 2**31 - 1)
        # Eq. (CFL), Sec. 2.1: 2 V dt <= dx
        if 2.0 * self.speed_limit * self.dt > self.dx + 1e-9:
            raise ConfigError(
                f"dt and dx violate the CFL condition 2*speed_limit*dt <= dx: "
                f"2*{self.speed_limit:g}*{self.dt:g} = {2 * self.speed_limit * self.dt:g} > "
                f"dx = {self.dx:g}; dt must be in (0, {self.dx / (2 * self.speed_limit):g}] s")
        for name in ("main_length", "bottleneck_length"):
            n = getattr(self, name) / self.dx
            if abs(n - round(n)) > 1e-9:
                raise ConfigError(f"{name} must be a whole number of cells of dx = {self.dx:g} m, "
                                  f"got {getattr(self, name):g} m")

    # -- derived geometry ---------------------------------------------------------------
    @property
    def road_length(self) -> float:
        """Total road length, m."""
        return self.preheat_length + self.main_length + self.bottleneck_length

    @property
    def bottleneck_position(self) -> float:
        """Position of the lane drop, m."""
        return self.preheat_length + self.main_length

    @property
    def n_cells(self) -> int:
        """Number of cells of the controlled road (16 in the paper)."""
        return round((self.main_length + self.bottleneck_length) / self.dx)

    @property
    def cell_edges(self) -> list[float]:
        """Cell boundaries in m, ``n_cells + 1`` values from ``preheat_length`` to the end."""
        return [self.preheat_length + i * self.dx for i in range(self.n_cells + 1)]

    @property
    def cell_lanes(self) -> list[int]:
        """Lane count of each cell, length ``n_cells``."""
        n_main = round(self.main_length / self.dx)
        return [self.main_lanes] * n_main + [self.bottleneck_lanes] * (self.n_cells - n_main)

    @property
    def obs_dim(self) -> int:
        """Length of the state vector, ``2 + 2 * n_cells``."""
        return 2 + 2 * self.n_cells

    @property
    def control_start_time(self) -> float:
        """Simulation time at which the platoon departs, s."""
        return self.warmup + self.platoon_depart


VARIANTS: dict[str, dict[str, Any]] = {
    # The paper's literal setting: SUMO's default Krauss drivers, 3600 veh/h (Sec. 4.1).
    "paper": {},
    # Calibrated so that the lane drop breaks down as in Fig. 6: see docs/calibration.md
    # (evidence from scripts/calibrate.py) and docs/assumptions.md A11.
    "calibrated": {
        # Vehicles enter on all three lanes (least occupied first). With "best" SUMO never
        # inserts on the lane that ends, so nobody merges at the drop, and two-lane insertion
        # saturates at ~3250-3290 veh/h, below the drop's capacity: no queue can form.
        "depart_lane": "free",
        # Krauss desired time headway 1.5 s instead of SUMO's 1 s: lane capacity
        # 3600 / (tau + (length + minGap) / v) falls from 2400 to 1800 veh/h/lane at
        # 15 m/s (SUMO "Road Capacity" docs); the measured queue discharge of the drop falls
        # from ~3700 to ~2990 veh/h, below the 3600 veh/h demand, so the lane drop breaks down.
        "hdv_tau": 1.5,
        # The platoon departs on lane 0 ("first"), the lane that ends: it must merge through
        # the bottleneck instead of bypassing the queue on the left lane, which keeps
        # flowing (with "best" its traverse takes 71-627 s depending on the seed).
        "platoon_depart_lane": "first",
        # The jam appears at 158-281 s and reaches the controlled road's entry at 276-387 s,
        # then is statistically stationary (insertion throttled to the ~3000 veh/h discharge,
        # the excess waits in SUMO's insertion queue); the platoon departs at 400 s into it.
        "warmup": 300.0,
    },
    # The calibrated road with a capacity drop (issue 35, docs/calibration.md "The capacity
    # drop"): drivers accelerate at 1.0 m/s^2 instead of SUMO's 2.6, so the vehicles that
    # merge at the drop and leave the queue's head accelerate slowly and the queue discharges
    # below the flow the drop carries before it breaks down (measured: about 3100 veh/h
    # before breakdown, 2700 after; Leclercq, Laval and Chiabaut 2011 explain real merges'
    # capacity drop by the same bounded acceleration). Every other field is the calibrated
    # road's.
    "capacity_drop": {
        "depart_lane": "free",
        "hdv_tau": 1.5,
        "hdv_accel": 1.0,
        "platoon_depart_lane": "first",
        "warmup": 300.0,
    },
}
"""Named scenario variants: field overrides applied on top of the defaults."""


def scenario_variant(name: str = "calibrated", **overrides: Any) -> ScenarioConfig:
    """Build the :class:`ScenarioConfig` of a named variant, with optional field overrides.

    Raises:
        ConfigError: unknown variant name or invalid field.
    """
    if not isinstance(name, str) or name not in VARIANTS:
        raise ConfigError(f"variant must be one of {', '.join(map(repr, VARIANTS))}; got {name!r}")
    values = {**VARIANTS[name], **overrides, "variant": name}
    return _construct(ScenarioConfig, values)


# --------------------------------------------------------------------------------------
# Reward (Sec. 3.1)
# --------------------------------------------------------------------------------------

FUEL_MODES = ("network_mean", "platoon", "vehicles")


@dataclass(frozen=True)
class RewardConfig:
    """Constants of r = r_fc + r_bonus + r_ot + r_acc (Sec. 3.1); the paper gives none.

    See docs/assumptions.md A3-A4 for the choices and their alternatives.
    """

    fuel_mode: str = "network_mean"
    """Which speed enters k(v) each step: ``network_mean`` (k of the vehicle-weighted mean
    speed on the controlled road, one rate per step), ``platoon`` (k of the platoon's speed)
    or ``vehicles`` (sum over cells of vehicles x k(cell speed), every vehicle's fuel)."""
    fuel_weight: float = 1.0
    """Reward per litre of fuel: r_fc = -fuel_weight * fuel of the step."""
    bonus_cell: float = 5.0
    """r_bonus for each cell boundary the platoon's front crosses."""
    bonus_end: float = 50.0
    """r_bonus when the platoon reaches the end of the road (termination)."""
    timeout_base: float = 3000.0
    """r_ot at truncation is -(timeout_base + timeout_per_m * remaining distance) (Sec. 4.4:
    rewards below -3000 mean a timeout)."""
    timeout_per_m: float = 1.0
    """Part of r_ot per metre the platoon's front is short of the end of the road."""
    acc_weight: float = 0.1
    """r_acc = -acc_weight * a^2 with a the commanded acceleration in m/s^2."""
    road_weight: float = field(default=0.0, metadata={"omit_if_default": True})
    """A reward of the road (issue 21, not the paper's): r_road = -road_weight * dt * (the
    human-driven vehicles on the controlled road after the step, sum of rho'), the road's
    time spent in vehicle-seconds; 0 (the paper's reward) leaves it out. Declared
    ``omit_if_default``, so the runs without it keep their folder names."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check_choice("fuel_mode", self.fuel_mode, FUEL_MODES)
        for name in ("fuel_weight", "bonus_cell", "bonus_end", "timeout_base", "timeout_per_m",
                     "acc_weight", "road_weight"):
            _check(name, getattr(self, name), 0.0, 1e6)


# --------------------------------------------------------------------------------------
# Environment (Sec. 3.1, 4.1)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EnvConfig:
    """The platoon MDP: scenario, reward, action set and episode limits."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    """Road, traffic and platoon."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward constants."""
    a_min: int = -5  # Sec. 4.1
    """Smallest commanded acceleration, m/s^2 (integer)."""
    a_max: int = 3  # Sec. 4.1
    """Largest commanded acceleration, m/s^2 (integer)."""
    time_limit: int = 400
    """Steps after control starts at which the episode is truncated (timeout), paper: open."""
    empty_cell_speed: str = "speed_limit"
    """Speed reported for a cell with no vehicle: ``speed_limit`` (free flow, v(0) = V) or
    ``zero``."""
    count_platoon: bool = False
    """Whether the platoon counts in the cell densities (as one vehicle, by its front)."""
    platoon_control: str = "agent"
    """``agent``: the action commands the platoon; ``krauss``: the action is ignored and SUMO's
    Krauss car-following drives the platoon (the paper's baseline, Sec. 4.4)."""
    n_warmup_states: int = 8
    """Size of the pool of saved warm-up states (SUMO seeds ``scenario.seed + i``) from which
    ``reset`` draws one; episodes differ by the state drawn."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check_int("a_min", self.a_min, -int(self.scenario.platoon_decel), 0)
        _check_int("a_max", self.a_max, 0, int(self.scenario.platoon_accel))
        if self.a_max <= self.a_min:
            raise ConfigError(f"a_max must be > a_min = {self.a_min}, got {self.a_max}")
        _check_int("time_limit", self.time_limit, 1, 100_000)
        _check_choice("empty_cell_speed", self.empty_cell_speed, ("speed_limit", "zero"))
        if not isinstance(self.count_platoon, bool):
            raise ConfigError(f"count_platoon must be a bool, got {self.count_platoon!r}")
        _check_choice("platoon_control", self.platoon_control, ("agent", "krauss"))
        _check_int("n_warmup_states", self.n_warmup_states, 1, 10_000)

    @property
    def n_actions(self) -> int:
        """Number of discrete actions (9 in the paper)."""
        return self.a_max - self.a_min + 1

    def action_to_accel(self, action: int) -> int:
        """Commanded acceleration of discrete action ``action`` (0 -> ``a_min``)."""
        return self.a_min + int(action)

    @classmethod
    def from_kwargs(cls, variant: str | None = None, base: EnvConfig | None = None,
                    **kwargs: Any) -> EnvConfig:
        """Build from flat keyword arguments, each routed to the config that has the field.

        ``EnvConfig.from_kwargs(inflow=3000, bonus_cell=2, time_limit=300)`` sets
        ``scenario.inflow``, ``reward.bonus_cell`` and ``time_limit``.

        Args:
            variant: scenario variant the scenario starts from (default ``calibrated``);
                not allowed together with ``base``, whose scenario is the start.
            base: a config whose fields the keywords override.
            **kwargs: fields of EnvConfig, ScenarioConfig or RewardConfig.

        Raises:
            ConfigError: unknown keyword, invalid value, or both ``variant`` and ``base``.
        """
        if base is not None and variant is not None:
            raise ConfigError(f"variant={variant!r} and base= both given: the scenario starts "
                              "from base's; pass one of them")
        scen_names = {f.name for f in fields(ScenarioConfig)}
        rew_names = {f.name for f in fields(RewardConfig)}
        own_names = {f.name for f in fields(cls)}
        scen, rew, own = {}, {}, {}
        for key, value in kwargs.items():
            if key in ("scenario", "reward"):
                _normalise(key, _hints(cls)[key], value)  # a nested config, not a scalar
            if key in own_names:
                own[key] = value
            elif key in scen_names:
                scen[key] = value
            elif key in rew_names:
                rew[key] = value
            else:
                raise ConfigError(f"unknown environment parameter {key!r}; allowed: "
                                  f"{', '.join(sorted(own_names | scen_names | rew_names))}")
        if base is None:
            scenario = own.pop("scenario", None) or scenario_variant(variant or "calibrated")
            reward = own.pop("reward", None) or RewardConfig()
        else:
            scenario = own.pop("scenario", base.scenario)
            reward = own.pop("reward", base.reward)
        scenario = dataclasses.replace(scenario, **scen) if scen else scenario
        reward = dataclasses.replace(reward, **rew) if rew else reward
        if base is None:
            return cls(scenario=scenario, reward=reward, **own)
        return dataclasses.replace(base, scenario=scenario, reward=reward, **own)


# --------------------------------------------------------------------------------------
# Macroscopic model (Sec. 2, 4.2)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelConfig:
    """The PDE-ODE cell-transmission model and its Kalman filter (Sec. 2.2, 4.2)."""

    cells_per_segment: int = 2  # Sec. 4.2
    """Cells per parameter segment (8 segments of 100 m in the paper)."""
    V0: float = 15.0  # Sec. 4.2
    """Initial maximum speed V of every segment, m/s."""
    R0_per_lane: float = 20.0 / 3.0  # Sec. 4.2: 20 veh/cell on three lanes
    """Initial maximum density R per lane, veh/cell/lane (20 on three lanes, 2/3 of it on two)."""
    P0: float = 1.0  # Sec. 4.2
    """Initial covariance, ``P0 * I`` for each segment."""
    r: float = 1.0  # Sec. 2.2
    """Measurement noise of the speed observation."""
    upstream: str = "inflow"
    """Upstream boundary: ``inflow`` (the scenario's demand, limited by cell 1's supply) or
    ``zero_gradient`` (cell 1 receives the demand of a ghost cell equal to cell 1)."""
    downstream: str = "free"
    """Downstream boundary: ``free`` (the last cell discharges its demand)."""
    kalman_cells: str = "nonempty"
    """Which cells update their segment's parameters: ``nonempty`` cells only, or ``all``."""
    V_bounds: tuple[float, float] = (1.0, 30.0)
    """Clip of the estimated V after each update, m/s, to keep the model physical."""
    R_bounds: tuple[float, float] = (2.0, 60.0)
    """Clip of the estimated R after each update, veh/cell."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check_int("cells_per_segment", self.cells_per_segment, 1, 1000)
        _check("V0", self.V0, 0.0, 70.0, lo_open=True, unit="m/s")
        _check("R0_per_lane", self.R0_per_lane, 0.0, 100.0, lo_open=True, unit="veh/cell/lane")
        _check("P0", self.P0, 0.0, 1e6, lo_open=True)
        _check("r", self.r, 0.0, 1e6, lo_open=True)
        _check_choice("upstream", self.upstream, ("inflow", "zero_gradient"))
        _check_choice("downstream", self.downstream, ("free",))
        _check_choice("kalman_cells", self.kalman_cells, ("nonempty", "all"))
        for name in ("V_bounds", "R_bounds"):
            lo, hi = getattr(self, name)
            if not 0 < lo < hi:
                raise ConfigError(f"{name} must be (lo, hi) with 0 < lo < hi, got {(lo, hi)}")


# --------------------------------------------------------------------------------------
# Agents (Sec. 3.2, 4.2)
# --------------------------------------------------------------------------------------

PLANNING_MODELS = ("kalman", "untrained", "persistence", "replay")
"""Choices of ``AgentConfig.planning_model``."""


@dataclass(frozen=True)
class AgentConfig:
    """DQN and Dyna-Q hyperparameters (Sec. 4.2); the open ones are documented choices."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the Q network (ReLU); paper: open."""
    lr: float = 1e-4  # Sec. 4.2
    """Adam learning rate."""
    gamma: float = 0.99  # Sec. 4.2
    """Discount factor."""
    buffer_size: int = 300_000  # Sec. 4.2
    """Replay memory capacity; the oldest transition is replaced when full."""
    batch_size: int = 64  # Sec. 4.2
    """Minibatch size of every TD update, real or planned."""
    eps_start: float = 1.0
    """Initial exploration probability epsilon."""
    eps_end: float = 0.05  # Sec. 4.2: greedy probability rises to 0.95
    """Final exploration probability (greedy with probability 1 - eps_end)."""
    eps_decay_steps: int = 20_000  # Sec. 4.2
    """Steps over which epsilon falls linearly from ``eps_start`` to ``eps_end``."""
    target_update: int = 1_000
    """C: copy the Q network to the target network every C steps; paper: open."""
    learning_starts: int = 1_000
    """Real steps collected before the first update; paper: open."""
    train_freq: int = 1
    """Real steps between TD updates on real data (Algorithm 1: every step)."""
    planning_steps: int = 5
    """N: planning updates per real step for Dyna-Q (0 gives DQN); paper: open."""
    loss: str = "mse"
    """TD loss: ``mse`` (Algorithm 1's squared error) or ``huber``."""
    grad_clip: float = 10.0
    """Max gradient norm per update (0 disables)."""
    double_q: bool = False
    """Use the Double-DQN target (not in the paper; off by default)."""
    planning_model: str = field(default="kalman", metadata={"omit_if_default": True})
    """What Dyna-Q plans with (issue 13, docs/assumptions.md A21): ``kalman`` (the paper:
    the macroscopic model with Kalman-updated V and R), ``untrained`` (the same model with
    V and R fixed at their initial values), ``persistence`` (traffic unchanged, the platoon
    moved by its own kinematics) or ``replay`` (no model: each planning update is a TD
    update on another minibatch of real replayed transitions, i.e. DQN with N + 1 updates
    per real step). Left out of the JSON and the config hash at its default."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1
                                  for h in self.hidden):
            raise ConfigError(f"hidden must be a non-empty tuple of positive ints, got "
                              f"{self.hidden!r}")
        _check("lr", self.lr, 0.0, 1.0, lo_open=True)
        _check("gamma", self.gamma, 0.0, 1.0)
        _check_int("buffer_size", self.buffer_size, 1)
        _check_int("batch_size", self.batch_size, 1, self.buffer_size)
        _check("eps_start", self.eps_start, 0.0, 1.0)
        _check("eps_end", self.eps_end, 0.0, self.eps_start)
        _check_int("eps_decay_steps", self.eps_decay_steps, 1)
        _check_int("target_update", self.target_update, 1)
        _check_int("learning_starts", self.learning_starts, 0)
        _check_int("train_freq", self.train_freq, 1)
        _check_int("planning_steps", self.planning_steps, 0, 10_000)
        _check_choice("loss", self.loss, ("mse", "huber"))
        _check("grad_clip", self.grad_clip, 0.0, 1e9)
        _check_choice("planning_model", self.planning_model, PLANNING_MODELS)


# --------------------------------------------------------------------------------------
# Training runs
# --------------------------------------------------------------------------------------


ALGOS = ("dqn", "dyna", "sb3_dqn")
"""Training algorithms: ours (:mod:`replication.agents.dqn`, :mod:`replication.agents.dyna`)
and Stable-Baselines3's DQN as a peer (:mod:`replication.agents.peer`)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: (algorithm, environment, agent, seed, budget)."""

    algo: str = "dyna"
    """``dqn``, ``dyna`` (Dyna-Q with the macroscopic model) or ``sb3_dqn``
    (Stable-Baselines3's DQN with the same hyperparameters, a peer implementation)."""
    total_steps: int = 200_000  # Sec. 4.4
    """Real environment steps of the run."""
    seed: int = 0
    """The run's one seed: torch and the agent's numpy generator are seeded with it, and episode
    k calls ``env.reset(seed=seed * 100_003 + k)``, which draws the episode's warm-up state
    (SUMO seed ``scenario.seed + i``; SUMO's random generators are restored from that state)."""
    checkpoint_every: int = 10_000
    """Real steps between checkpoints."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment."""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """The agent."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """The macroscopic model (used by ``dyna``)."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check_choice("algo", self.algo, ALGOS)
        _check_int("total_steps", self.total_steps, 1)
        _check_int("seed", self.seed, 0, 2**31 - 1)
        _check_int("checkpoint_every", self.checkpoint_every, 1)


# --------------------------------------------------------------------------------------
# Evaluation of the road (issue 10)
# --------------------------------------------------------------------------------------

REFERENCE_CONTROLLERS = ("krauss", "random", "no_platoon", "max_accel", "speed_hold",
                         "stand_entry")
"""Controllers that need no learning: SUMO's Krauss car-following drives the platoon; a
seeded uniformly random policy; no platoon at all (removed when it enters the three-lane
section); constant maximum acceleration; holding ``hold_speed`` in the three-lane section,
then accelerating at the maximum; and standing just past the entry until the time limit
(``stand_entry``, issue 21: the strongest braking from the entry, then SUMO's car-following
after the timeout)."""
DEFAULT_REFERENCES = REFERENCE_CONTROLLERS[:5]
"""The references every evaluation drives by default (``stand_entry`` only in the trip-set
evaluation of the held-out states, :attr:`EvalConfig.trip_references`)."""


_ENTRY_MARGIN = 60.0
"""Seconds allowed for the platoon to reach the three-lane section after its departure
(the trip-set rollout must end before the demand does)."""


@dataclass(frozen=True)
class DropConfig:
    """How the capacity drop of a road is measured (issue 35; docs/calibration.md, "The
    capacity drop"; :mod:`replication.studies.capacity`).

    Every (road, demand, seed) is one run of the road with the platoon left to SUMO, from an
    empty road; minute by minute it records the flow past the lane drop and the mean speed in
    the densities of the three-lane section before it.
    """

    variants: tuple[str, ...] = ("paper", "calibrated", "capacity_drop")
    """Scenario variants (roads) measured, names of :data:`VARIANTS`."""
    demands: tuple[float, ...] = tuple(float(q) for q in range(2400, 4001, 100))
    """Demands, veh/h (all lanes); a fine grid around the roads' capacities."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """SUMO seeds per demand (each its own run)."""
    duration: float = 1800.0
    """Simulated seconds per run (from an empty road)."""
    start: float = 180.0
    """Seconds before measuring: the road fills from empty in about 70 s at 15 m/s."""
    queue_density: float = 8.0
    """Density (HDVs per 50 m cell, all lanes) above which a minute is queued, in any cell
    of the three-lane section (its minute mean): at the drop's capacity the cells hold
    3.5-5 vehicles, a standing queue 10-17."""
    breakdown_minutes: int = 3
    """Consecutive queued minutes that make a breakdown; its first minute is the onset."""
    pre_minutes: int = 5
    """Minutes before the onset over which the flow before breakdown is measured."""
    settle_minutes: int = 2
    """Minutes after the onset left out of the queue discharge (the queue forming)."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        if not isinstance(self.variants, tuple) or not self.variants:
            raise ConfigError(f"variants must be a non-empty tuple of variant names "
                              f"({', '.join(map(repr, VARIANTS))}), got {self.variants!r}")
        for v in self.variants:
            _check_choice("variants", v, tuple(VARIANTS))
        if not isinstance(self.demands, tuple) or not self.demands:
            raise ConfigError(f"demands must be a non-empty tuple of veh/h, got {self.demands!r}")
        for q in self.demands:
            _check("demands", q, 0.0, 20_000.0, lo_open=True, unit="veh/h")
        if not isinstance(self.seeds, tuple) or not self.seeds:
            raise ConfigError(f"seeds must be a non-empty tuple of integers, got {self.seeds!r}")
        for s in self.seeds:
            _check_int("seeds", s, 0, 2**31 - 1)
        _check("duration", self.duration, 600.0, 86_400.0, unit="s")
        _check("start", self.start, 0.0, self.duration - 600.0, unit="s")
        _check("queue_density", self.queue_density, 0.0, 100.0, lo_open=True,
               unit="veh/cell")
        _check_int("breakdown_minutes", self.breakdown_minutes, 1, 30)
        _check_int("pre_minutes", self.pre_minutes, 1, 30)
        _check_int("settle_minutes", self.settle_minutes, 0, 30)


@dataclass(frozen=True)
class EvalConfig:
    """How every controller is evaluated: the paper's episode measures and the whole road over
    a fixed window (docs/assumptions.md A17-A20)."""

    window: float = 600.0
    """Seconds SUMO runs from the platoon's entry into the three-lane section, whatever the
    platoon does (the episode may end earlier: the road is still measured); at least the
    longest episode, ``time_limit * dt``."""
    references: tuple[str, ...] = DEFAULT_REFERENCES
    """Reference controllers evaluated beside the trained policies (names of
    :data:`REFERENCE_CONTROLLERS`); ``krauss`` is the baseline of every comparison."""
    hold_speed: float = 8.0
    """Speed the ``speed_hold`` controller holds in the three-lane section, m/s."""
    sweep_inflows: tuple[float, ...] = (2800.0, 3000.0, 3200.0, 3600.0)
    """Demands of the controllability sweep, veh/h (every controller, ``sweep_states`` each)."""
    sweep_states: int = 16
    """Held-out warm-up states per demand of the sweep (the first ones of the evaluation)."""
    standing_speed: float = 0.5
    """The platoon stands when its speed is below this, m/s."""
    confidence: float = 0.95
    """Confidence level of every paired bootstrap interval."""
    long_windows: tuple[float, ...] = field(default=(900.0, 1200.0),
                                            metadata={"omit_if_default": True})
    """Longer windows of the road's measures, s (issue 21), each a multiple of ``dt`` and at
    least ``window``: read from one longer rollout per controller and held-out state whose
    first ``window`` seconds are exactly the window's (``()``: none)."""
    trip_cap: float = field(default=1500.0, metadata={"omit_if_default": True})
    """The longest that rollout runs for the fixed trip set (every vehicle loaded during the
    window, followed until it leaves the road), s from the platoon's entry; at least the
    longest window. Trips not finished by then are counted (``trip_unfinished``)."""
    trip_references: tuple[str, ...] = field(default=("stand_entry",),
                                             metadata={"omit_if_default": True})
    """References driven in the trip-set evaluation beside those of ``references``."""

    def __post_init__(self) -> None:
        _normalise_all(self)
        _check("window", self.window, 1.0, 86_400.0, unit="s")
        if not isinstance(self.references, tuple) or not self.references:
            raise ConfigError(f"references must be a non-empty tuple of names, got "
                              f"{self.references!r}")
        for name in self.references:
            _check_choice("references", name, REFERENCE_CONTROLLERS)
        twice = sorted({n for n in self.references if self.references.count(n) > 1})
        if twice:
            raise ConfigError(f"references must name each controller once, got "
                              f"{', '.join(map(repr, twice))} more than once in "
                              f"{list(self.references)!r}")
        if "krauss" not in self.references:
            raise ConfigError("references must contain 'krauss' (the baseline of every "
                              f"comparison), got {self.references!r}")
        _check("hold_speed", self.hold_speed, 0.0, 70.0, lo_open=True, unit="m/s")
        if not isinstance(self.sweep_inflows, tuple):
            raise ConfigError(f"sweep_inflows must be a tuple, got {self.sweep_inflows!r}")
        for q in self.sweep_inflows:
            _check("sweep_inflows", q, 0.0, 20_000.0, unit="veh/h")
        _check_int("sweep_states", self.sweep_states, 2, 10_000)
        _check("standing_speed", self.standing_speed, 0.0, 70.0, unit="m/s")
        _check("confidence", self.confidence, 0.5, 1.0, hi_open=True)
        if not isinstance(self.long_windows, tuple):
            raise ConfigError(f"long_windows must be a tuple, got {self.long_windows!r}")
        for w in self.long_windows:
            _check("long_windows", w, self.window, 86_400.0, unit="s (at least window)")
        if list(self.long_windows) != sorted(set(self.long_windows)):
            raise ConfigError(f"long_windows must be increasing without repeats, got "
                              f"{list(self.long_windows)!r}")
        longest = max((self.window, *self.long_windows))
        _check("trip_cap", self.trip_cap, longest, 86_400.0,
               unit="s (at least the longest window)")
        if not isinstance(self.trip_references, tuple):
            raise ConfigError(f"trip_references must be a tuple, got {self.trip_references!r}")
        for name in self.trip_references:
            _check_choice("trip_references", name, REFERENCE_CONTROLLERS)

    def check_env(self, env: EnvConfig, n_states: int) -> None:
        """Raise :class:`ConfigError` unless the window covers the longest episode of ``env``,
        ``hold_speed`` is reachable and there are at least 2 states (before any simulation).

        Args:
            env: the environment evaluated.
            n_states: number of held-out warm-up states.
        """
        longest = env.time_limit * env.scenario.dt
        if self.window < longest:
            raise ConfigError(f"window must be >= the longest episode, time_limit * dt = "
                              f"{longest:g} s, got {self.window:g} s")
        if self.hold_speed > env.scenario.speed_limit:
            raise ConfigError(f"hold_speed must be in (0, {env.scenario.speed_limit:g}] m/s "
                              f"(the speed limit), got {self.hold_speed:g}")
        if isinstance(n_states, bool) or not isinstance(n_states, int) or n_states < 2:
            raise ConfigError(f"eval_states (the number of held-out evaluation states) must be "
                              f">= 2 for paired intervals, got {n_states!r}")


    def check_trips(self, env: EnvConfig) -> None:
        """Raise :class:`ConfigError` unless the trip-set rollout (issue 21) can run on
        ``env``: ``long_windows`` and ``trip_cap`` multiples of ``dt``, and the cap before the
        scenario's demand ends (before any simulation)."""
        dt = env.scenario.dt
        for name, values in (("long_windows", self.long_windows), ("trip_cap", (self.trip_cap,))):
            for w in values:
                if abs(w / dt - round(w / dt)) > 1e-9:
                    raise ConfigError(f"{name} must be a multiple of dt = {dt:g} s, got {w:g}")
        most = self.trip_cap_limit(env)
        if self.trip_cap > most:
            raise ConfigError(f"trip_cap must be in [{max((self.window, *self.long_windows)):g}, "
                              f"{most:g}] s (the scenario's demand ends "
                              f"{most + _ENTRY_MARGIN:g} s after the platoon departs), got "
                              f"{self.trip_cap:g}")

    @staticmethod
    def trip_cap_limit(env: EnvConfig) -> float:
        """The longest trip-set rollout ``env``'s demand allows, s from the platoon's entry."""
        # the demand runs until replication.sim.scenario.sim_end_time = control_start_time +
        # 3 time_limit + 600; the platoon departs at control_start_time and enters soon after
        return 3.0 * env.time_limit + 600.0 - _ENTRY_MARGIN


# --------------------------------------------------------------------------------------
# Serialisation
# --------------------------------------------------------------------------------------


def _drop_omitted_defaults(cfg: Any, data: dict[str, Any]) -> None:
    """Remove from ``data`` (``asdict(cfg)``) every field declared with
    ``metadata={"omit_if_default": True}`` whose value is its default, recursively.

    Fields added after runs were committed are declared so: at their default the JSON, and
    so :func:`config_hash` and every run folder's name, stay what they were before the
    field existed; :func:`from_dict` fills a missing field with its default.
    """
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if f.metadata.get("omit_if_default") and value == f.default:
            data.pop(f.name, None)
        elif dataclasses.is_dataclass(value) and isinstance(data.get(f.name), dict):
            _drop_omitted_defaults(value, data[f.name])


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain-dict form of a config dataclass (tuples become lists); dicts pass.

    Fields declared ``omit_if_default`` are left out while at their default
    (:func:`_drop_omitted_defaults`)."""
    if dataclasses.is_dataclass(cfg):
        data = dataclasses.asdict(cfg)
        _drop_omitted_defaults(cfg, data)
    else:
        data = cfg
    return json.loads(json.dumps(data))


def to_json(cfg: Any) -> str:
    """Canonical JSON of a config (sorted keys), the form saved beside every result."""
    return json.dumps(to_dict(cfg), sort_keys=True, indent=2)


def _construct(cls: type[T], values: dict[str, Any]) -> T:
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = set(values) - set(known)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {sorted(unknown)}; allowed: "
                          f"{', '.join(sorted(known))}")
    return cls(**values)


_NESTED: dict[tuple[str, str], type] = {
    ("EnvConfig", "scenario"): ScenarioConfig,
    ("EnvConfig", "reward"): RewardConfig,
    ("TrainConfig", "env"): EnvConfig,
    ("TrainConfig", "agent"): AgentConfig,
    ("TrainConfig", "model"): ModelConfig,
}


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Inverse of :func:`to_dict`: rebuild (and so re-validate) a config dataclass.

    Lists become tuples only in tuple fields; every value is type-checked (a JSON ``"false"``
    is no bool, a number is no nested config).
    """
    if not isinstance(data, dict):
        raise ConfigError(f"a {cls.__name__} must be a JSON object (a dict), got "
                          f"{_shown(data)}")
    values: dict[str, Any] = {}
    for key, value in data.items():
        sub = _NESTED.get((cls.__name__, key))
        if sub is not None and isinstance(value, dict):
            values[key] = from_dict(sub, value)
        else:
            values[key] = value
    return _construct(cls, values)


def field_owner(name: str) -> type:
    """The config class a flat environment or agent field name belongs to.

    EnvConfig's own fields first, then ScenarioConfig, RewardConfig and AgentConfig (the
    routing of :meth:`EnvConfig.from_kwargs`, plus the agent's fields).

    Raises:
        ConfigError: a name that is no field of any of them.
    """
    for cls in (EnvConfig, ScenarioConfig, RewardConfig, AgentConfig):
        if name in {f.name for f in fields(cls)}:
            return cls
    allowed = sorted({f.name for c in (EnvConfig, ScenarioConfig, RewardConfig, AgentConfig)
                      for f in fields(c)})
    raise ConfigError(f"unknown parameter {name!r}; allowed: {', '.join(allowed)}")


_HASHES: dict[int, tuple[Any, str]] = {}
"""Full hashes of frozen config objects seen in this process, by ``id`` (the object is kept
beside its hash, so an ``id`` is never reused while its entry lives)."""


def config_hash(cfg: Any, length: int = 12) -> str:
    """Short stable hash of a config's canonical JSON, for cache and run folder names.

    A frozen dataclass (every config here) is hashed once per object and process: the
    evaluation asks for the same configs' hashes thousands of times."""
    frozen = dataclasses.is_dataclass(cfg) and not isinstance(cfg, type) and \
        cfg.__dataclass_params__.frozen
    hit = _HASHES.get(id(cfg)) if frozen else None
    if hit is not None and hit[0] is cfg:
        return hit[1][:length]
    full = hashlib.sha256(to_json(cfg).encode()).hexdigest()
    if frozen:
        if len(_HASHES) >= 4096:
            _HASHES.clear()
        _HASHES[id(cfg)] = (cfg, full)
    return full[:length]
