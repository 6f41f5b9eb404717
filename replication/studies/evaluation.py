"""Evaluation of every controller on the same held-out states: the paper's episode measures
(Sec. 4.4, Figs. 5-6) and what the whole road experiences over a fixed window.

Every controller (the Krauss baseline, the references that need no learning, and each
trained run's greedy policy) drives the platoon from the same warm-up states, so the traffic
at the start is the same and every comparison is paired. Each episode is recorded over a
fixed window from the platoon's entry (:func:`replication.sim.rollout.window_rollout`): the steps
of the episode are exactly those of :func:`replication.sim.rollout.rollout`, and SUMO runs on
until the window ends. The recording is saved under
``data/evaluation/<env config hash>/<stem>-w<window>-ep<i>.npz`` (a verified binary
recording, :func:`replication.sim.rollout.write_recording`) with the controller's identity in
its columns (``controller``, ``method``, ``algo``, ``seed``, ``run_dir``); a rerun reuses what
is intact and simulates again what is missing or damaged. The windows to simulate are spread
over ``workers`` processes (one SUMO each; default: every core, ``REPLICATION_WORKERS``
overrides it); every table is the same to the byte as from one process.

Why one module of about 1,000 lines: the controllers, the recordings' keys and folders, the
parallel simulation and the measures drawn from a recording change together (a recording's
key must name everything its measures depend on); the paired intervals are apart
(:mod:`replication.studies.intervals`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import (
    FUEL_MODES,
    EnvConfig,
    EvalConfig,
    config_hash,
    env_flag,
    to_json,
)
from replication.core.reward import REWARD_KEYS, step_fuel
from replication.core.state import StateLayout
from replication.io import atomic_write_text
from replication.sim.rollout import (
    RECORDING_SUFFIX,
    TRIP_KEYS,
    RecordingError,
    episode_rows,
    read_recording,
    record_missing,
    recording_ok,
    states_from_table,
    window_rollout,
    write_recording,
)
from replication.sim.scenario import data_dir
from replication.studies.baseline import krauss_config
from replication.studies.calibration import congestion_stats
from replication.studies.intervals import (
    _bootstrap,
    _mean_difference,
    _reduction_of_means,
    reduction_intervals,
)

__all__ = ["Controller", "reference_controllers", "trained_controllers", "make_policy",
           "record_controller", "evaluate", "episode_metrics", "summarise", "fuel_reduction",
           "reduction_intervals", "random_policy", "speed_hold_policy", "NETWORK_MEASURES",
           "RANDOM", "BASELINE", "STAND_ENTRY", "BACKLOG_MEASURES", "Aggregates",
           "episode_steps", "record_windows", "load_window", "default_workers", "recording_path",
           "recording_key", "full_traces", "UNREAD_COLUMNS", "PolicyError", "checked_policy",
           "stand_entry_policy", "idle_rate", "idling_fuel_L", "backlog_fuel_L", "road_totals",
           "trips_recording_path", "trips_recording_key", "GREEDY_RULE"]

Policy = Callable[[np.ndarray], int]

BASELINE = "krauss"
"""The controller every other one is compared with (SUMO's car-following, Sec. 4.4)."""
RANDOM = "random"
"""Controller name of the uniformly random policy (how hard is it not to time out?)."""
STAND_ENTRY = "stand_entry"
"""Controller name of the "stand at the entry" rule (:func:`stand_entry_policy`)."""

NETWORK_MEASURES = ("tts_vehh", "fuel_all_L", "fuel_hdv_L", "kv_window_L", "discharged")
"""Per-episode measures of the whole road over the window (see :func:`episode_metrics`)."""
BACKLOG_MEASURES = ("fuel_all_backlog_L",)
"""Network measures added by issue 21 (SUMO's fuel plus the idling of the insertion backlog),
compared with Krauss like :data:`NETWORK_MEASURES`; their columns come after every older one
so the older columns of a table stay where they were."""
PAIRED_DIFFERENCES = ("fuel_rate_mean", "share_congested", "peak_density",
                      "window_share_congested", "stand_two")
"""Measures compared with Krauss as the mean of the paired differences (``<col>_diff``)."""


@dataclass(frozen=True)
class Controller:
    """Who drives the platoon in an evaluation episode.

    Attributes:
        name: the ``controller`` column (``krauss``, ``max_accel``, ``dyna-seed0``, ...).
        method: what is compared across seeds (``krauss``, ``dyna``, ...).
        kind: ``krauss`` (SUMO drives), ``policy`` (the policy commands) or ``removed``
            (no platoon: taken off the road at its entry).
        stem: file name stem of its recordings; a trained run's is its run folder's name,
            which carries the hash of its training config, so that policies of two profiles
            never share recordings.
        algo: ``dqn`` or ``dyna`` for a trained policy, else empty.
        seed: the training seed of a trained policy, else -1.
        run_dir: the trained run's folder relative to the data folder (``runs/dqn-seed0-<hash>``:
            the same in every clone), else empty; :attr:`run_path` is where it is.
        policy: an arbitrary ``obs -> action`` callable that drives it (a controller
            evaluated with :func:`replication.pipeline.benchmark.evaluate_controller`); it is
            recorded in the calling process, each action checked (:func:`checked_policy`).
            Not part of the identity, the equality or the recordings' key.
    """

    name: str
    method: str
    kind: str
    stem: str
    algo: str = ""
    seed: int = -1
    run_dir: str = ""
    policy: Policy | None = field(default=None, compare=False, repr=False)

    @property
    def run_path(self) -> Path:
        """The trained run's folder on this machine."""
        path = Path(self.run_dir)
        return path if path.is_absolute() else data_dir() / path

    def identity(self) -> dict[str, Any]:
        """The identity columns written into every recording."""
        return {"controller": self.name, "method": self.method, "algo": self.algo,
                "seed": self.seed, "run_dir": self.run_dir}


def reference_controllers(ev: EvalConfig) -> list[Controller]:
    """The controllers of ``ev.references`` (Krauss first)."""
    kinds = {"krauss": "krauss", "no_platoon": "removed"}
    names = [BASELINE] + [r for r in ev.references if r != BASELINE]
    return [Controller(name=r, method=r, kind=kinds.get(r, "policy"), stem=r) for r in names]


def trained_controllers(runs: dict[str, Path]) -> list[Controller]:
    """One controller per finished run; algorithm and seed come from its ``config.json``."""
    out = []
    root = data_dir().resolve()
    for name, run_dir in runs.items():
        spec = json.loads((Path(run_dir) / "config.json").read_text())
        full = Path(run_dir).resolve()
        rel = full.relative_to(root) if full.is_relative_to(root) else full
        out.append(Controller(name=name, method=spec["algo"], kind="policy",
                              stem=Path(run_dir).name, algo=spec["algo"],
                              seed=int(spec["seed"]), run_dir=str(rel)))
    return out


def random_policy(n_actions: int, seed: int) -> Policy:
    """A policy that ignores the observation and draws actions uniformly, seeded.

    Args:
        n_actions: size of the discrete action space.
        seed: seed of its own numpy generator.
    """
    rng = np.random.default_rng(seed)
    return lambda obs: int(rng.integers(n_actions))


def speed_hold_policy(cfg: EnvConfig, hold_speed: float) -> Policy:
    """Hold ``hold_speed`` in the three-lane section, then accelerate at the maximum.

    The action is the integer acceleration closest to ``(target - v_p) / dt``, clipped to
    ``[a_min, a_max]``.
    """
    sc = cfg.scenario

    def policy(obs: np.ndarray) -> int:
        target = hold_speed if obs[0] < sc.bottleneck_position else sc.speed_limit
        a = int(np.clip(np.round((target - float(obs[1])) / sc.dt), cfg.a_min, cfg.a_max))
        return a - cfg.a_min

    return policy


def stand_entry_policy(cfg: EnvConfig) -> Policy:
    """Stand just past the entry until the time limit (issue 21's "stand at the entry" rule):
    always the strongest deceleration, action 0 (``a_min``; a commanded speed never goes below
    0), so the platoon brakes to a stop within ``v^2 / (2 |a_min|)`` of its entry and stands;
    after the timeout the window hands it back to SUMO's car-following."""
    del cfg  # action 0 is a_min in every action table (EnvConfig.action_to_accel)
    return lambda obs: 0


def make_policy(ctrl: Controller, cfg: EnvConfig, ev: EvalConfig, episode: int,
                loaded: dict[str, Policy] | None = None) -> Policy | None:
    """The policy ``ctrl`` drives episode ``episode`` with (``None`` under Krauss or with no
    platoon). ``loaded`` caches trained policies between episodes."""
    if ctrl.kind != "policy":
        return None
    if ctrl.policy is not None:
        return checked_policy(ctrl.policy, ctrl.name, episode, cfg.n_actions)
    if ctrl.name == RANDOM:
        return random_policy(cfg.n_actions, 7919 + episode)  # each episode on its own
    if ctrl.name == "max_accel":
        return lambda obs: cfg.n_actions - 1
    if ctrl.name == "speed_hold":
        return speed_hold_policy(cfg, ev.hold_speed)
    if ctrl.name == STAND_ENTRY:
        return stand_entry_policy(cfg)
    from replication.training.train import load_policy

    cache = loaded if loaded is not None else {}
    policy_file = ctrl.run_path / "policy.pt"
    stamp = policy_file.stat().st_mtime_ns if policy_file.exists() else 0
    key = f"{ctrl.run_path.resolve()}@{stamp}"  # the file loaded, not the name
    if key not in cache:
        cache[key] = load_policy(ctrl.run_path)
    return cache[key]


class PolicyError(ValueError):
    """A controller's policy raised, or returned something that is not an action."""


def checked_policy(policy: Policy, name: str, episode: int, n_actions: int) -> Policy:
    """``policy`` with every action checked: an integer in ``[0, n_actions)`` (a Python or
    numpy integer, or an array or float holding exactly one such value).

    The policy is a guest: anything it raises (``SystemExit`` too; only Ctrl-C passes) is a
    :class:`PolicyError`, and a call that steps, closes or reloads the evaluator's SUMO (the
    simulation's time or vehicle counts differ after the call:
    :func:`replication.sim.sumo_sim.simulation_mark`) is refused, so every recorded window
    is the evaluator's simulation.

    Raises:
        PolicyError: naming the controller, the held-out state and the step, if the policy
            raises, exits, moves the simulation or returns NaN, a non-integer, several values
            or an action out of range (docs/benchmark.md, "Actions").
    """
    from replication.sim.sumo_sim import simulation_mark

    step = [0]

    def where() -> str:
        return f"controller {name!r} on held-out state {episode}, step {step[0]}"

    def run(obs: np.ndarray) -> int:
        step[0] += 1
        before = simulation_mark()
        try:
            out = policy(obs)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - SystemExit too: a guest ends nothing
            text = " ".join(str(exc).split())
            raise PolicyError(f"{where()}: the policy raised {type(exc).__name__}: {text}"
                              ) from exc
        after = simulation_mark()
        if after != before:
            raise PolicyError(
                f"{where()}: the policy changed the evaluator's SUMO during its call "
                f"(simulation time, vehicles on the road, expected: {before} before, {after} "
                f"after; None: closed); a policy must not step, close or reload the "
                f"simulation, only map the observation to an action (docs/benchmark.md)")
        return _as_action(out, n_actions, where)

    return run


def _as_action(out: Any, n_actions: int, where: Callable[[], str]) -> int:
    allowed = f"an integer in [0, {n_actions - 1}] (docs/benchmark.md)"
    try:
        arr = np.asarray(out)
    except Exception:  # noqa: BLE001 - anything that is no number
        arr = np.asarray(None, dtype=object)
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        raise PolicyError(f"{where()}: the policy returned {out!r}, not {allowed}")
    value = arr.reshape(()).item()
    if isinstance(value, float):
        if not np.isfinite(value):
            raise PolicyError(f"{where()}: the policy returned {value}, not {allowed}")
        if value != int(value):
            raise PolicyError(f"{where()}: the policy returned {value!r}, not {allowed}")
    action = int(value)
    if not 0 <= action < n_actions:
        raise PolicyError(f"{where()}: the policy returned action {action}, not {allowed}")
    return action


def _as_agent(cfg: EnvConfig) -> EnvConfig:
    """``cfg`` with the platoon under the agent's control (``cfg`` itself when it is: the
    same object keeps its config hash cached, :func:`replication.config.config_hash`)."""
    return cfg if cfg.platoon_control == "agent" else dataclasses.replace(
        cfg, platoon_control="agent")


def _folder(cfg: EnvConfig, root: Path | None) -> Path:
    root = Path(root) if root is not None else data_dir() / "evaluation"
    cfg = _as_agent(cfg)
    return root / f"{cfg.scenario.variant}-{config_hash(cfg)}"


def recording_path(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig,
                   root: Path | None = None) -> Path:
    """Where the window of ``ctrl`` on warm-up state ``episode`` is recorded."""
    return _folder(cfg, root) / f"{ctrl.stem}-w{ev.window:g}-ep{episode}{RECORDING_SUFFIX}"


UNREAD_COLUMNS = ("action", "speed_cmd")
"""Per-step columns of :func:`replication.sim.rollout.window_rollout` that no table, figure or
test reads from a window recording: left out unless :func:`full_traces`."""


def full_traces() -> bool:
    """Whether window recordings keep every per-step column (``REPLICATION_FULL_TRACES=1``);
    by default :data:`UNREAD_COLUMNS` are left out. The choice is part of the recording's
    key, so switching it simulates the windows again.

    Raises:
        ConfigError: a value other than 0/1/true/false/yes/no or empty
            (:func:`replication.config.env_flag`).
    """
    return env_flag("REPLICATION_FULL_TRACES")


GREEDY_RULE = "portable: float64, near-ties by the fixed-order reference"
"""How a saved greedy policy picks its action (:func:`replication.agents.dqn.portable_greedy`,
docs/assumptions.md A-30), part of the key of every recording a policy drove: recordings
made by float32 inference (before it) are simulated again."""


def recording_key(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig
                  ) -> dict[str, Any]:
    """What a window recording is of (checked on every read): the environment's config hash,
    the controller, the state, the window and whether it holds the full trace; for a
    controller that commands the platoon, the greedy rule (:data:`GREEDY_RULE`)."""
    env = _as_agent(cfg)
    key = {"env": config_hash(env), "stem": ctrl.stem, "kind": ctrl.kind,
           "controller": ctrl.name, "episode": int(episode), "window": float(ev.window),
           "full": full_traces()}
    if ctrl.kind == "policy":
        key["greedy"] = GREEDY_RULE
    return key


def _check_episodes(cfg: EnvConfig, episodes: Sequence[int]) -> None:
    for i in episodes:
        if not 0 <= i < cfg.n_warmup_states:
            raise ValueError(f"episodes must be warm-up indices in [0, {cfg.n_warmup_states - 1}]"
                             f", got {i}")


def record_controller(cfg: EnvConfig, ctrl: Controller, episodes: Sequence[int],
                      ev: EvalConfig, root: Path | None = None, keep_open: bool = False,
                      trips: bool = False) -> list[Path]:
    """Record ``ctrl`` on the warm-up states ``episodes`` over the window, in this process,
    reusing intact recordings (missing or damaged ones are simulated again).

    With ``trips`` the recordings are the longer ones of the trip-set evaluation (issue 21,
    :func:`trips_recording_path`): one rollout of the longest of ``ev.long_windows``, run on
    until every vehicle loaded during ``ev.window`` has left the road or ``ev.trip_cap``;
    its first ``ev.window`` seconds are written as the ordinary window recording too (when
    that one is missing), the same to the byte as a rollout of the window alone. After those
    seconds the cells are not read unless :func:`full_traces` (no table reads them there:
    the trip set's measures are the network's and the trip set's columns), so the state
    columns are NaN there.

    Returns:
        One recording path per episode (columns: the identity of :meth:`Controller.identity`,
        ``episode``, then those of :func:`replication.sim.rollout.window_rollout`; with
        ``trips`` also :data:`replication.sim.rollout.TRIP_KEYS`).
    """
    from replication.sim.env import PlatoonEnv

    _check_episodes(cfg, episodes)
    folder = _folder(cfg, root)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "config.json").exists():
        atomic_write_text(folder / "config.json", to_json(cfg))
    env_cfg = krauss_config(cfg) if ctrl.kind == "krauss" else dataclasses.replace(
        cfg, platoon_control="agent")
    steps = round(ev.window / cfg.scenario.dt)
    horizon, cap = _trip_steps(cfg, ev)

    def record(env: PlatoonEnv, i: int) -> pd.DataFrame:
        policy = make_policy(ctrl, cfg, ev, i, _LOADED)
        if trips:
            df = window_rollout(env, policy, horizon, i, seed=i,
                                remove_platoon=ctrl.kind == "removed", trips=(steps, cap),
                                observe_until=None if full_traces() else steps)
        else:
            df = window_rollout(env, policy, steps, i, seed=i,
                                remove_platoon=ctrl.kind == "removed")
        if not full_traces():
            df = df.drop(columns=list(UNREAD_COLUMNS))
        for k, (col, value) in enumerate({**ctrl.identity(), "episode": i}.items()):
            df.insert(k, col, value)
        if trips:  # the window is the rollout's first steps: written too if missing
            path, key = recording_path(cfg, ctrl, i, ev, root), recording_key(cfg, ctrl, i, ev)
            if not recording_ok(path, key):
                write_recording(df.iloc[:steps + 1].drop(columns=list(TRIP_KEYS))
                                .reset_index(drop=True), path, key)
        return df

    if trips:
        return record_missing(env_cfg, episodes,
                              lambda i: trips_recording_path(cfg, ctrl, i, ev, root), record,
                              lambda i: trips_recording_key(cfg, ctrl, i, ev), keep_open)
    return record_missing(env_cfg, episodes, lambda i: recording_path(cfg, ctrl, i, ev, root),
                          record, lambda i: recording_key(cfg, ctrl, i, ev), keep_open)


