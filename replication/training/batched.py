"""Seeds trained together: K runs that differ only in their seed, in one learner.

:func:`run_batched` trains the runs of K configs that are equal but for ``seed``. Each seed
gets

- its own SUMO in its own worker process (:class:`EnvWorker`, a small pipe protocol over a
  ``spawn`` process; libsumo runs one simulation per process). All workers are sent their
  action before any reply is read, so the K simulations step concurrently;
- its own agent (:func:`replication.training.train._make_agent`: replay memory, numpy
  Generator, epsilon schedule, target network, Adam state, model), whose TD learning the
  :class:`~replication.agents.batched.BatchedLearner` fuses with the other seeds' into one
  step of batched products;
- its own run folder, written exactly as :func:`~replication.training.train.run_training`
  writes it (config.json, lock, manifest, metrics.csv, checkpoint.pt at the first episode
  end after every ``checkpoint_every`` steps, policy.pt, model_params.npz, done.json), under
  the same name (:func:`~replication.training.train.default_run_dir`). The checkpoint is
  the sequential runner's, so either runner resumes the other's.

Episode ``k`` of seed ``s`` starts with ``reset(seed=episode_seed(s, k))`` as in a single run,
so every seed's episode boundaries are its own. All seeds of a batch are at the same real
step (the learning schedule, epsilon and target copies depend only on the step), except
after a resume from checkpoints taken at different steps: then the seeds furthest behind
step (and learn, each with its own agent) until they catch up, and the fused step takes
over. Every seed's numbers are those of the same seed trained alone (the learner computes
each seed's slice with the sequential kernels; ``tests/test_batched.py``), so a run does not
depend on K or on the other seeds, and a batched run folder equals a sequential one except
for ``wall_time`` and the ``trainer``/``batch_seeds`` fields of its done.json.

A worker that dies (or a seed that diverges) stops only that seed: the others go on to the
end of their current episode and write a checkpoint there, then :class:`BatchedRunError`
names the failed seed(s) and run folder(s); running the batch again resumes every seed.

Why one module of about 600 lines: the worker protocol, the resume logic and the run
folders' writing are one runner's, and each needs the others' invariants in view (the same
bits as a sequential run).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import multiprocessing
import time
import traceback
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from replication.config import TrainConfig, config_hash, to_dict, to_json
from replication.io import atomic_path, atomic_write_text
from replication.training.episodes import (
    INFO_KEYS,
    TrainingDiverged,
    _append_metrics,
    _check_config,
    _flatten,
    _write_metrics,
    episode_seed,
)
from replication.training.runfolder import (
    check_unfinished,
    record_finished,
    run_lock,
    save_checkpoint,
)
from replication.training.train import (
    CHECKPOINT_VERSION,
    _check_finite,
    _make_agent,
    _resume,
    _reuse,
    default_run_dir,
)

__all__ = ["BATCH_ALGOS", "BatchedRunError", "WorkerDied", "EnvWorker", "check_batch",
           "check_memory", "batch_key", "group_by_seed", "run_batched"]

BATCH_ALGOS = ("dqn", "dyna")
"""Algorithms the batched learner trains (the peer, ``sb3_dqn``, drives its own loop)."""

WORKER_BYTES = 250 * 2**20
"""Memory of one environment worker process (Python, numpy, gymnasium, libsumo and SUMO's
network; about 150-200 MB resident measured on the calibrated road), with a margin."""


class BatchedRunError(RuntimeError):
    """Some seeds of a batch failed; the others were checkpointed (run again to resume)."""


class WorkerDied(RuntimeError):
    """An environment worker process failed or exited."""


# --------------------------------------------------------------------------------------
# Checks, before any simulation starts
# --------------------------------------------------------------------------------------


def batch_key(cfg: TrainConfig) -> str:
    """The config without its seed, as canonical JSON: runs with equal keys batch together."""
    d = to_dict(cfg)
    d.pop("seed")
    return json.dumps(d, sort_keys=True)


def check_batch(cfgs: Sequence[TrainConfig]) -> None:
    """Raise ``ValueError`` unless ``cfgs`` are >= 1 configs that differ only in ``seed``.

    The message names the first field that differs (and the configs' positions), a repeated
    seed, or an algorithm the batched learner does not train.
    """
    if len(cfgs) < 1:
        raise ValueError("batch_seeds must be >= 1: a batch needs at least one config")
    bad = [i for i, c in enumerate(cfgs) if not isinstance(c, TrainConfig)]
    if bad:
        raise ValueError(f"cfgs must be TrainConfig objects; items {bad} are not")
    if cfgs[0].algo not in BATCH_ALGOS:
        raise ValueError(f"algo={cfgs[0].algo!r} cannot be batched (the batched learner "
                         f"trains {', '.join(BATCH_ALGOS)}); use batch_seeds=1")
    ref = _flatten(to_dict(cfgs[0]))
    for i, c in enumerate(cfgs[1:], start=1):
        d = _flatten(to_dict(c))
        diff = sorted(k for k in d.keys() | ref.keys() if k != "seed" and d.get(k) != ref.get(k))
        if diff:
            k = diff[0]
            raise ValueError(f"the configs of a batch must differ only in seed: cfgs[{i}] "
                             f"has {k}={d.get(k)!r}, cfgs[0] has {k}={ref.get(k)!r}"
                             + (f" (and {len(diff) - 1} more field(s))" if len(diff) > 1
                                else ""))
    seeds = [c.seed for c in cfgs]
    dup = sorted({s for s in seeds if seeds.count(s) > 1})
    if dup:
        raise ValueError(f"seed {dup[0]} appears more than once in the batch; each seed is "
                         f"one run")


def _available_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (None where there is none)."""
    from replication.params import available_memory_bytes

    return available_memory_bytes()


def seed_bytes(cfg: TrainConfig) -> int:
    """Peak memory of one seed of a batch: its replay memory twice (a checkpoint copies it)
    and its environment worker; the networks (a few MB) are in the margin."""
    from replication.params import replay_row_bytes

    replay = cfg.agent.buffer_size * replay_row_bytes(2 + 2 * cfg.env.scenario.n_cells)
    return 2 * replay + WORKER_BYTES


def check_memory(cfg: TrainConfig, k: int, available: int | None = None) -> None:
    """Raise ``ValueError`` if ``k`` seeds of ``cfg`` need more memory than is available.

    Args:
        cfg: the batch's config (any seed).
        k: seeds in the batch (``batch_seeds``).
        available: bytes available (default: the system's MemAvailable; unknown: no check).
    """
    from replication.config import MAX_SEEDS

    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_SEEDS:
        raise ValueError(f"batch_seeds must be an integer in [1, {MAX_SEEDS}], got {k!r}")
    available = _available_bytes() if available is None else available
    if available is None:
        return
    per = seed_bytes(cfg)
    need = k * per
    if need > available:
        fit = max(available // per, 0)
        raise ValueError(
            f"batch_seeds={k} needs about {need / 2**30:.1f} GiB ({per / 2**20:.0f} MiB per "
            f"seed: replay memory of agent.buffer_size={cfg.agent.buffer_size} and its "
            f"checkpoint copy, one SUMO worker), but {available / 2**30:.1f} GiB are "
            f"available; use batch_seeds <= {fit}" if fit >= 1 else
            f"batch_seeds={k} needs about {need / 2**30:.1f} GiB ({per / 2**20:.0f} MiB per "
            f"seed, agent.buffer_size={cfg.agent.buffer_size}), but only "
            f"{available / 2**30:.1f} GiB are available: not even one seed fits")


def group_by_seed(cfgs: Sequence[TrainConfig], batch_seeds: int) -> list[list[int]]:
    """Indices of ``cfgs`` in batches of <= ``batch_seeds`` configs differing only in seed.

    Configs the batched learner does not train (``sb3_dqn``) are batches of one. The order
    of first appearance is kept (within a batch: the order of ``cfgs``).
    """
    if isinstance(batch_seeds, bool) or not isinstance(batch_seeds, int) or batch_seeds < 1:
        raise ValueError(f"batch_seeds must be an integer >= 1, got {batch_seeds!r}")
    groups: dict[str, list[int]] = {}
    out: list[list[int]] = []
    for i, c in enumerate(cfgs):
        if c.algo not in BATCH_ALGOS or batch_seeds == 1:
            out.append([i])
            continue
        key = batch_key(c)
        g = groups.get(key)
        if g is None or len(g) >= batch_seeds:
            g = groups[key] = [i]
            out.append(g)
        else:
            g.append(i)
    return out


# --------------------------------------------------------------------------------------
# Environment workers
# --------------------------------------------------------------------------------------


def _default_env(env_cfg: Any) -> Any:
    from replication.sim.env import PlatoonEnv

    return PlatoonEnv(env_cfg)


def _worker_main(conn: Any, env_fn: Callable | None, env_cfg: Any) -> None:
    """The worker process: build the env, then answer ``reset``/``step``/``close``."""
    from replication.procs import guard_worker

    guard_worker()  # Ctrl-C is the parent's to handle; it ends with the parent, any signal
    env = None
    try:
        env = (env_fn or _default_env)(env_cfg)
        conn.send(("ok", (env.observation_space, env.action_space)))
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                conn.send(("ok", env.step(arg)))
            elif cmd == "reset":
                conn.send(("ok", env.reset(seed=arg)))
            else:
                break
    except (EOFError, KeyboardInterrupt):
        pass  # the parent went away
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which names the seed
        with contextlib.suppress(Exception):
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        if env is not None:
            with contextlib.suppress(Exception):
                env.close()
        conn.close()


class EnvWorker:
    """One environment in its own ``spawn`` process, driven over a pipe.

    ``send_reset(seed)`` / ``send_step(action)`` return at once; ``recv()`` waits for the
    reply (``(obs, info)`` or ``(obs, r, terminated, truncated, info)``) and raises
    :class:`WorkerDied` if the worker failed (with its traceback) or exited.
    """

    def __init__(self, env_fn: Callable | None, env_cfg: Any, name: str) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.name = name
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, env_fn, env_cfg),
                                daemon=True, name=f"env-{name}")
        self.proc.start()
        child.close()

    def spaces(self) -> tuple[Any, Any]:
        """(observation_space, action_space), once the env is built."""
        return self.recv()

    def send_reset(self, seed: int) -> None:
        self._send(("reset", seed))

    def send_step(self, action: int) -> None:
        self._send(("step", action))

    def _send(self, msg: tuple) -> None:
        try:
            self.conn.send(msg)
        except (BrokenPipeError, ConnectionError, OSError) as exc:
            raise WorkerDied(self._died(f"its pipe is closed ({exc})")) from None

    def recv(self) -> Any:
        try:
            kind, value = self.conn.recv()
        except (EOFError, ConnectionError, OSError):
            raise WorkerDied(self._died("it exited")) from None
        if kind == "error":
            raise WorkerDied(f"the environment worker {self.name} failed: {value}")
        return value

    def _died(self, what: str) -> str:
        self.proc.join(timeout=1.0)
        code = self.proc.exitcode
        return (f"the environment worker {self.name} died: {what}"
                + (f" (exit code {code})" if code is not None else ""))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.send(("close", None))
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=5.0)
        self.conn.close()


