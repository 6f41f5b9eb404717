"""Evaluate any controller on a profile's paired held-out states, in one call.

``evaluate_controller(policy, profile="paper", states=64)`` drives the platoon with
``policy`` from the same held-out warm-up states as every controller of the project's own
evaluation (notebook 04, :func:`replication.pipeline.experiments.evaluate_profile`), records
each window, and returns the per-episode table and the summary with the paired intervals
against Krauss, beside the references. The contracts (observation, actions, protocol,
measures) are written in docs/benchmark.md; this module fills every one of them in: the
held-out seed offset, the window, the identity columns and the ``inflow`` column.

The references' recordings are reused when they exist (the project's evaluation made them)
and recorded when missing; a run folder of this project reuses its own recordings too, and so
does a policy file or SB3 ``.zip`` (recorded under the hash of its bytes). A callable is
driven in this process and its windows are simulated on every call (the project cannot tell
whether the callable changed), unless ``reuse=True``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from replication.config import ALGOS, ConfigError
from replication.io import (
    ArtifactError,
    atomic_to_csv,
    atomic_write_json,
    read_verified,
    shown_path,
    verify_manifest,
    write_manifest,
)
from replication.pipeline.style import SIGN_CONVENTION, comparison_label
from replication.profiles import Profile, get_profile
from replication.studies.evaluation import PolicyError

__all__ = ["evaluate_controller", "BenchmarkResult", "as_controller", "controllers_dir",
           "leaderboard", "leaderboard_markdown", "write_leaderboard",
           "write_result", "read_result", "seal_result", "evaluated_folders", "RESULT_FILES",
           "PolicyError"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass
class BenchmarkResult:
    """What :func:`evaluate_controller` returns.

    Attributes:
        name: the controller's name (its ``controller`` and ``method`` columns).
        profile: the profile's key (``paper``, ``quick``, ``quick-<hash>`` with overrides).
        states: held-out states evaluated (``0 .. states - 1``).
        episodes: one row per controller and state (every measure of
            :func:`replication.studies.evaluation.episode_metrics`, ``inflow``, and the
            paired Krauss columns of :func:`replication.studies.evaluation.fuel_reduction`).
        summary: one row per method (:func:`replication.studies.evaluation.summarise`:
            means, spreads and the paired bootstrap intervals against Krauss).
        identity: the controller's identity columns (``method`` is the summary's row).
    """

    name: str
    profile: str
    states: int
    episodes: pd.DataFrame
    summary: pd.DataFrame
    identity: dict[str, Any] = field(default_factory=dict)

    def table(self) -> str:
        """The summary as text, this controller first (what ``python -m replication
        evaluate`` prints): means per episode, and against Krauss on the same states the
        estimate [95 % paired bootstrap interval]; ``summary`` holds every column."""
        s = self.summary.set_index("method")
        own = self.identity.get("method", self.name)
        order = [own] + sorted(m for m in s.index if m != own)
        rows = [_board_cells(m, s.loc[m].to_dict(), m == "krauss") for m in order]
        return SIGN_CONVENTION + "\n" + _blocks(pd.DataFrame(rows, columns=BOARD_HEAD))


def _blocks(table: pd.DataFrame, width: int = 120) -> str:
    """``table`` as text in blocks of columns that fit ``width`` characters, each block led
    by the first column (the controller), so that a terminal shows every row's name."""
    key, rest = table.columns[0], list(table.columns[1:])
    blocks, current = [], []
    for col in rest:
        trial = table[[key, *current, col]].to_string(index=False).split("\n")[0]
        if current and len(trial) > width:
            blocks.append(current)
            current = []
        current.append(col)
    blocks.append(current)
    return "\n\n".join(table[[key, *cols]].to_string(index=False) for cols in blocks if cols)