def _trip_steps(cfg: EnvConfig, ev: EvalConfig) -> tuple[int, int]:
    """Steps of the trip-set rollout: at least (the longest window), at most (the cap)."""
    dt = cfg.scenario.dt
    return round(max((ev.window, *ev.long_windows)) / dt), round(ev.trip_cap / dt)


def trips_recording_path(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig,
                         root: Path | None = None) -> Path:
    """Where the trip-set rollout of ``ctrl`` on warm-up state ``episode`` is recorded
    (beside the windows; ``-trips<longest window>-cap<cap>`` in its name)."""
    longest = max((ev.window, *ev.long_windows))
    return _folder(cfg, root) / (f"{ctrl.stem}-w{ev.window:g}-trips{longest:g}-cap"
                                 f"{ev.trip_cap:g}-ep{episode}{RECORDING_SUFFIX}")


def trips_recording_key(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig
                        ) -> dict[str, Any]:
    """The key of a trip-set recording: the window's (:func:`recording_key`) plus its kind,
    longest window and cap, so that no window recording is ever read as one, nor the
    reverse."""
    return {**recording_key(cfg, ctrl, episode, ev), "recording": "trips",
            "long_windows": [float(w) for w in ev.long_windows],
            "trip_cap": float(ev.trip_cap)}


