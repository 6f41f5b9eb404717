"""Run one episode of the platoon environment and record every step as a table.

Recordings (``.npz``, :func:`write_recording`) are binary and columnar: every column in
the narrowest dtype that holds its values exactly (the observation's float32 values as
float32, counts as int32), the columns stored alike stacked into one array, constant
identity columns once, and a manifest (``__meta__``: columns, kinds, where each is stored,
rows, the recording's key and the SHA-256 of the arrays) that :func:`read_recording`
checks. A truncated, edited, empty or swapped recording (another key), one that does not
decode (a flipped bit in its compressed data: zlib, zip or npy errors) and a folder in its
place are never used: :func:`record_missing` says so once on stderr and simulates it again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import sys
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import EnvConfig
from replication.core.reward import REWARD_KEYS
from replication.core.state import StateLayout
from replication.io import atomic_path, atomic_to_csv
from replication.sim.env import PlatoonEnv

__all__ = ["rollout", "record_episodes", "record_missing", "state_columns", "states_from_table",
           "window_rollout", "episode_rows", "NETWORK_KEYS", "TRIP_KEYS", "RECORDING_SUFFIX",
           "RecordingError", "write_recording", "read_recording", "recording_ok", "shared_env",
           "close_shared_env"]

RECORDING_SUFFIX = ".npz"
"""File suffix of a binary recording (:func:`write_recording`)."""
_FORMAT = 2
"""2: columns stored alike stacked into one array (issue 24); 1 (one array per column) is
refused, and so simulated again."""

NETWORK_KEYS = ("n_hdv", "n_pending", "fuel_hdv", "fuel_platoon", "arrived_hdv", "n_hdv_drop")
"""Columns of :func:`window_rollout` from :class:`replication.sim.sumo_sim.NetworkMeasures`."""

TRIP_KEYS = ("trip_loaded", "trip_pending", "trip_road", "trip_fuel", "trip_arrived")
"""Columns of :func:`window_rollout` with ``trips`` (the fixed trip set, issue 21), from
:class:`replication.sim.sumo_sim.TripMeasures` (``loaded``, ``n_pending``, ``n_road``,
``fuel``, ``arrived``)."""

Policy = Callable[[np.ndarray], int]


def state_columns(n_cells: int) -> list[str]:
    """Column names of the state vector: x_p, v_p, rho_1..rho_n, vbar_1..vbar_n."""
    return StateLayout(n_cells).columns()


def states_from_table(df: pd.DataFrame, n_cells: int) -> np.ndarray:
    """The states of a rollout table as an array of shape (T + 1, 2 + 2n)."""
    return df[state_columns(n_cells)].to_numpy(dtype=np.float64)


def _step_row(k: int, obs: np.ndarray, action: int, r: float, term: bool, trunc: bool,
              info: dict[str, Any], cols: list[str]) -> dict[str, Any]:
    """The table row of episode step ``k``: the state after it and what the step gave."""
    return {"step": k, "time": info["time"], **dict(zip(cols, obs.tolist(), strict=True)),
            "action": action, "accel": info["accel"], "speed_cmd": info["speed_cmd"],
            "reward": r, **{key: info[key] for key in REWARD_KEYS}, "fuel": info["fuel"],
            "terminated": term, "truncated": trunc}


def rollout(env: PlatoonEnv, policy: Policy | None = None, seed: int | None = None,
            warmup_index: int | None = None,
            on_step: Callable[[np.ndarray, int, np.ndarray, dict[str, Any]], None] | None = None,
            ) -> pd.DataFrame:
    """Run one episode and return one row per state.

    Args:
        env: the environment (``platoon_control="krauss"`` ignores the policy).
        policy: observation -> action index; ``None`` sends action 0 (used under Krauss).
        seed: seed passed to ``reset``.
        warmup_index: warm-up state to start from (drawn from the seed if None).
        on_step: called as ``on_step(obs, action, next_obs, info)`` after every step.

    Returns:
        Row 0 is the initial state (step 0, no reward); row k the state after step k with
        the reward components, fuel, action and commanded acceleration of that step.
        Columns: step, time, the state (:func:`state_columns`), action, accel, speed_cmd,
        reward, r_fc, r_bonus, r_ot, r_acc, fuel, terminated, truncated.
    """
    options = {"warmup_index": warmup_index} if warmup_index is not None else None
    obs, info = env.reset(seed=seed, options=options)
    n = env.config.scenario.n_cells
    cols = state_columns(n)
    rows: list[dict[str, Any]] = [{"step": 0, "time": info["time"],
                                   **dict(zip(cols, obs.tolist(), strict=True))}]
    done = False
    k = 0
    while not done:
        action = 0 if policy is None else int(policy(obs))
        nxt, r, term, trunc, info = env.step(action)
        if on_step is not None:
            on_step(obs, action, nxt, info)
        k += 1
        rows.append(_step_row(k, nxt, action, r, term, trunc, info, cols))
        obs = nxt
        done = term or trunc
    return pd.DataFrame(rows)


class RecordingError(ValueError):
    """A recording that cannot be used (truncated, edited, empty, of another key)."""


_DECODING_ERRORS = (OSError, ValueError, KeyError, IndexError, EOFError, TypeError,
                    AttributeError, SyntaxError, zipfile.BadZipFile, zlib.error, struct.error,
                    NotImplementedError, RuntimeError, MemoryError)
"""What reading a damaged ``.npz`` raises: the OS (a folder in its place), the zip container
(a bad CRC, an unknown compression method or a flag that says encrypted, which are
``NotImplementedError`` and ``RuntimeError``), zlib (a flipped bit in compressed data), numpy's
npy header and data (``ValueError``, ``EOFError``, ``SyntaxError``, a huge shape) and the
manifest's JSON (``ValueError``)."""