# --------------------------------------------------------------------------------------
# One seed of the batch
# --------------------------------------------------------------------------------------


@dataclass
class _Seed:
    """The state of one seed's run: its folder, agent, worker, counters and episode."""

    cfg: TrainConfig
    run_dir: Path
    worker: EnvWorker | None = None
    agent: Any = None
    torch_rng: Any = None
    rows: list = field(default_factory=list)
    step: int = 0
    episode: int = 0
    elapsed_before: float = 0.0
    next_ckpt: int = 0
    obs: Any = None  # None: the next episode has to be reset
    reward: float = 0.0
    length: int = 0
    losses: list = field(default_factory=list)
    sums: dict = field(default_factory=dict)
    seen: set = field(default_factory=set)
    action: int = 0
    result: tuple = ()  # the last env.step reply
    wall: float = 0.0  # training seconds when the budget was reached
    evaluator: Any = None  # its PolicyEvaluator (policy_eval.csv), or None
    active: bool = True
    error: BaseException | None = None

    @property
    def label(self) -> str:
        return f"seed {self.cfg.seed} ({self.run_dir})"

    def start_episode(self, obs: Any) -> None:
        self.obs, self.reward, self.length, self.losses = obs, 0.0, 0, []
        self.sums, self.seen = dict.fromkeys(INFO_KEYS, 0.0), set()