_LOADED: dict[str, Policy] = {}
"""Trained policies loaded in this process, by run folder (reused between windows)."""


def load_window(cfg: EnvConfig, ctrl: Controller, episode: int, ev: EvalConfig,
                root: Path | None = None) -> pd.DataFrame:
    """The verified recording of one window (simulated now if missing or damaged)."""
    path = recording_path(cfg, ctrl, episode, ev, root)
    key = recording_key(cfg, ctrl, episode, ev)
    if path.is_file():
        try:
            return read_recording(path, key)
        except RecordingError:
            pass  # damaged: simulated again below
    record_controller(cfg, ctrl, [episode], ev, root)
    return read_recording(path, key)


def default_workers() -> int:
    """Processes for the evaluation's windows: ``REPLICATION_WORKERS`` if set, else the
    cores this process may use."""
    env = os.environ.get("REPLICATION_WORKERS")
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"REPLICATION_WORKERS must be an integer >= 1, got {env!r}")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _in_data(data: tuple[str, str] | None) -> None:
    """A worker uses the data folder and trace option of the task's caller (they may have
    changed since the worker started: :func:`replication.sim.scenario.data_root`)."""
    if data is not None:
        os.environ["REPLICATION_DATA"], os.environ["REPLICATION_FULL_TRACES"] = data


