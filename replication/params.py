"""The one way user input becomes a config: command-line values, overrides, notebook parameters.

Every entrance (``--set``/``--agent`` on the command line, ``gymnasium.make`` keywords,
papermill parameters, config JSON) ends in the config dataclasses of
:mod:`replication.config`, which check each field's type and range
(:func:`replication.config.normalise_field`). This module only turns text into values and
routes flat names; it never guesses a type the field does not have:

- a command-line value is JSON where it parses (``3000``, ``1.5``, ``true``, ``[64, 64]``,
  ``"free"``), Python's ``True``/``False``/``None`` spelled as such, and otherwise the text
  itself (``free``): ``double_q=False`` is the bool False, ``double_q=no`` is refused;
- a notebook's first code cell calls :func:`check_notebook_parameters`, which refuses a
  parameter the notebook does not declare (a misspelt name would otherwise run the default
  study) and a declared one of the wrong type.
"""

from __future__ import annotations

import ast
import json
import numbers
from typing import Any

from replication.config import (
    AgentConfig,
    ConfigError,
    EnvConfig,
    EvalConfig,
    RewardConfig,
    ScenarioConfig,
    field_owner,
    from_dict,
    normalise_field,
)

__all__ = ["parse_value", "parse_sets", "normalise_overrides", "split_evaluation",
           "EVAL_NAMES", "env_config", "agent_config", "NOTEBOOK_PARAMETERS",
           "check_notebook_parameters", "check_replay_memory"]


def parse_value(text: str) -> Any:
    """A command-line value: JSON if it parses, ``True``/``False``/``None``, else the text."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    return {"True": True, "False": False, "None": None}.get(text, text)


def parse_sets(items: list[str], flag: str = "--set") -> dict[str, Any]:
    """``["inflow=3000", "depart_lane=free"]`` -> ``{"inflow": 3000, "depart_lane": "free"}``.

    Raises:
        ConfigError: an item without ``=``, an empty key, or a key given twice.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{flag} takes KEY=VALUE, got {item!r}")
        if key in out:
            raise ConfigError(f"{flag} {key} is given twice ({out[key]!r} and "
                              f"{parse_value(value)!r}); give it once")
        out[key] = parse_value(value)
    return out


_ENV_CLASSES = (EnvConfig, ScenarioConfig, RewardConfig)


def normalise_overrides(overrides: dict[str, Any] | None, kind: str) -> dict[str, Any]:
    """Each override value checked and normalised for its field (``kind``: env or agent).

    ``{"inflow": 3300}`` -> ``{"inflow": 3300.0}``: the same study whichever way its
    numbers are written.

    Raises:
        ConfigError: not a dict, an unknown name, or a value of the wrong type.
    """
    if overrides is None:
        return {}
    if not isinstance(overrides, dict):
        raise ConfigError(f"{kind}_overrides must be a dict of field names to values, got "
                          f"{overrides!r} (type {type(overrides).__name__})")
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ConfigError(f"{kind}_overrides keys must be field names, got {key!r}")
        if kind == "agent":
            if key not in AgentConfig.__dataclass_fields__:
                raise ConfigError(f"unknown agent parameter {key!r}; allowed: "
                                  f"{', '.join(sorted(AgentConfig.__dataclass_fields__))}")
            out[key] = normalise_field(AgentConfig, key, value)
            continue
        owner = field_owner(key)
        if owner not in _ENV_CLASSES:
            raise ConfigError(f"{key!r} is an agent parameter, not an environment one "
                              f"(use --agent {key}=...)")
        out[key] = normalise_field(owner, key, value)
    return out


EVAL_NAMES = frozenset(f for f in EvalConfig.__dataclass_fields__) | {"eval_states"}
"""Names that travel with ``--set`` / ``env_overrides`` but set the evaluation: the fields of
:class:`EvalConfig` and ``eval_states`` (the number of held-out states)."""