RANK_BY = "fuel_all_backlog_L_reduction_pct"
"""The leaderboard's order: the road's fuel over the fixed window with the insertion
backlog's idling charged (N-fuel's measure). It is the road's, over a window that does not end
with the episode, so leaving the road sooner earns nothing (the episode fuel mostly measures
the episode's length: R-fuel decomposed); and it charges the vehicles a controller holds back at
the entry, which the road's total time spent and the fuel without the backlog do not (the rule
that stands at the entry 'saves' 0.7 % time and 8.7 % fuel without the backlog, and costs 3.6 %
with it: ``network_windows.csv``)."""

BOARD_COMPARISONS: tuple[str, ...] = (
    "fuel_all_backlog_L_reduction_pct", "tts_vehh_reduction_pct", "discharged_diff",
    "fuel_all_L_reduction_pct", "kv_window_L_reduction_pct", "fuel_reduction_of_means_pct")
"""The comparisons with Krauss of the leaderboard and the ``evaluate`` table, in their order:
the ranking measure (:data:`RANK_BY`) first, the episode fuel (length-dominated) last."""

STANDS_SHARE = 0.5
"""A controller is flagged "stands before the drop" if its platoon stands (below
``EvalConfig.standing_speed``) before the lane drop for at least this share of its episode
steps on average (Krauss: 38 %, in the queue)."""

BOARD_HEAD: tuple[str, ...] = (
    "controller", "episodes", "episode fuel (L, length-dominated)", "reward",
    "timed-out share", "standing before drop (steps)", "standing past drop (steps)",
    *(comparison_label(k) for k in BOARD_COMPARISONS), "flags")
"""The one set of column names of the leaderboard and the ``evaluate`` table (the comparisons
as :data:`replication.pipeline.style.COMPARISONS` names them for every table)."""


def board_flags(r: dict[str, Any]) -> str:
    """What a reader should know before trusting a row's rank: ``times out in 14 %`` if any
    episode timed out, ``stands before the drop 62 % of its steps`` at :data:`STANDS_SHARE`
    or more; empty if neither."""
    flags = []
    timed_out = r.get("timed_out_mean")
    if timed_out is not None and pd.notna(timed_out) and timed_out > 0:
        flags.append(f"times out in {100 * timed_out:.0f} %")
    stand, steps = r.get("stand_three_mean"), r.get("steps_mean")
    if (stand is not None and steps is not None and pd.notna(stand) and pd.notna(steps)
            and steps > 0 and stand / steps >= STANDS_SHARE):
        flags.append(f"stands before the drop {100 * stand / steps:.0f} % of its steps")
    return "; ".join(flags)


def _board_cells(name: str, r: dict[str, Any], baseline: bool) -> list[str]:
    """One row of :data:`BOARD_HEAD` from a summary row."""
    cells = [name, str(int(r["n"])), _num(r.get("fuel_mean")), _num(r.get("reward_mean")),
             _num(r.get("timed_out_mean"), 2), _num(r.get("stand_three_mean")),
             _num(r.get("stand_two_mean"))]
    if baseline:
        cells += ["(baseline)"] * len(BOARD_COMPARISONS)
    else:
        cells += [_cell(r.get(k), r.get(f"{k}_ci_low"), r.get(f"{k}_ci_high"))
                  for k in BOARD_COMPARISONS]
    return [*cells, board_flags(r)]


def _num(v: Any, digits: int = 1) -> str:
    return "–" if v is None or pd.isna(v) else f"{v:.{digits}f}"