def _warm_task(cfg: EnvConfig, i: int, data: tuple[str, str] | None) -> None:
    """Worker: make warm-up state ``i`` of ``cfg``'s scenario (if missing)."""
    from replication.sim.env import PlatoonEnv

    _in_data(data)
    PlatoonEnv(cfg).warmup_state(i)


def _window_task(cfg: EnvConfig, ctrl: Controller, i: int, ev: EvalConfig,
                 root: str | None, data: tuple[str, str] | None, trips: bool = False) -> None:
    """Worker: record one window, keeping the process's SUMO open between tasks."""
    _in_data(data)
    record_controller(cfg, ctrl, [i], ev, Path(root) if root is not None else None,
                      keep_open=True, trips=trips)


def _worker_init() -> None:
    """A worker leaves Ctrl-C to its parent (which stops the pool; a window being recorded
    is finished or not written at all) and ends when its parent dies, whatever the signal
    (:func:`replication.procs.guard_worker`). Torch runs on one thread: the policy loader
    sets it (:func:`replication.agents.dqn.load_greedy_policy`)."""
    from replication.procs import guard_worker

    guard_worker()


_MIN_PARALLEL = 4
"""Fewer windows than this are recorded in this process unless ``workers`` is given."""
_POOL: dict[int, Any] = {}
_ATEXIT: list[bool] = []


def _pool(n: int):
    """This process's pool of ``n`` worker processes (spawned once, reused by every call:
    the workers keep their SUMO and loaded policies; shut down at exit)."""
    import atexit
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = _POOL.get(n)
    if pool is not None and not getattr(pool, "_broken", False):
        return pool
    for old in _POOL.values():
        old.shutdown(wait=False, cancel_futures=True)
    _POOL.clear()
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init)
    if not _ATEXIT:
        atexit.register(_shutdown_pools)
        _ATEXIT.append(True)
    _POOL[n] = pool
    return pool


def _shutdown_pools() -> None:
    for pool in list(_POOL.values()):
        pool.shutdown(wait=True, cancel_futures=True)
    _POOL.clear()