_NAME_LISTS = frozenset({"references", "trip_references"})
"""Evaluation settings that are lists of names: one name given alone is a list of one."""


def split_evaluation(overrides: dict[str, Any] | None
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """``env_overrides`` split into environment fields and evaluation settings, the latter
    checked and normalised (``window``, ``references``, ... as :class:`EvalConfig` fields;
    ``eval_states`` an integer >= 2; one name alone is a list of one in ``references`` and
    ``trip_references``).

    Raises:
        ConfigError: an evaluation setting of the wrong type or out of range.
    """
    if not isinstance(overrides, dict):
        return overrides, {}  # type: ignore[return-value]  (normalise_overrides names it)
    env = {k: v for k, v in overrides.items() if k not in EVAL_NAMES}
    ev: dict[str, Any] = {}
    for key in sorted(set(overrides) & EVAL_NAMES):
        value = overrides[key]
        if key == "eval_states":
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or \
                    not 2 <= int(value) <= 10_000:
                raise ConfigError(f"eval_states (the number of held-out evaluation states) "
                                  f"must be >= 2 for paired intervals and <= 10000 (the "
                                  f"warm-up states' range), an integer, got {value!r}")
            ev[key] = int(value)
        else:
            if key in _NAME_LISTS and isinstance(value, str):
                value = [value]  # one name is a list of one (``--set references=krauss``)
            ev[key] = normalise_field(EvalConfig, key, value)
    if any(k != "eval_states" for k in ev):  # the fields together (references' own checks)
        EvalConfig(**{k: v for k, v in ev.items() if k != "eval_states"})
    return env, ev


def check_replay_memory(buffer_size: int, obs_dim: int, total_steps: int | None = None
                        ) -> None:
    """Refuse a replay memory the machine cannot hold, before anything trains.

    The memory is allocated for ``buffer_size`` transitions (lazily: untouched rows cost
    nothing) and fills up to ``min(buffer_size, total_steps)`` of them; each takes
    ``8 * obs_dim + 16`` bytes (:class:`replication.agents.dqn.ReplayBuffer`).

    Raises:
        ConfigError: the allocation exceeds the machine's memory and swap, or the rows it
            fills exceed its memory (named with both sizes).
    """
    row = replay_row_bytes(obs_dim)
    total, swap = _memory_bytes()
    if total is None:
        return
    reserve = int(buffer_size) * row
    fill = min(int(buffer_size), int(total_steps)) * row if total_steps else reserve
    if reserve > total + (swap or 0) or fill > total:
        raise ConfigError(f"buffer_size={buffer_size} needs {_gib(max(reserve, fill))} of "
                          f"memory for the replay memory ({row} bytes per transition); this "
                          f"machine has {_gib(total)} (and {_gib(swap or 0)} swap): choose "
                          f"--agent buffer_size=... of at most "
                          f"{max(1, total // row // 2)}")


def replay_row_bytes(obs_dim: int) -> int:
    """Bytes of one replay transition (:class:`replication.agents.dqn.ReplayBuffer`: two float32
    observations, the action, the reward and the done flag)."""
    return 8 * int(obs_dim) + 16


def _meminfo() -> dict[str, int] | None:
    """/proc/meminfo in bytes by field (None where it cannot be read)."""
    try:
        with open("/proc/meminfo") as fh:
            return {line.split(":")[0]: int(line.split()[1]) * 1024 for line in fh
                    if line.split()[1:2] and line.split()[1].isdigit()}
    except (OSError, ValueError, IndexError):
        return None


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (None where there is none)."""
    return (_meminfo() or {}).get("MemAvailable")


def _memory_bytes() -> tuple[int | None, int | None]:
    """(physical memory, swap) in bytes, from /proc/meminfo (None where unknown)."""
    info = _meminfo()
    if info is not None:
        return info.get("MemTotal"), info.get("SwapTotal")
    import os

    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), None
    except (ValueError, OSError, AttributeError):
        return None, None


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB"


def env_config(variant: str = "calibrated", overrides: dict[str, Any] | None = None
               ) -> EnvConfig:
    """The environment of ``variant`` with flat field ``overrides`` (``variant`` may be one)."""
    fields = dict(overrides or {})
    return EnvConfig.from_kwargs(variant=fields.pop("variant", variant), **fields)


def agent_config(overrides: dict[str, Any] | None = None) -> AgentConfig:
    """An :class:`AgentConfig` from field overrides, with named errors for unknown fields."""
    return from_dict(AgentConfig, dict(overrides or {}))


# --------------------------------------------------------------------------------------
# Notebook parameters (papermill)
# --------------------------------------------------------------------------------------


def _optional(kind: type | tuple[type, ...]):
    def check(value: Any) -> bool:
        return value is None or (isinstance(value, kind) and not isinstance(value, bool))
    return check


def _number_or_none(value: Any) -> bool:
    return value is None or (isinstance(value, numbers.Real) and not isinstance(value, bool)
                             and value >= 0)


NOTEBOOK_PARAMETERS: dict[str, tuple[Any, str]] = {
    "profile": (lambda v: isinstance(v, str), "a profile name (quick, short, paper)"),
    "env_overrides": (lambda v: isinstance(v, dict), "a dict of environment fields"),
    "agent_overrides": (lambda v: isinstance(v, dict), "a dict of agent fields"),
    "n_workers": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                  "an integer >= 1"),
    "backend": (lambda v: v in ("process", "ray"), "'process' or 'ray'"),
    "ray_address": (_optional(str), "None or an address HOST:PORT"),
    "wall_time_s": (_number_or_none, "None or a number of seconds >= 0"),
    "report_out": (_optional(str), "None or a file path"),
}
"""Every notebook parameter: (check, what is allowed)."""


def _injected_names(namespace: dict[str, Any]) -> list[str]:
    """Names assigned by papermill's injected-parameters cell(s), in order.

    papermill inserts a cell that starts with ``# Parameters`` after the ``parameters``
    cell; IPython keeps every executed cell's source in ``In``.
    """
    names: list[str] = []
    for src in namespace.get("In", []) or []:
        if not isinstance(src, str) or not src.lstrip().startswith("# Parameters"):
            continue
        try:
            tree = ast.parse(src)
        except SyntaxError:
            continue
        for node in tree.body:
            targets = node.targets if isinstance(node, ast.Assign) else []
            names += [t.id for t in targets if isinstance(t, ast.Name)]
    return names


def check_notebook_parameters(namespace: dict[str, Any], *declared: str) -> None:
    """Refuse unknown or mistyped papermill parameters (call it in a notebook's first cell).

    Args:
        namespace: the notebook's ``globals()``.
        *declared: the parameters of the notebook's ``parameters`` cell.

    Raises:
        ConfigError: a parameter papermill injected that the notebook does not declare (a
            misspelling), or a declared one of the wrong type.
    """
    unknown = [n for n in _injected_names(namespace) if n not in declared]
    if unknown:
        raise ConfigError(f"unknown notebook parameter(s) {', '.join(map(repr, unknown))}; "
                          f"this notebook takes: {', '.join(declared)}")
    for name in declared:
        check, allowed = NOTEBOOK_PARAMETERS[name]
        if name in namespace and not check(namespace[name]):
            value = namespace[name]
            raise ConfigError(f"notebook parameter {name} must be {allowed}, got {value!r} "
                              f"(type {type(value).__name__})")
    for kind in ("env", "agent"):
        if f"{kind}_overrides" in declared and f"{kind}_overrides" in namespace:
            overrides = namespace[f"{kind}_overrides"]
            if kind == "env":  # the evaluation's settings travel with them (--set window=900)
                overrides = split_evaluation(overrides)[0]
            normalise_overrides(overrides, kind)