def _column_array(col: pd.Series) -> tuple[np.ndarray, str]:
    """The array a column is stored as, and its kind (how it is restored)."""
    values = col.to_numpy()
    if values.dtype == bool:
        return values, "bool"
    if values.dtype.kind == "i":
        small = values.astype(np.int32)
        return (small, "int") if np.array_equal(small, values) else (values, "int")
    if values.dtype.kind == "f":
        small = values.astype(np.float32)
        same = np.array_equal(small.astype(np.float64), values, equal_nan=True)
        return (small, "float") if same else (values.astype(np.float64), "float")
    # object: booleans with gaps (terminated / truncated outside the episode), or text
    if all(isinstance(v, (bool, np.bool_)) or (isinstance(v, float) and np.isnan(v))
           for v in values):
        out = np.full(len(values), -1, dtype=np.int8)
        for k, v in enumerate(values):
            if isinstance(v, (bool, np.bool_)):
                out[k] = int(v)
        return out, "bool_or_nan"
    return np.asarray([str(v) for v in values], dtype=str), "str"


def _restore(arr: np.ndarray, kind: str) -> np.ndarray:
    if kind == "int":
        return arr.astype(np.int64)
    if kind == "float":
        return arr.astype(np.float64)
    if kind == "bool_or_nan":
        out = np.empty(len(arr), dtype=object)
        out[:] = np.nan
        out[arr == 1] = True
        out[arr == 0] = False
        return out
    return arr