def record_windows(tasks: Sequence[tuple[EnvConfig, Controller, int]], ev: EvalConfig,
                   root: Path | None = None, workers: int | None = None,
                   label: str = "evaluation", trips: bool = False) -> int:
    """Record every (environment, controller, warm-up state) window that is missing or
    damaged, spread over ``workers`` processes (one SUMO each; default
    :func:`default_workers`); first the warm-up states they need, once per scenario and
    state, then the windows. Progress goes to standard error.

    Every window is a function of its warm-up state, seed and controller alone, so which
    process records it does not change a number (``tests/test_evaluation.py`` compares a
    parallel run with a serial one). ``trips``: the trip-set rollouts instead
    (:func:`record_controller`).

    Returns:
        How many windows were simulated.
    """
    from concurrent.futures import as_completed

    for cfg, _, i in tasks:
        _check_episodes(cfg, [i])
    path_of, key_of = ((trips_recording_path, trips_recording_key) if trips
                       else (recording_path, recording_key))
    unique: dict[Path, tuple[EnvConfig, Controller, int]] = {}
    for cfg, c, i in tasks:  # a run in two studies is one window
        unique.setdefault(path_of(cfg, c, i, ev, root), (cfg, c, i))
    todo = [(cfg, c, i) for path, (cfg, c, i) in unique.items()
            if not recording_ok(path, key_of(cfg, c, i, ev))]
    if not todo:
        return 0
    n = max(1, min(workers if workers is not None else default_workers(), len(todo)))
    if workers is None and len(todo) < _MIN_PARALLEL:
        n = 1  # starting the workers would cost more than it saves
    if n == 1:
        with _bar(label, len(todo)) as bar:
            for cfg, c, i in todo:
                record_controller(cfg, c, [i], ev, root, trips=trips)
                bar.update()
        return len(todo)
    from replication.sim.scenario import data_dir

    warm: dict[tuple[str, int], tuple[EnvConfig, int]] = {}
    for cfg, _, i in todo:
        warm.setdefault((config_hash(cfg.scenario), i), (cfg, i))
    root_s = str(root) if root is not None else None
    data = (str(data_dir().resolve()), "1" if full_traces() else "")
    pool = _pool(n)
    print(f"{label}: {len(todo)} windows to simulate over {n} processes (first the warm-up "
          f"states they need)", file=sys.stderr, flush=True)
    for f in as_completed([pool.submit(_warm_task, cfg, i, data) for cfg, i in warm.values()]):
        f.result()
    futures = [pool.submit(_window_task, cfg, c, i, ev, root_s, data, trips)
               for cfg, c, i in todo]
    with _bar(label, len(todo)) as bar:
        for f in as_completed(futures):
            f.result()
            bar.update()
    return len(todo)


def _bar(label: str, total: int) -> Any:
    """A tqdm progress bar of simulated windows (on stderr; a notebook shows it in the cell,
    a log gets at most a line a few seconds)."""
    # text (not tqdm.auto's widget), so an executed notebook keeps the final state
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="window", file=sys.stderr, mininterval=5.0,
                dynamic_ncols=True)


def episode_metrics(df: pd.DataFrame, cfg: EnvConfig, ev: EvalConfig,
                    threshold: float = 10.0) -> dict[str, Any]:
    """The measures of one recorded episode (one window).

    The paper's measures come from the episode's steps only (as in Sec. 4.4), the network
    measures from every step of the window.

    Args:
        df: one recording of :func:`record_controller`.
        cfg: the environment (geometry, reward's fuel mode).
        ev: the evaluation (standing speed).
        threshold: congestion threshold, veh/cell.

    Returns:
        The identity columns and ``episode``; the paper's: reward and its components, fuel (L,
        k(v) per step, the reward's fuel mode), fuel_<mode> under each fuel mode, steps,
        travel_time (s), arrived, timed_out, share_congested (share of the episode's states
        with some cell above ``threshold``), peak_density, peak_cell, max_cell_share,
        congested_cells, stand_three / stand_two (episode steps with the platoon below
        ``ev.standing_speed`` with its front before / past the lane drop); the road's over the
        window: tts_vehh (total time spent by human-driven vehicles, those waiting to be
        inserted included, veh h), tts_road_vehh (on the road only), pending_mean,
        discharged (vehicles that crossed the lane drop), fuel_hdv_L, fuel_platoon_L,
        fuel_all_L (SUMO's emission model), kv_window_L (k(v) summed over the window),
        window_share_congested; last (issue 21) fuel_backlog_L (the insertion backlog at SUMO's
        idling rate) and fuel_all_backlog_L (fuel_all_L plus it: the fuel a controller cannot
        lower by keeping vehicles off the road).
    """
    first = df.iloc[0]
    out: dict[str, Any] = {k: first[k] for k in ("controller", "method", "algo", "seed",
                                                 "run_dir", "episode")}
    out["episode"], out["seed"] = int(out["episode"]), int(out["seed"])
    if df["in_episode"].astype(bool).any():
        out.update(_paper_measures(episode_rows(df), cfg, ev, threshold))
    else:  # no platoon: no episode
        out.update({"steps": 0, "arrived": False, "timed_out": False})
    out.update(_window_measures(df, cfg, threshold))
    out.update(_backlog_measures(df, cfg, out["fuel_all_L"]))
    return out


_IDLE: dict[str, float] = {}


def idle_rate(cfg: EnvConfig) -> float:
    """SUMO's idling fuel rate of the human-driven vehicles, ml/s
    (:func:`replication.sim.sumo_sim.idle_fuel_rate_ml_s` on ``cfg``'s scenario, once per
    process and scenario)."""
    key = config_hash(cfg.scenario)
    if key not in _IDLE:
        from replication.sim.scenario import build_scenario
        from replication.sim.sumo_sim import idle_fuel_rate_ml_s

        _IDLE[key] = idle_fuel_rate_ml_s(build_scenario(cfg.scenario, cfg.time_limit))
    return _IDLE[key]


def idling_fuel_L(vehicle_seconds: float, rate_ml_s: float) -> float:
    """Fuel (L) that ``vehicle_seconds`` of idling burn at ``rate_ml_s`` (ml/s): the one
    formula of the backlog's fuel, for the evaluation (:func:`backlog_fuel_L`) and the
    limit's search (:func:`replication.studies.limit.corrected_fuel`)."""
    return float(vehicle_seconds) * float(rate_ml_s) / 1000.0


def backlog_fuel_L(n_pending: np.ndarray, cfg: EnvConfig) -> float:
    """Fuel charged to the insertion backlog: SUMO's idling rate per waiting vehicle-second,
    L (``n_pending``: vehicles waiting after each step, shape (T,))."""
    vehicle_seconds = float(np.sum(n_pending, dtype=np.float64)) * cfg.scenario.dt
    return idling_fuel_L(vehicle_seconds, idle_rate(cfg))