def _check_name(name: str, reserved: set[str]) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"name must be 1-64 characters of letters, digits, '_', '.', '-' "
                          f"(starting with a letter or digit), got {name!r}")
    if name in reserved:
        raise ConfigError(f"name {name!r} is taken by a reference controller or method "
                          f"({', '.join(sorted(reserved))}); choose another --name")
    return name


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def _import(spec: str) -> Any:
    """``package.module:attribute`` -> the attribute.

    The module is a guest: whatever its import does wrong (a syntax error, any exception,
    ``sys.exit``) is a one-line :class:`ConfigError` naming it; only Ctrl-C passes.
    """
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ConfigError(f"--policy {spec}: give package.module:name (both parts)")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"--policy {spec}: cannot import module {module!r} ({exc}); give "
                          f"package.module:name importable from here (PYTHONPATH)") from exc
    except KeyboardInterrupt:
        raise
    except SyntaxError as exc:
        raise ConfigError(f"--policy {spec}: module {module!r} has a syntax error "
                          f"({exc.filename}, line {exc.lineno}: {exc.msg})") from exc
    except BaseException as exc:  # noqa: BLE001 - SystemExit too: a guest ends nothing
        raise ConfigError(f"--policy {spec}: importing module {module!r} raised "
                          f"{type(exc).__name__}: {_line(exc)}") from exc
    for part in attr.split("."):
        try:
            found = hasattr(obj, part)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - a module's __getattr__ is a guest too
            raise ConfigError(f"--policy {spec}: reading {attr!r} of module {module!r} "
                              f"raised {type(exc).__name__}: {_line(exc)}") from exc
        if not found:
            raise ConfigError(f"--policy {spec}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _line(exc: BaseException) -> str:
    """An exception's text on one line (its type when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _load(what: str, path: Path, loader: Callable[[Path], Any]) -> Any:
    """``loader(path)``, any failure a one-line :class:`ConfigError` naming the file."""
    try:
        return loader(path)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - random bytes, a truncated archive, ...
        raise ConfigError(f"policy {path} cannot be loaded as {what} ({type(exc).__name__}: "
                          f"{_line(exc)})") from None


def _sb3_policy(model: Any) -> Callable[[np.ndarray], Any]:
    """An SB3 model (anything with ``predict``) as ``obs -> action`` (deterministic)."""
    return lambda obs: model.predict(obs, deterministic=True)[0]


def as_controller(policy: Any, name: str | None = None, reserved: set[str] | None = None):
    """The :class:`replication.studies.evaluation.Controller` of ``policy``.

    Args:
        policy: a callable ``obs -> action``; an object with ``predict`` (a Stable-Baselines3
            model); a path (``str`` or ``Path``) to one of this project's run folders
            (``data/runs/dqn-seed0-<hash>``), to a policy file (``policy.pt``) or to a saved
            SB3 model (``.zip``); or ``"package.module:name"`` naming one of these.
        name: the controller's name (default: the run's ``dqn-seed0`` style name, the file's
            stem or the callable's ``__name__``).
        reserved: names that may not be used (the references').

    Raises:
        ConfigError: a name, path or import that cannot be used (one line, naming it).
    """
    from replication.studies.evaluation import Controller

    reserved = reserved or set()
    if isinstance(policy, str) and ":" in policy and not Path(policy).exists():
        spec = policy
        policy = _import(spec)
        name = name if name is not None else spec.rpartition(":")[2].replace(".", "_")
    if isinstance(policy, (str, Path)):
        return _path_controller(Path(policy), name, reserved)
    if hasattr(policy, "predict"):
        fn, default = _sb3_policy(policy), type(policy).__name__.lower()
    elif callable(policy):
        fn, default = policy, getattr(policy, "__name__", "policy")
    else:
        raise ConfigError(f"policy must be a callable obs -> action, an SB3 model, a path or "
                          f"package.module:name, got {type(policy).__name__}")
    name = _check_name(name if name is not None else
                       ("policy" if default == "<lambda>" else default), reserved)
    return Controller(name=name, method=name, kind="policy", stem=f"ctrl-{name}", policy=fn)


SWEEP_ONLY = frozenset({"sweep_inflows", "sweep_states"})
"""Fields of the demand sweep (notebook 04's N-sweep), which ``reproduce`` runs and a
controller's evaluation does not: given to :func:`evaluate_controller` they would only make
another results folder with the same numbers."""


def _check_sets(sets: dict[str, Any] | None) -> None:
    """Refuse the fields that do not change a controller's evaluation (:data:`SWEEP_ONLY`).

    Raises:
        ConfigError: naming the field and what to do instead.
    """
    bad = sorted(SWEEP_ONLY & set(sets or {}))
    if bad:
        raise ConfigError(
            f"--set {bad[0]}: the demand sweep is notebook 04's (python -m replication "
            f"reproduce --set '{bad[0]}=[...]'); evaluate measures one demand: give "
            f"it with --set inflow=VALUE (docs/benchmark.md, \"Another demand\")")


def _colon_hint(path: Path) -> str:
    """``; did you mean mypkg.ctrl:hold_8 ...`` where ``path`` reads as ``package.module.name``
    with a dot for the colon (no folder, no known extension); empty otherwise."""
    text = str(path)
    if "/" in text or "\\" in text or path.suffix in (".zip", ".pt") or "." not in text:
        return ""
    module, _, attr = text.rpartition(".")
    return f"; did you mean {module}:{attr} (package.module:name, with a colon)?"


def _path_controller(path: Path, name: str | None, reserved: set[str]):
    from replication.sim.scenario import data_dir
    from replication.studies.evaluation import Controller, trained_controllers

    if not path.exists() and path.suffix != ".zip" and path.with_name(path.name + ".zip").is_file():
        path = path.with_name(path.name + ".zip")  # as SB3's load adds the extension
    if not path.exists():
        raise ConfigError(f"policy {path} does not exist (a run folder, a policy.pt or an "
                          f"SB3 .zip, with or without its extension){_colon_hint(path)}")
    if path.is_dir():
        if not (path / "config.json").is_file() or not (path / "policy.pt").is_file():
            raise ConfigError(f"policy {path} is not a finished run folder (config.json and "
                              f"policy.pt)")
        from replication.training.runfolder import check_finished

        # every file against the run's manifest before its recorded windows are reused
        check_finished(path)
        spec = json.loads((path / "config.json").read_text())
        own = f"{spec['algo']}-seed{int(spec['seed'])}"
        from replication.agents.dqn import load_greedy_policy

        _load("a policy of this project (policy.pt)", path / "policy.pt", load_greedy_policy)
        ctrl = trained_controllers({own: path})[0]
        if name is None or name == own:  # the project's own controller: its own recordings
            _check_name(own, reserved)
            return ctrl
        _check_name(name, reserved)
        return dataclasses.replace(ctrl, name=name, method=name,
                                   stem=f"ctrl-{name}-{path.name}")
    if path.suffix == ".zip":
        from replication.agents.peer import load_sb3_model

        fn = _sb3_policy(_load("a Stable-Baselines3 model (.zip)", path, load_sb3_model))
    elif path.suffix == ".pt":
        from replication.agents.dqn import load_greedy_policy

        fn = _load("a policy of this project (policy.pt)", path, load_greedy_policy)
    else:
        raise ConfigError(f"policy {path}: a file must be an SB3 model (.zip) or a policy "
                          f"(.pt)")
    name = _check_name(name if name is not None else path.stem, reserved)
    root = data_dir().resolve()
    full = path.resolve()
    rel = str(full.relative_to(root) if full.is_relative_to(root) else full)
    return Controller(name=name, method=name, kind="policy",
                      stem=f"ctrl-{name}-{_digest(path)}", run_dir=rel, policy=fn)


def evaluate_controller(policy: Any, profile: Profile | str = "paper",
                        states: int | None = None, name: str | None = None,
                        sets: dict[str, Any] | None = None, reuse: bool = False,
                        workers: int | None = None, write: bool = False) -> BenchmarkResult:
    """Evaluate ``policy`` against Krauss and the references on the profile's held-out states.

    The protocol, the observation's layout and units and the action table are those of
    docs/benchmark.md: the episodes start from held-out warm-up states ``0 .. states - 1``
    (SUMO seeds ``scenario.seed + 1000 + i``), each is recorded over the evaluation window
    (600 s from the platoon's entry), and every controller is paired with Krauss on the
    same state. The rows of a controller equal, to the byte, those the project's own
    evaluation records for the same policy (``tests/test_benchmark.py``).

    Args:
        policy: what drives: see :func:`as_controller` (a callable ``obs -> action`` with
            ``obs`` of shape (2 + 2 n,) float32 and the action an integer in
            ``[0, n_actions)``; an SB3 model; a run folder, ``policy.pt`` or SB3 ``.zip``).
        profile: ``paper`` (64 states), ``short`` or ``quick``.
        states: held-out states, 2 .. 10000 (default: the profile's ``eval_states``).
        name: the controller's name (columns ``controller`` and ``method``).
        sets: field overrides, as ``--set`` (``{"inflow": 3300}``).
        reuse: reuse the windows already recorded under this name for a callable (default:
            simulated again, as the callable may have changed).
        workers: processes for the references' missing windows (default: every core).
        write: also write the tables to :func:`controllers_dir` (:func:`write_result`).

    Returns:
        The per-episode table and the summary (:class:`BenchmarkResult`).

    Raises:
        ConfigError: a profile, override, state count, name or policy that cannot be used.
        replication.studies.evaluation.PolicyError: the policy raised or returned no valid
            action (naming the controller and the state); no table is written.
    """
    from replication.pipeline.experiments import evaluation_env_config
    from replication.studies.evaluation import (
        evaluate,
        fuel_reduction,
        record_controller,
        recording_path,
        reference_controllers,
        summarise,
    )

    if name is not None:  # '' too: never silently the default name's table
        _check_name(name, set())
    if workers is not None and (isinstance(workers, bool) or not isinstance(
            workers, (int, np.integer)) or workers < 1):
        raise ConfigError(f"workers must be an integer >= 1 (or None: every core), got "
                          f"{workers!r}")
    _check_sets(sets)
    p = get_profile(profile, sets or None)
    ev = p.evaluation
    n = p.eval_states if states is None else states
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 2 <= n <= 10_000:
        raise ConfigError(f"states must be an integer in [2, 10000] (held-out states), "
                          f"got {states!r}")
    n = int(n)
    cfg = evaluation_env_config(p)
    if n > cfg.n_warmup_states:
        cfg = dataclasses.replace(cfg, n_warmup_states=n)
    ev.check_env(cfg, n)
    refs = reference_controllers(ev)
    ctrl = as_controller(policy, name, {r.name for r in refs} | set(ALGOS))
    episodes = list(range(n))
    if ctrl.policy is not None:  # in this process, first: a bad policy stops everything
        if not reuse and not ctrl.run_dir:  # a file's recordings carry the hash of its bytes
            for i in episodes:
                recording_path(cfg, ctrl, i, ev).unlink(missing_ok=True)
        record_controller(cfg, ctrl, episodes, ev)
    metrics = fuel_reduction(evaluate(cfg, [*refs, ctrl], episodes, ev, workers=workers))
    result = BenchmarkResult(name=ctrl.name, profile=p.key, states=n, episodes=metrics,
                             summary=summarise(metrics, ev.confidence),
                             identity=ctrl.identity())
    if write:
        write_result(result, controllers_dir(p) / ctrl.name)
    return result


def controllers_dir(profile: Profile | str) -> Path:
    """``data/results/<profile key>/controllers/``: where evaluated controllers' tables go."""
    from replication.pipeline.experiments import results_dir

    return results_dir(profile) / "controllers"


RESULT_FILES = ("controller.json", "episodes.csv", "summary.csv")
"""An evaluated controller's files, listed with their hashes in its ``manifest.json``."""


def write_result(result: BenchmarkResult, folder: Path) -> Path:
    """Write ``episodes.csv``, ``summary.csv`` and ``controller.json`` of ``result`` to
    ``folder`` (atomically; :func:`controllers_dir` ``/ <name>`` by default), then its
    ``manifest.json`` (through which the report reads them: :func:`read_result`); returns
    it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_to_csv(result.episodes, folder / "episodes.csv")
    atomic_to_csv(result.summary, folder / "summary.csv")
    atomic_write_json(folder / "controller.json", {"name": result.name, "profile": result.profile,
                                                   "states": result.states,
                                                   "identity": result.identity})
    seal_result(folder)
    return folder


def seal_result(folder: Path) -> dict[str, str]:
    """Write the ``manifest.json`` of an evaluated controller's folder (the hashes of
    :data:`RESULT_FILES` as they are, and the command that rebuilds them): the last step of
    :func:`write_result`, and how the committed folders got theirs."""
    return write_manifest(folder, RESULT_FILES)


def _result_fix(folder: Path) -> str:
    """What restores or rebuilds an evaluated controller's folder (from its
    ``controller.json`` when it can be read: the policy and profile it was evaluated with)."""
    folder = Path(folder)
    policy, profile, states = "<your policy>", "<profile>", ""
    try:
        meta = json.loads((folder / "controller.json").read_text())
        run = meta.get("identity", {}).get("run_dir") or ""
        policy = f"data/{run}" if run else policy
        profile = str(meta.get("profile", profile))
        states = f" --states {int(meta['states'])}" if "states" in meta else ""
    except (OSError, ValueError, TypeError, AttributeError, KeyError):
        pass
    return (f"restore it (git checkout -- {shown_path(folder)}) or evaluate the controller "
            f"again: "
            f"python -m replication evaluate --policy {policy} --profile {profile}{states} "
            f"--name {folder.name}")


def evaluated_folders(folder: Path) -> list[Path]:
    """The evaluated controllers' folders under ``folder`` (``controllers/``): every
    subfolder, whatever it holds (a folder that lost its files is an error when read, never
    a silently absent row)."""
    folder = Path(folder)
    return sorted(d for d in folder.iterdir() if d.is_dir()) if folder.is_dir() else []


def read_result(folder: Path) -> tuple[dict[str, Any], pd.DataFrame, pd.DataFrame]:
    """An evaluated controller's ``controller.json``, ``episodes.csv`` and ``summary.csv``,
    each read once and checked against the folder's ``manifest.json``.

    Raises:
        ArtifactError: the manifest or a file is missing, damaged or edited (naming the file
            and the command that rebuilds it).
    """
    import io

    folder = Path(folder)
    fix = _result_fix(folder)
    files = verify_manifest(folder, fix, required=RESULT_FILES)
    out: list[Any] = []
    for name in RESULT_FILES:
        data = read_verified(folder / name, files[name], fix)
        try:
            out.append(json.loads(data) if name.endswith(".json")
                       else pd.read_csv(io.BytesIO(data)))
        except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
            raise ArtifactError(f"{folder / name} is damaged ({exc}); {fix}") from None
    meta, episodes, summary = out
    if not isinstance(meta, dict) or "name" not in meta:
        raise ArtifactError(f"{folder / 'controller.json'} is damaged (no name); {fix}")
    return meta, episodes, summary


LEADERBOARD_START = "<!-- leaderboard:start (generated by write_leaderboard; do not edit) -->"
LEADERBOARD_END = "<!-- leaderboard:end -->"

def leaderboard(profile: Profile | str = "paper") -> pd.DataFrame:
    """One row per controller on the profile's ``eval_states`` held-out states: the methods of
    ``evaluation_summary.csv`` (the project's evaluation) and every controller evaluated on
    the same number of states (``controllers/<name>/summary.csv``).

    Returns:
        Columns method, source, n, fuel_mean, reward_mean, timed_out_mean, steps_mean,
        stand_three_mean, stand_two_mean (episode steps standing before and past the lane
        drop) and each measure of :data:`BOARD_COMPARISONS` with ``_ci_low`` / ``_ci_high``;
        sorted by :data:`RANK_BY` (the road's fuel, backlog charged), best first.
    """
    from replication.pipeline.experiments import artifacts

    p = get_profile(profile)
    frames = [artifacts(p).read("evaluation_summary").copy().assign(source="project")]
    for sub in evaluated_folders(controllers_dir(p)):
        meta, _, s = read_result(sub)  # every file against its manifest, or an error
        if meta.get("states") != p.eval_states or meta.get("profile") != p.key:
            continue
        method = meta.get("identity", {}).get("method", meta["name"])  # a run: its algorithm
        frames.append(s[s["method"] == method].copy().assign(method=meta["name"],
                                                              source="evaluated"))
    s = pd.concat(frames, ignore_index=True).drop_duplicates("method", keep="last").copy()
    cols = ["method", "source", "n", "fuel_mean", "reward_mean", "timed_out_mean",
            "steps_mean", "stand_three_mean", "stand_two_mean"]
    for key in BOARD_COMPARISONS:
        cols += [key, f"{key}_ci_low", f"{key}_ci_high"]
    board = s[[c for c in cols if c in s]].copy()
    return board.sort_values(RANK_BY, ascending=False, na_position="last",
                             kind="stable").reset_index(drop=True)


def _cell(v: Any, lo: Any, hi: Any, digits: int = 1) -> str:
    if v is None or pd.isna(v):
        return "–"
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def leaderboard_markdown(board: pd.DataFrame, profile_key: str, states: int) -> str:
    """The leaderboard as a Markdown table with its caption."""
    lines = [SIGN_CONVENTION, "",
             f"Profile `{profile_key}`, {states} paired held-out states; each comparison with "
             f"Krauss is the estimate [95 % paired bootstrap interval]. Ranked by the first "
             f"comparison, the road's fuel over the fixed window with the insertion backlog's "
             f"idling charged (N-fuel's measure): the road's, so that leaving it sooner earns "
             f"nothing, and charging the vehicles held back at the entry, so that standing "
             f"there earns nothing either. The episode fuel is the paper's measure, shown "
             f"last among the comparisons: it mostly measures the episode's length (R-fuel "
             f"decomposed). Flags: timeouts, and a platoon that stands before the drop for "
             f"{100 * STANDS_SHARE:.0f} % of its steps or more. The comparisons are, in "
             f"order, the columns "
             + ", ".join(f"`{k}`" for k in BOARD_COMPARISONS)
             + " of `summary.csv` and `evaluation_summary.csv` (each with `_ci_low` and "
             "`_ci_high`), under the names `python -m replication evaluate` prints.", "",
             "| " + " | ".join(BOARD_HEAD) + " |", "|" + "---|" * len(BOARD_HEAD)]
    for _, r in board.iterrows():
        name = r["method"] + ("" if r["source"] == "project" else " (evaluated)")
        cells = _board_cells(name, r.to_dict(), r["method"] == "krauss")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _with_convention(text: str) -> str:
    """``text`` (a page's hand-written head) with the sign convention in italics as the line
    after its title: replaced where a line starts with ``*Sign convention``, else inserted."""
    line = f"*{SIGN_CONVENTION}*"
    lines = text.split("\n")
    for i, old in enumerate(lines):
        if old.startswith("*Sign convention"):
            lines[i] = line
            return "\n".join(lines)
    at = 1 if lines and lines[0].startswith("# ") else 0
    return "\n".join([*lines[:at], "", line, *lines[at:]])


def write_leaderboard(profile: Profile | str = "paper", path: Path | None = None) -> Path:
    """Regenerate the leaderboard between the markers of ``path`` (default
    ``docs/benchmark.md``), leaving the hand-written rest as it is; returns the path."""
    from replication.io import atomic_write_text, repo_root

    p = get_profile(profile)
    path = Path(path) if path is not None else repo_root() / "docs" / "benchmark.md"
    text = path.read_text()
    if LEADERBOARD_START not in text or LEADERBOARD_END not in text:
        raise ConfigError(f"{path} has no leaderboard markers ({LEADERBOARD_START} ... "
                          f"{LEADERBOARD_END})")
    before, rest = text.split(LEADERBOARD_START, 1)
    before = _with_convention(before)
    after = rest.split(LEADERBOARD_END, 1)[1]
    table = leaderboard_markdown(leaderboard(p), p.key, p.eval_states)
    new = f"{before}{LEADERBOARD_START}\n{table}\n{LEADERBOARD_END}{after}"
    if new != text:
        atomic_write_text(path, new)
    return path