def run_batched(cfgs: Sequence[TrainConfig], run_dirs: Sequence[Path] | None = None,
                env_fn: Callable[[Any], Any] | None = None,
                model_fn: Callable[[Any, Any], Any] | None = None,
                progress: bool = True, policy_eval: Any = None) -> list[Path]:
    """Train the runs of ``cfgs`` (equal but for the seed) together; resumable.

    Args:
        cfgs: K >= 1 configs that differ only in ``seed``.
        run_dirs: a folder per config; default :func:`default_run_dir` (the sequential
            runner's name, so either runner reuses or resumes the other's runs).
        env_fn: ``env_fn(cfg.env) -> gymnasium.Env``, called in each worker process (must
            pickle: a top-level function); default ``PlatoonEnv(cfg.env)``.
        model_fn: as for :func:`~replication.training.train.run_training`.
        progress: show one tqdm progress bar for the batch.
        policy_eval: a :class:`~replication.training.policy_eval.PolicyEval`: every seed
            evaluates its greedy policy on held-out states during training, in its own
            evaluation worker, exactly as a run trained alone does (``policy_eval.csv``;
            observation only: the runs' results are unchanged).

    Returns:
        The run folders, in the order of ``cfgs``. Finished runs are reused, not recomputed.

    Raises:
        ValueError: not a batch (the message names the field), or a K whose memory the
            machine cannot hold, before any simulation starts.
        ConfigMismatchError, RunLockedError, ManifestMismatchError: as ``run_training``.
        BatchedRunError: a seed's worker died or its training diverged; the others were
            checkpointed at the end of their current episode.
    """
    cfgs = list(cfgs)
    check_batch(cfgs)
    dirs = [Path(d) for d in run_dirs] if run_dirs is not None else [default_run_dir(c)
                                                                     for c in cfgs]
    if len(dirs) != len(cfgs):
        raise ValueError(f"run_dirs must have one folder per config: {len(dirs)} folders for "
                         f"{len(cfgs)} configs")
    resolved = [d.resolve() for d in dirs]
    if len(set(resolved)) != len(resolved):
        raise ValueError("cfgs/run_dirs give the same run folder more than once")
    check_memory(cfgs[0], len(cfgs))
    if policy_eval is not None:
        for c in cfgs:
            policy_eval.check(c)
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    todo = []
    for c, d in zip(cfgs, dirs, strict=True):
        if (d / "done.json").exists():
            _reuse(d, c)
        else:
            todo.append(_Seed(c, d))
    if not todo:
        return dirs
    with contextlib.ExitStack() as locks:
        for s in todo:
            locks.enter_context(run_lock(s.run_dir))
        pending = []
        for s in todo:
            if (s.run_dir / "done.json").exists():  # finished by the lock's previous holder
                _reuse(s.run_dir, s.cfg)
            else:
                _check_config(s.run_dir, s.cfg)
                check_unfinished(s.run_dir)
                pending.append(s)
        if pending:
            _train_batch(pending, env_fn, model_fn, progress, policy_eval)
    return dirs