def _backlog_measures(df: pd.DataFrame, cfg: EnvConfig, fuel_all_L: float
                      ) -> dict[str, float]:
    """Issue 21's corrected network fuel over the window: ``fuel_backlog_L`` (the vehicles
    waiting to be inserted, at SUMO's idling rate, :func:`idle_rate`) and
    ``fuel_all_backlog_L`` (``fuel_all_L``, the window's :func:`road_totals`, plus it)."""
    backlog = backlog_fuel_L(df.loc[df["step"] > 0, "n_pending"].to_numpy(), cfg)
    return {"fuel_backlog_L": backlog, "fuel_all_backlog_L": fuel_all_L + backlog}


def _paper_measures(ep: pd.DataFrame, cfg: EnvConfig, ev: EvalConfig, threshold: float
                    ) -> dict[str, Any]:
    """The paper's measures of one episode (state 0 and its steps)."""
    sc = cfg.scenario
    n = sc.n_cells
    body = ep[ep["step"] > 0]
    st = congestion_stats(ep[StateLayout(n).rho_columns()].to_numpy(), threshold)
    states = states_from_table(body, n)
    slow = body["v_p"].to_numpy() < ev.standing_speed
    past = body["x_p"].to_numpy() >= sc.bottleneck_position
    return {**{f"fuel_{m}": float(step_fuel(states, m, sc.dt).sum()) for m in FUEL_MODES},
            "reward": float(body["reward"].sum()),
            **{k: float(body[k].sum()) for k in REWARD_KEYS},
            "fuel": float(body["fuel"].sum()), "steps": int(body["step"].max()),
            "travel_time": float(ep["time"].max() - ep["time"].min()),
            "arrived": bool(body["terminated"].astype(bool).any()),
            "timed_out": bool(body["truncated"].astype(bool).any()),
            "share_congested": st["any_share"], "peak_density": st["peak"],
            "peak_cell": st["peak_cell"], "max_cell_share": st["max_share"],
            "congested_cells": " ".join(map(str, st["congested_cells"])),
            "stand_three": int((slow & ~past).sum()), "stand_two": int((slow & past).sum())}


def road_totals(df: pd.DataFrame, cfg: EnvConfig) -> dict[str, Any]:
    """The road's totals over a recording (every step after the reset): ``tts_vehh``
    (human-driven vehicles on the road and waiting to be inserted, veh h), ``tts_road_vehh``,
    ``pending_mean``, ``discharged`` (vehicles past the lane drop), ``fuel_hdv_L``,
    ``fuel_platoon_L`` and ``fuel_all_L`` (SUMO's emission model). The window's measures
    (:func:`episode_metrics`) and every longer window's (:mod:`replication.studies.trips`,
    on a recording's first steps) are these."""
    win = df[df["step"] > 0]
    hours = cfg.scenario.dt / 3600.0
    fuel_hdv = float(win["fuel_hdv"].sum()) / 1000.0
    fuel_p = float(win["fuel_platoon"].sum()) / 1000.0
    return {"tts_vehh": float((win["n_hdv"] + win["n_pending"]).sum()) * hours,
            "tts_road_vehh": float(win["n_hdv"].sum()) * hours,
            "pending_mean": float(win["n_pending"].mean()),
            "discharged": int(win["arrived_hdv"].sum() + df["n_hdv_drop"].iloc[-1]
                              - df["n_hdv_drop"].iloc[0]),
            "fuel_hdv_L": fuel_hdv, "fuel_platoon_L": fuel_p, "fuel_all_L": fuel_hdv + fuel_p}


def _window_measures(df: pd.DataFrame, cfg: EnvConfig, threshold: float) -> dict[str, Any]:
    """The road's measures over the whole window (every step after the reset)."""
    sc = cfg.scenario
    n = sc.n_cells
    win = df[df["step"] > 0]
    rho = win[StateLayout(n).rho_columns()].to_numpy()
    return {**road_totals(df, cfg),
            "kv_window_L": float(step_fuel(states_from_table(win, n), cfg.reward.fuel_mode,
                                           sc.dt).sum()),
            "window_share_congested": float((rho > threshold).any(axis=1).mean()),
            "window_steps": len(win)}


def evaluate(cfg: EnvConfig, controllers: Iterable[Controller], episodes: Sequence[int],
             ev: EvalConfig, root: Path | None = None,
             on_episode: Callable[[Controller, pd.DataFrame], None] | None = None,
             workers: int | None = None) -> pd.DataFrame:
    """Record (or reuse) every controller on ``episodes`` and return one row per episode.

    Args:
        cfg: the environment (held-out warm-up states).
        controllers: who drives.
        episodes: warm-up state indices, the same for every controller (paired).
        ev: the evaluation settings.
        root: output root (default ``data/evaluation``).
        on_episode: called with each recording as it is read (figures' aggregates), so the
            recordings need not all be held in memory.
        workers: processes for the windows to simulate (:func:`record_windows`).

    Returns:
        :func:`episode_metrics` rows, with ``inflow`` (the demand, veh/h).
    """
    ev.check_env(cfg, len(episodes))
    controllers = list(controllers)
    _check_episodes(cfg, episodes)
    record_windows([(cfg, c, i) for c in controllers for i in episodes], ev, root, workers)
    rows = []
    for ctrl in controllers:
        for i in episodes:
            df = load_window(cfg, ctrl, i, ev, root)
            # the identity of the controller evaluated now (a recording made in another clone
            # or before a move may carry another path)
            row = {**episode_metrics(df, cfg, ev), **ctrl.identity(),
                   "inflow": cfg.scenario.inflow}
            late = [c for c in _LATE_COLUMNS if c in row]  # issue 21's after the older ones
            rows.append({**{k: v for k, v in row.items() if k not in late},
                         **{k: row[k] for k in late}})
            if on_episode is not None:
                on_episode(ctrl, df)
    return pd.DataFrame(rows)