def _digest(arrays: Sequence[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def write_recording(df: pd.DataFrame, path: Path, key: dict[str, Any]) -> Path:
    """Write a recording atomically: its columns, constant columns once, and its manifest.

    Columns stored alike (the same dtype and kind) are stacked into one array, one column
    per row, so that a recording is a handful of arrays however many columns it has (reading
    one array per column cost more than the window's simulation, issue 24).

    Args:
        df: the recording (one row per step).
        path: target (``.npz``).
        key: what the recording is of (JSON values, e.g. controller, episode, window and the
            environment's config hash); :func:`read_recording` requires the same key.
    """
    columns, kinds, const, place = list(df.columns), [], {}, []
    groups: dict[tuple[str, str], list[np.ndarray]] = {}
    for name in columns:
        col = df[name]
        first = col.iloc[0] if len(col) else None
        if len(col) and col.dtype == object and isinstance(first, str) and (col == first).all():
            kinds.append("const")
            const[name] = first
            place.append(None)
            continue
        arr, kind = _column_array(col)
        kinds.append(kind)
        members = groups.setdefault((arr.dtype.str, kind), [])
        place.append([list(groups).index((arr.dtype.str, kind)), len(members)])
        members.append(arr)
    arrays = {f"g{g}": np.stack(members) for g, members in enumerate(groups.values())}
    meta = {"format": _FORMAT, "key": key, "rows": len(df), "columns": columns,
            "kinds": kinds, "const": const, "place": place,
            "sha256": _digest([arrays[f"g{g}"] for g in range(len(arrays))])}
    _clear_the_way(Path(path))
    with atomic_path(Path(path)) as tmp:
        _savez(tmp, {"__meta__": np.asarray(json.dumps(meta, sort_keys=True)), **arrays})
    return Path(path)


def _savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with fixed zip timestamps: the same recording, the same bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)


def read_recording(path: Path, key: dict[str, Any] | None = None) -> pd.DataFrame:
    """Read a recording of :func:`write_recording` and check it against its manifest.

    Args:
        path: the ``.npz`` file.
        key: the key it must have been written with (``None``: not checked).

    Raises:
        RecordingError: one line naming the file and what is wrong (unreadable, truncated,
            empty, values that disagree with the manifest's hash, another key).
    """
    path = Path(path)
    try:
        before = _version(path, key)
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            columns, kinds = meta["columns"], meta["kinds"]
            arrays = {name: z[name] for name in z.files if name != "__meta__"}
    except _DECODING_ERRORS as exc:
        raise RecordingError(f"recording {path} is unreadable ({type(exc).__name__}: "
                             f"{exc}); it is simulated again") from exc
    if not isinstance(meta, dict) or not isinstance(columns, list) or \
            not isinstance(kinds, list):
        raise RecordingError(f"recording {path} has an unknown layout")
    place = meta.get("place")
    if meta.get("format") != _FORMAT or not isinstance(place, list) or \
            not len(columns) == len(kinds) == len(place):
        raise RecordingError(f"recording {path} has an unknown layout")
    stored = [arrays.get(f"g{g}") for g in range(len(arrays))]
    if any(a is None or a.ndim != 2 for a in stored) or _digest(stored) != meta.get("sha256"):
        raise RecordingError(f"recording {path} does not match its manifest's SHA-256 "
                             f"(edited or damaged)")
    rows = meta.get("rows")
    if not isinstance(rows, int) or rows < 1 or any(a.shape[1] != rows for a in stored):
        raise RecordingError(f"recording {path} has {rows} rows, columns of other lengths "
                             f"or none")
    if key is not None and meta.get("key") != json.loads(json.dumps(key)):
        raise RecordingError(f"recording {path} is of {meta.get('key')}, not of {key}")
    data: dict[str, Any] = {}
    try:
        for name, kind, at in zip(columns, kinds, place, strict=True):
            if kind == "const":
                data[name] = np.full(rows, meta["const"][name], dtype=object)
            else:
                data[name] = _restore(stored[at[0]][at[1]], kind)
    except (IndexError, KeyError, TypeError) as exc:
        raise RecordingError(f"recording {path} has an unknown layout") from exc
    if _version(path, key) == before:  # verified in full: recording_ok need not read it again
        _VERIFIED.add(before)
    return pd.DataFrame(data, columns=columns)


_VERIFIED: set[tuple[str, int, int, int, str]] = set()


def _version(path: Path, key: dict[str, Any] | None) -> tuple[str, int, int, int, str]:
    st = path.stat()
    return (str(path), st.st_ino, st.st_mtime_ns, st.st_size, json.dumps(key, sort_keys=True))


def recording_ok(path: Path, key: dict[str, Any] | None = None) -> bool:
    """Whether ``path`` is a usable recording of ``key`` (:func:`read_recording`); checked in
    full once per process and file version (path, inode, modification time, size)."""
    path = Path(path)
    if not path.is_file():
        return False
    version = _version(path, key)
    if version in _VERIFIED:
        return True
    try:
        read_recording(path, key)  # marks the version verified (unless it changed meanwhile)
    except RecordingError as exc:
        _report_damaged(version, str(exc))
        return False
    return True


_REPORTED: set[tuple[str, int, int, int, str]] = set()


def _report_damaged(version: tuple[str, int, int, int, str], message: str) -> None:
    """Say once per file version, on stderr, that a recording is damaged (simulated again)."""
    if version not in _REPORTED:
        _REPORTED.add(version)
        text = " ".join(message.split())
        print(text if "simulated again" in text else f"{text}; it is simulated again",
              file=sys.stderr, flush=True)


def _clear_the_way(path: Path) -> None:
    """A folder where a recording belongs is damage too: said once and removed (set aside
    first, so that the recording's name is free at once)."""
    if path.is_dir() and not path.is_symlink():
        _report_damaged(_version(path, None), f"recording {path} is a folder, not a file")
        aside = path.with_name(f".damaged-{path.name}-{os.getpid()}")
        try:
            path.rename(aside)
        except FileNotFoundError:  # another process set it aside first
            return
        shutil.rmtree(aside, ignore_errors=True)


def record_episodes(cfg: EnvConfig, name: str, policy: Policy | None, episodes: Sequence[int],
                    folder: Path, pattern: str = "{name}-ep{i}.csv",
                    key: dict[str, Any] | None = None) -> list[Path]:
    """Record one controller on warm-up states ``episodes``, one file each, reusing files.

    A ``pattern`` ending in ``.npz`` writes verified binary recordings
    (:func:`write_recording`, keyed by ``key`` plus ``controller`` and ``episode``) and
    re-simulates a damaged one; ``.csv`` writes plain CSV reused when it exists.

    Args:
        cfg: the environment (``platoon_control`` decides who drives).
        name: controller name: the files (``pattern``) have columns ``controller`` and
            ``episode`` before those of :func:`rollout`.
        policy: observation -> action, or ``None`` (action 0; used under Krauss control).
        episodes: warm-up state indices, each in ``[0, n_warmup_states)``.
        folder: output folder.
        pattern: file name of episode ``i``.

    Returns:
        The paths, one per episode; an episode whose file is usable is not re-simulated.
    """
    for i in episodes:
        if not 0 <= i < cfg.n_warmup_states:
            raise ValueError(f"episodes must be warm-up indices in [0, {cfg.n_warmup_states - 1}]"
                             f", got {i}")
    folder.mkdir(parents=True, exist_ok=True)

    def record(env: PlatoonEnv, i: int) -> pd.DataFrame:
        df = rollout(env, policy, seed=i, warmup_index=i)
        df.insert(0, "episode", i)
        df.insert(0, "controller", name)
        return df

    return record_missing(cfg, episodes, lambda i: folder / pattern.format(name=name, i=i),
                          record, lambda i: {**(key or {}), "controller": name,
                                             "episode": int(i)})


def record_missing(cfg: EnvConfig, episodes: Sequence[int], path_of: Callable[[int], Path],
                   record: Callable[[PlatoonEnv, int], pd.DataFrame],
                   key_of: Callable[[int], dict[str, Any]] | None = None,
                   keep_open: bool = False) -> list[Path]:
    """``record(env, i)`` written atomically to ``path_of(i)`` for every episode whose file
    is missing or, for a binary recording (``.npz``), unusable (:func:`read_recording` with
    the key ``key_of(i)``: truncated, edited, empty or of another key); the environment is
    opened only if one is to be recorded, and closed (``keep_open``: the process's shared
    environment of :func:`shared_env` is used and left open, for worker processes).

    Returns:
        The paths, one per episode, in order.
    """
    paths = []
    env: PlatoonEnv | None = None
    try:
        for i in episodes:
            path = path_of(i)
            binary = path.suffix == RECORDING_SUFFIX
            key = key_of(i) if key_of is not None else {"episode": int(i)}
            if not (recording_ok(path, key) if binary else path.exists()):
                if env is None:
                    env = shared_env(cfg) if keep_open else PlatoonEnv(cfg)
                df = record(env, i)
                if binary:
                    write_recording(df, path, key)
                else:
                    atomic_to_csv(df, path)
            paths.append(path)
    finally:
        if env is not None and not keep_open:
            env.close()
    return paths


_SHARED: dict[str, Any] = {}


def shared_env(cfg: EnvConfig) -> PlatoonEnv:
    """This process's one open environment of ``cfg`` (a worker keeps its SUMO between
    tasks; another config closes the previous one: one simulation per process)."""
    env = _SHARED.get("env")
    if env is not None and env.config == cfg:
        return env
    if env is not None:
        env.close()
    env = _SHARED["env"] = PlatoonEnv(cfg)
    return env


def close_shared_env() -> None:
    """Close :func:`shared_env`'s environment, if any."""
    env = _SHARED.pop("env", None)
    if env is not None:
        env.close()


def window_rollout(env: PlatoonEnv, policy: Policy | None, window_steps: int, warmup_index: int,
                   seed: int | None = None, remove_platoon: bool = False,
                   trips: tuple[int, int] | None = None,
                   observe_until: int | None = None) -> pd.DataFrame:
    """One episode and the whole road over a fixed window from the platoon's entry.

    SUMO runs ``window_steps`` steps from the reset whatever the platoon does: while the
    episode runs the policy commands the platoon exactly as in :func:`rollout` (the same
    trajectory, step for step); after it terminates SUMO runs on without the platoon; after a
    timeout the platoon is handed back to SUMO's car-following; with ``remove_platoon`` it is
    taken off the road at the reset and there is no episode.

    Args:
        env: the environment (``platoon_control="krauss"`` ignores the policy).
        policy: observation -> action index; ``None`` sends action 0.
        window_steps: steps of the window (>= the environment's ``time_limit``).
        warmup_index: warm-up state to start from.
        seed: seed passed to ``reset``.
        remove_platoon: the "no platoon" reference.
        trips: ``(collect_steps, cap_steps)``: also follow the fixed trip set, every vehicle
            SUMO loads in steps ``1..collect_steps`` (:meth:`PlatoonEnv.begin_trips`), and
            run on after ``window_steps`` until all of them have left the road or
            ``cap_steps`` steps have run. Reading the trip set changes nothing in SUMO, so the
            first ``window_steps + 1`` rows equal those of the same call without ``trips``.
        observe_until: after this step and outside the episode the cells are not read: the
            state columns are NaN there (the network and trip columns are the same, since
            reading changes nothing in SUMO). None: every step is observed.

    Returns:
        ``window_steps + 1`` rows (with ``trips``: up to ``cap_steps + 1``): the columns of
        :func:`rollout` (NaN outside the episode), ``in_episode`` (the step belongs to the
        episode) and :data:`NETWORK_KEYS` (the step's network measures; row 0 holds those of
        the warm-up's last step); with ``trips`` also :data:`TRIP_KEYS` (0 in row 0).
    """
    if window_steps < env.config.time_limit:
        raise ValueError(f"window_steps must be >= time_limit = {env.config.time_limit}, "
                         f"got {window_steps}")
    if trips is not None and not 1 <= trips[0] <= window_steps <= trips[1]:
        raise ValueError(f"trips must be (collect_steps, cap_steps) with 1 <= collect_steps <= "
                         f"window_steps = {window_steps} <= cap_steps, got {trips}")
    obs, info = env.reset(seed=seed, options={"warmup_index": warmup_index})
    if remove_platoon:
        env.remove_platoon()
    if trips is not None:
        env.begin_trips()
    cols = state_columns(env.config.scenario.n_cells)
    n_rows = (window_steps if trips is None else trips[1]) + 1
    # column by column (the values of one row per step as a dict would give, and the same
    # dtypes: the float32 observations exactly as float64, NaN outside the episode)
    states = np.empty((n_rows, len(cols)), dtype=np.float32)
    states[0] = obs
    per_step = {name: np.full(n_rows, np.nan) for name in
                ("action", "accel", "speed_cmd", "reward", *REWARD_KEYS, "fuel")}
    flags = {"terminated": np.full(n_rows, np.nan, dtype=object),
             "truncated": np.full(n_rows, np.nan, dtype=object)}
    in_episode = np.zeros(n_rows, dtype=bool)
    times = [info["time"]]
    net: dict[str, list] = {key: [] for key in NETWORK_KEYS}
    trip: dict[str, list] = {key: [0] for key in TRIP_KEYS}

    def measure() -> None:
        for key, value in env.network_measures().items():
            net[key].append(value)
        if trips is not None:
            for key, value in zip(TRIP_KEYS, env.trip_measures().values(), strict=True):
                trip[key].append(value)

    net0 = env.network_measures()
    for key, value in net0.items():
        net[key].append(value)
    running = not remove_platoon
    dt = env.config.scenario.dt
    last = n_rows - 1
    for k in range(1, n_rows):
        if trips is not None and k == trips[0] + 1:
            env.end_trip_loading()
        if running:
            action = 0 if policy is None else int(policy(obs))
            obs, r, term, trunc, info = env.step(action)
            in_episode[k] = True
            per_step["action"][k], per_step["reward"][k] = action, r
            for name in ("accel", "speed_cmd", *REWARD_KEYS, "fuel"):
                per_step[name][k] = info[name]
            flags["terminated"][k], flags["truncated"][k] = term, trunc
            times.append(info["time"])
            running = not (term or trunc)
            if trunc and not term:
                env.release_platoon()
        else:
            obs = env.advance(observe=observe_until is None or k <= observe_until)
            times.append(times[-1] + dt)
        states[k] = np.nan if obs is None else obs
        measure()
        if trips is not None and k >= window_steps and env.trips_left() == 0:
            last = k
            break
    if last < n_rows - 1:  # every trip ended before the cap
        n_rows = last + 1
        states, in_episode = states[:n_rows], in_episode[:n_rows]
        per_step = {name: values[:n_rows] for name, values in per_step.items()}
        flags = {name: values[:n_rows] for name, values in flags.items()}
    data: dict[str, Any] = {"step": np.arange(n_rows), "time": np.asarray(times, dtype=float),
                            "in_episode": in_episode}
    full = states.astype(np.float64)
    data.update({c: full[:, j] for j, c in enumerate(cols)})
    data.update(per_step)
    for name, values in flags.items():  # no episode: no flag at all, a float NaN column
        data[name] = values if in_episode.any() else np.full(n_rows, np.nan)
    data.update({key: np.asarray(values) for key, values in net.items()})
    columns = ["step", "time", "in_episode", *cols, "action", "accel", "speed_cmd", "reward",
               *REWARD_KEYS, "fuel", "terminated", "truncated", *NETWORK_KEYS]
    if trips is not None:
        data.update({key: np.asarray(values) for key, values in trip.items()})
        columns += list(TRIP_KEYS)
    return pd.DataFrame({c: data[c] for c in columns}, columns=columns)


def episode_rows(window: pd.DataFrame) -> pd.DataFrame:
    """The paper's episode in a recording of :func:`window_rollout`: state 0 and the episode's
    steps (the rows of :func:`rollout` for the same state and policy)."""
    return window[(window["step"] == 0) | window["in_episode"].astype(bool)]