def _train_batch(seeds: list[_Seed], env_fn: Callable | None, model_fn: Callable | None,
                 progress: bool, policy_eval: Any = None) -> None:
    """Start the workers and agents, resume, run the loop, finish or report failures."""
    # text (not tqdm.auto's widget), so an executed notebook keeps the final state
    from tqdm import tqdm

    from replication.agents.batched import BatchedLearner, torch_rng_state
    from replication.agents.dqn import seed_torch
    from replication.training.policy_eval import PolicyEvaluator

    total = seeds[0].cfg.total_steps
    bar = learner = None
    try:
        for s in seeds:  # all workers start (and build their env) at once
            s.worker = EnvWorker(env_fn, s.cfg.env, f"of seed {s.cfg.seed} ({s.run_dir})")
            s.evaluator = PolicyEvaluator.start(policy_eval, s.cfg, s.run_dir)
        for s in seeds:
            obs_space, act_space = s.worker.spaces()
            seed_torch(s.cfg.seed)  # as run_training: the agent's global torch state
            s.agent = _make_agent(s.cfg, types.SimpleNamespace(
                observation_space=obs_space, action_space=act_space), model_fn)
            s.rows, s.step, s.episode, s.elapsed_before = _resume(
                s.cfg, s.agent, s.run_dir / "checkpoint.pt", s.run_dir)
            s.torch_rng = torch_rng_state()
            _write_metrics(s.run_dir / "metrics.csv", s.rows)
            every = s.cfg.checkpoint_every
            s.next_ckpt = (s.step // every + 1) * every
        learner = BatchedLearner([s.agent for s in seeds]) if len(seeds) > 1 else None
        bar = tqdm(total=total * len(seeds), initial=sum(s.step for s in seeds),
                   disable=not progress, unit="step", smoothing=0.05,
                   desc=f"{seeds[0].cfg.algo} seeds {','.join(str(s.cfg.seed) for s in seeds)}")
        _loop(seeds, learner, bar, time.perf_counter())
        for s in seeds:  # policy_eval.csv complete before the manifest, as run_training
            if s.evaluator is not None and s.error is None and s.step >= total:
                s.evaluator.finish(s.agent, s.step)
    finally:
        if bar is not None:
            bar.close()
        for s in seeds:
            if s.worker is not None:
                s.worker.close()
            if s.evaluator is not None:
                s.evaluator.close()
        if learner is not None:
            learner.release()
    failed = [s for s in seeds if s.error is not None]
    for s in seeds:
        if s.error is None and s.step >= total:
            _finish(s, len(seeds))
    if failed:
        lines = "\n".join(f"  {s.label}: {s.error}" for s in failed)
        others = [s for s in seeds if s.error is None and s.step < total]
        raise BatchedRunError(
            f"{len(failed)} of {len(seeds)} seeds of the batch failed:\n{lines}\n"
            + (f"the other seeds ({', '.join(str(s.cfg.seed) for s in others)}) were "
               f"checkpointed at the end of their episode; " if others else "")
            + "run the batch again to resume every seed") from failed[0].error


def _loop(seeds: list[_Seed], learner: Any, bar: Any, t0: float) -> None:
    """Step the seeds until each reaches the budget (or, after a failure, an episode end)."""
    total = seeds[0].cfg.total_steps
    while True:
        live = [s for s in seeds if s.active and s.step < total]
        if not live:
            return
        now = min(s.step for s in live)
        group = _reset_and_step([s for s in live if s.step == now])  # furthest behind
        draining = any(s.error is not None for s in seeds)
        fused = learner is not None and len(group) == len(seeds) and not draining
        for s in group:  # store the transition (the sequential agents' observe does it)
            if fused:
                o2, r, term, _, _ = s.result
                s.agent.buffer.add(s.obs, s.action, float(r), o2, bool(term))
        if fused:
            outs = learner.learn([s.result[0] for s in group], now)
        else:
            outs = [s.agent.observe(s.obs, s.action, float(s.result[1]), s.result[0],
                                    bool(s.result[2]), s.step) for s in group]
        for s, out in zip(group, outs, strict=True):
            _after_step(s, out, bar, t0, draining)


def _reset_and_step(group: list[_Seed]) -> list[_Seed]:
    """Reset the seeds that start an episode, act, step every env; the seeds that stepped.

    Resets are sent first and the other seeds' steps while they run, so the K simulations
    work concurrently; a worker that fails takes its seed out (``error`` set)."""
    resetting = [s for s in group if s.obs is None]
    for s in resetting:
        _guard(s, lambda s=s: s.worker.send_reset(episode_seed(s.cfg.seed, s.episode)))
    ready = [s for s in group if s.obs is not None]
    for s in ready:
        s.action = s.agent.act(s.obs, s.step)
        _guard(s, lambda s=s: s.worker.send_step(s.action))
    for s in resetting:
        if s.error is None and _guard(s, lambda s=s: s.start_episode(s.worker.recv()[0])):
            s.action = s.agent.act(s.obs, s.step)
            _guard(s, lambda s=s: s.worker.send_step(s.action))
    stepped = []
    for s in group:
        if s.error is None and _guard(s, lambda s=s: setattr(s, "result", s.worker.recv())):
            stepped.append(s)
    return stepped


def _guard(s: _Seed, fn: Callable[[], Any]) -> bool:
    """Run ``fn``; a :class:`WorkerDied` stops seed ``s`` (recorded) instead of the batch."""
    if s.error is not None:
        return False
    try:
        fn()
    except WorkerDied as exc:
        s.error, s.active = exc, False
        return False
    return True


def _after_step(s: _Seed, out: dict[str, float], bar: Any, t0: float, draining: bool) -> None:
    """The bookkeeping of ``train._episode`` after one real step of seed ``s``."""
    from replication.agents.batched import detached_state
    from replication.agents.dqn import linear_epsilon

    o2, r, terminated, truncated, info = s.result
    cfg = s.cfg
    try:
        if math.isinf(out["loss"]):
            _check_finite(s.agent, out["loss"], s.step, s.episode, s.run_dir)
        if not math.isnan(out["loss"]):
            s.losses.append(out["loss"])
        s.reward += float(r)
        for k in INFO_KEYS:
            if k in info:
                s.sums[k] += float(info[k])
                s.seen.add(k)
        s.step += 1
        s.length += 1
        s.obs = o2
        bar.update(1)
        ended = terminated or truncated
        if s.step >= cfg.total_steps:
            s.wall = s.elapsed_before + time.perf_counter() - t0
        if not (ended or s.step >= cfg.total_steps):
            return
        _check_finite(s.agent, 0.0, s.step, s.episode, s.run_dir)
    except TrainingDiverged as exc:
        s.error, s.active = exc, False
        return
    s.obs = None
    if not ended:
        return  # the budget ended the episode: it is not logged
    row = {"episode": s.episode, "step": s.step, "reward": s.reward,
           **{k: (s.sums[k] if k in s.seen else math.nan) for k in INFO_KEYS},
           "length": s.length, "timed_out": bool(truncated and not terminated),
           "epsilon": linear_epsilon(s.step - 1, cfg.agent),
           "loss": float(np.mean(s.losses)) if s.losses else math.nan,
           "wall_time": s.elapsed_before + time.perf_counter() - t0}
    s.rows.append(row)
    _append_metrics(s.run_dir / "metrics.csv", row)
    s.episode += 1
    if s.evaluator is not None:
        s.evaluator.after_episode(s.agent, s.step)
    if (s.step >= s.next_ckpt or draining) and s.step < cfg.total_steps:
        if s.evaluator is not None:
            s.evaluator.sync()  # evaluations up to here are in the file first
        state = detached_state(s.agent, s.torch_rng)
        save_checkpoint({"version": CHECKPOINT_VERSION, "config": to_json(cfg),
                         "agent": state, "metrics": s.rows, "step": s.step,
                         "episode": s.episode, "wall_time": row["wall_time"]},
                        s.run_dir / "checkpoint.pt")
        every = cfg.checkpoint_every
        s.next_ckpt = (s.step // every + 1) * every
    if draining:
        s.active = False  # checkpointed at its episode end; resumed by the next run


def _finish(s: _Seed, k: int) -> None:
    """``train._finish`` for one seed, with ``trainer`` and ``batch_seeds`` in done.json."""
    agent, run_dir = s.agent, s.run_dir
    agent.save_policy(run_dir / "policy.pt")
    model = getattr(agent, "model", None)
    if model is not None and hasattr(model, "params"):
        with atomic_path(run_dir / "model_params.npz") as tmp:
            np.savez(tmp, **{key: np.asarray(v) for key, v in model.params().items()})
    done = json.dumps({"steps": s.step, "episodes": s.episode, "wall_time": s.wall,
                       "config_hash": config_hash(s.cfg), "trainer": "batched",
                       "batch_seeds": k}, indent=2)
    record_finished(run_dir, {"done.json": hashlib.sha256(done.encode()).hexdigest()})
    atomic_write_text(run_dir / "done.json", done)
    (run_dir / "checkpoint.pt").unlink(missing_ok=True)