def fuel_reduction(metrics: pd.DataFrame, baseline: str = BASELINE) -> pd.DataFrame:
    """Fuel reduction of every controller against ``baseline`` on the same episodes, in %.

    Returns:
        ``metrics`` with columns ``fuel_baseline`` and ``fuel_reduction_pct``
        (``100 * (baseline - fuel) / baseline``), ``reduction_pct_<mode>`` for the fuel
        under each ``fuel_mode``, ``<measure>_baseline`` for every network measure, and the
        decomposition of the fuel difference (:func:`_decompose`).
    """
    out = metrics.copy()
    keys = ["inflow", "episode"] if "inflow" in metrics else ["episode"]
    idx = pd.MultiIndex.from_frame(out[keys]) if len(keys) > 1 else out["episode"]

    def paired(col: str, frame: pd.DataFrame = metrics) -> np.ndarray:
        """The baseline's ``col`` on each row's episode (``frame``: where ``col`` is)."""
        base = frame[frame["controller"] == baseline].set_index(keys)
        return base[col].reindex(idx).to_numpy() if col in base else np.full(len(out), np.nan)

    if "fuel" in metrics:
        out["fuel_baseline"] = paired("fuel")
        out["fuel_reduction_pct"] = (100.0 * (out["fuel_baseline"] - out["fuel"])
                                     / out["fuel_baseline"])
        if "steps" in metrics:
            out["steps_baseline"] = paired("steps")
            out = _decompose(out)
    for mode in FUEL_MODES:
        col = f"fuel_{mode}"
        if col in metrics:
            b = paired(col)
            out[f"reduction_pct_{mode}"] = 100.0 * (b - out[col]) / b
    for col in (*NETWORK_MEASURES, *PAIRED_DIFFERENCES, *BACKLOG_MEASURES):
        if col in out:  # fuel_rate_mean exists only after the decomposition above
            out[f"{col}_baseline"] = paired(col, out)
    return _issue21_last(out)


_LATE_COLUMNS = ("fuel_backlog_L", "fuel_all_backlog_L", "fuel_all_backlog_L_baseline")
"""Columns of issue 21, written after every older one (a committed table gains them at its
end; the older columns stay byte for byte what they were)."""


def _issue21_last(df: pd.DataFrame) -> pd.DataFrame:
    late = [c for c in _LATE_COLUMNS if c in df]
    return df[[c for c in df.columns if c not in late] + late] if late else df


def _decompose(m: pd.DataFrame) -> pd.DataFrame:
    """Episode fuel = steps x mean rate: split each episode's fuel difference from the
    baseline, ``F - F_b = (S - S_b) * r_b + S * (r - r_b)``, into ``dfuel_length`` (the
    episode's length at the baseline's rate; timeouts included) and ``dfuel_rate`` (the
    rate's difference over this episode's steps), in L; they add up to ``dfuel``."""
    S, Sb = m["steps"].astype(float), m["steps_baseline"].astype(float)
    r = m["fuel"] / S.where(S > 0)
    rb = m["fuel_baseline"] / Sb.where(Sb > 0)
    m["fuel_rate_mean"] = r
    m["dfuel"] = m["fuel"] - m["fuel_baseline"]
    m["dfuel_length"] = (S - Sb) * rb
    m["dfuel_rate"] = S * (r - rb)
    m.loc[m["fuel"].isna() | m["fuel_baseline"].isna(), "dfuel_length"] = np.nan
    return m


def summarise(metrics: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """Mean, standard deviation and median over episodes (and seeds) per method.

    The spread covers both training seeds and evaluation episodes. Against Krauss, each with
    a paired bootstrap interval (``_ci_low`` / ``_ci_high``): the fuel reduction in two
    definitions (A16), ``fuel_reduction_of_means_pct`` (``100 * (1 - mean fuel / mean
    Krauss fuel)``, the arithmetic of the paper's 10.11 %) and ``fuel_reduction_pct_mean``
    (the mean of each episode's own reduction); ``<measure>_reduction_pct`` of every network
    measure (positive: less than under Krauss); ``discharged_diff`` (vehicles, mean of the
    paired differences); and the mean fuel difference split into ``dfuel_length`` and
    ``dfuel_rate`` (L, :func:`_decompose`).
    """
    m = metrics if "fuel_baseline" in metrics else fuel_reduction(metrics)
    m = m.copy()
    cols = [c for c in ["reward", "fuel", "fuel_reduction_pct", "travel_time", "steps",
                        "share_congested", "peak_density", "timed_out", "stand_three",
                        "stand_two", "dfuel", "dfuel_length", "dfuel_rate", "fuel_rate_mean",
                        *NETWORK_MEASURES, "tts_road_vehh", "pending_mean", "fuel_platoon_L",
                        "window_share_congested"] if c in m]
    cols += [c for c in m.columns if c.startswith("reduction_pct_")
             or (c.startswith("fuel_") and c[5:] in FUEL_MODES)]
    m["timed_out"] = m["timed_out"].astype(float)
    agg = m.groupby("method")[cols].agg(["mean", "std", "median"])
    agg.columns = [f"{a}_{b}" for a, b in agg.columns]
    agg["n"] = m.groupby("method").size()
    for method, g in m.groupby("method"):
        for key, value in _intervals(g, confidence).items():
            agg.loc[method, key] = value
    # issue 21's columns after every older one (a committed table gains columns at its end)
    extra = [c for c in BACKLOG_MEASURES if c in m]
    if extra:
        more = m.groupby("method")[extra].agg(["mean", "std", "median"])
        more.columns = [f"{a}_{b}" for a, b in more.columns]
        agg = agg.join(more)
        for method, g in m.groupby("method"):
            for key, value in _intervals(g, confidence, BACKLOG_MEASURES).items():
                agg.loc[method, key] = value
    return agg.reset_index()


def _intervals(g: pd.DataFrame, confidence: float,
               only: tuple[str, ...] | None = None) -> dict[str, float]:
    """Every paired comparison of one method's episodes with Krauss's, with its interval
    (``only``: just the reductions of these network measures)."""
    out: dict[str, float] = {}

    def put(key: str, v: float, lo: float, hi: float) -> None:
        out[key], out[f"{key}_ci_low"], out[f"{key}_ci_high"] = v, lo, hi

    if only is not None:
        for col in only:
            if f"{col}_baseline" in g:
                x, b = g[col].to_numpy(dtype=float), g[f"{col}_baseline"].to_numpy(dtype=float)
                put(f"{col}_reduction_pct", *_bootstrap(_reduction_of_means, x, b, confidence, 0))
        return out

    if "fuel_baseline" in g and g["fuel"].notna().all() and len(g):
        iv = reduction_intervals(g["fuel"].to_numpy(), g["fuel_baseline"].to_numpy(),
                                 confidence)
        out["fuel_reduction_of_means_pct"] = iv["of_means"]
        for end in ("low", "high"):
            out[f"fuel_reduction_of_means_pct_ci_{end}"] = iv[f"of_means_ci_{end}"]
            out[f"fuel_reduction_pct_ci_{end}"] = iv[f"mean_of_ci_{end}"]
        for part in ("dfuel", "dfuel_length", "dfuel_rate"):
            if part in g:
                x = g[part].to_numpy(dtype=float)
                _, lo, hi = _bootstrap(_mean_difference, x, np.zeros_like(x), confidence, 0)
                out[f"{part}_ci_low"], out[f"{part}_ci_high"] = lo, hi
    for col in PAIRED_DIFFERENCES:
        if f"{col}_baseline" not in g or g[col].isna().any():
            continue
        x, b = g[col].to_numpy(dtype=float), g[f"{col}_baseline"].to_numpy(dtype=float)
        if not np.isnan(b).any():
            put(f"{col}_diff", *_bootstrap(_mean_difference, x, b, confidence, 0))
    for col in NETWORK_MEASURES:
        if f"{col}_baseline" not in g:
            continue
        x, b = g[col].to_numpy(dtype=float), g[f"{col}_baseline"].to_numpy(dtype=float)
        if col == "discharged":
            put("discharged_diff", *_bootstrap(_mean_difference, x, b, confidence, 0))
        else:
            put(f"{col}_reduction_pct", *_bootstrap(_reduction_of_means, x, b, confidence, 0))
    return out


class Aggregates:
    """Per-step means over every recorded episode of a method, for Figs. 5 and 6.

    Feed it each recording through :func:`evaluate`'s ``on_episode``; it keeps running sums,
    not the recordings.
    """

    def __init__(self, n_cells: int) -> None:
        self.n = n_cells
        self._rate: dict[tuple[str, int], list[float]] = {}
        self._rho: dict[str, np.ndarray] = {}
        self._rho_count: dict[str, int] = {}
        self._net: dict[tuple[str, int], list[float]] = {}

    def add(self, ctrl: Controller, df: pd.DataFrame) -> None:
        """Add one recording of ``ctrl``."""
        body = df[df["in_episode"].astype(bool)]
        for step, fuel in zip(body["step"].to_numpy(), body["fuel"].to_numpy(), strict=True):
            acc = self._rate.setdefault((ctrl.method, int(step)), [0.0, 0.0, 0])
            acc[0] += fuel
            acc[1] += fuel * fuel
            acc[2] += 1
        for step, fuel in zip(df["step"].to_numpy(), df["fuel_hdv"].to_numpy(), strict=True):
            acc = self._net.setdefault((ctrl.method, int(step)), [0.0, 0])
            acc[0] += fuel
            acc[1] += 1
        rho = df[StateLayout(self.n).rho_columns()].to_numpy(dtype=float)
        if ctrl.method in self._rho:  # every recording of an evaluation has the same window
            self._rho[ctrl.method] += rho
        else:
            self._rho[ctrl.method] = rho.copy()
            self._rho_count[ctrl.method] = 0
        self._rho_count[ctrl.method] += 1

    def fuel_rate(self) -> pd.DataFrame:
        """Columns method, step, mean, std, count (k(v) per episode step, L/s; Fig. 5) and
        hdv_mean (SUMO fuel of all human-driven vehicles per window step, L/s)."""
        rows = []
        for (method, step), (s, s2, c) in sorted(self._rate.items()):
            var = max(s2 / c - (s / c) ** 2, 0.0) * c / (c - 1) if c > 1 else float("nan")
            rows.append({"method": method, "step": step, "mean": s / c, "std": var ** 0.5,
                         "count": c})
        rate = pd.DataFrame(rows, columns=["method", "step", "mean", "std", "count"])
        net = pd.DataFrame([{"method": m, "step": k, "hdv_mean": s / c / 1000.0}
                            for (m, k), (s, c) in sorted(self._net.items())])
        return net.merge(rate, on=["method", "step"], how="left") if len(net) else rate

    def density(self) -> pd.DataFrame:
        """Mean density per method, window step and cell (Fig. 6 over all episodes)."""
        frames = []
        for method, total in sorted(self._rho.items()):
            mean = total / self._rho_count[method]
            df = pd.DataFrame(mean, columns=StateLayout(self.n).rho_columns())
            df.insert(0, "step", np.arange(len(df)))
            df.insert(0, "method", method)
            frames.append(df)
        return pd.concat(frames, ignore_index=True)


def episode_steps(cfg: EnvConfig, ctrl: Controller, episodes: Sequence[int],
                  ev: EvalConfig | None = None, root: Path | None = None) -> pd.DataFrame:
    """The paper's episodes of ``ctrl``: state 0 and the episode's steps of its window
    recordings (recorded now if missing), in the layout of :func:`replication.sim.rollout.rollout`
    with the identity columns and ``episode``.

    Args:
        cfg: the environment (held-out states for an evaluation).
        ctrl: who drives.
        episodes: warm-up state indices.
        ev: the evaluation settings (default :class:`EvalConfig`).
        root: output root of the recordings.
    """
    ev = ev or EvalConfig()
    record_windows([(cfg, ctrl, i) for i in episodes], ev, root)
    return pd.concat([episode_rows(load_window(cfg, ctrl, i, ev, root)) for i in episodes],
                     ignore_index=True)
