"""The greedy policy's own learning curve: held-out evaluations during training.

At the first episode end after every ``every`` real steps, the training process writes a
snapshot of its greedy policy (:meth:`DQNAgent.save_policy`, which reads the Q network and
draws no random number) and hands it to a **separate worker process**; that process has its
own SUMO (libsumo allows one simulation per process) and drives the snapshot on a fixed set
of held-out warm-up states (the evaluation's: scenario seed + :data:`HELD_OUT_SEED_OFFSET`,
warm-up indices ``episodes``), greedy, no learning. The training simulation, its random
streams and everything it writes are untouched, so a run's ``metrics.csv`` and
``policy.pt`` are the same to the bit with or without it (``tests/test_policy_eval.py``).

The option only observes, so it is **not a field of any hashed config**: it is the
:class:`PolicyEval` argument of :func:`replication.training.train.run_training` (default
off), and a run's folder name does not depend on it. Its output is ``policy_eval.csv`` in the
run folder (:data:`EVAL_COLUMNS`, one row per checkpoint and held-out state), recorded in the
finished run's manifest. At every training checkpoint the trainer first waits for the pending
evaluations, so a run interrupted and resumed loses none (the resumed run passes the later
evaluation points again, deterministically, and skips those already in the file).

Hook (also for other trainers, e.g. a batched one): ``ev = PolicyEvaluator.start(spec, cfg,
run_dir)`` (None when ``spec`` is None), then ``ev.after_episode(agent, step)`` after every
finished episode, ``ev.sync()`` before every checkpoint and ``ev.finish(agent, step)`` (the
final policy is the last point) before the run's manifest is recorded; ``ev.close()`` in a
``finally``. A finished run trained without it is given its curve by
:func:`replication.training.backfill.backfill_policy_eval`.
"""

from __future__ import annotations

import multiprocessing as mp
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from replication.config import ConfigError, EnvConfig, TrainConfig
from replication.io import atomic_to_csv

__all__ = ["PolicyEval", "PolicyEvaluator", "EVAL_COLUMNS", "EVAL_FILE", "HELD_OUT_SEED_OFFSET",
           "held_out_env", "evaluate_policy_file", "load_policy_eval"]

HELD_OUT_SEED_OFFSET = 1000
"""The held-out states' scenario seed offset: the evaluation's
(:data:`replication.pipeline.experiments.EVAL_SEED_OFFSET`, tested equal), so that the
policy's curve ends where the studies' evaluation of the final policy starts."""
EVAL_FILE = "policy_eval.csv"
EVAL_COLUMNS = ["eval", "step", "episode", "steps", "arrived", "timed_out", "reward",
                "cpu_s"]
"""Columns of ``policy_eval.csv``: evaluation point (k: the first episode end after k x
every real steps), the real training step of the snapshot, the held-out warm-up index, the
episode's steps, whether it arrived or timed out, its reward, and the worker's CPU seconds
for it."""


@dataclass(frozen=True)
class PolicyEval:
    """Evaluate the greedy policy during training (observation only; not hashed)."""

    every: int = 2_500
    """Real steps between evaluation points."""
    episodes: tuple[int, ...] = (0, 1, 2, 3)
    """Held-out warm-up state indices driven at every point."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes", tuple(self.episodes))
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ConfigError(f"policy_eval every must be an integer >= 1, got {self.every!r}")
        if not self.episodes or any(isinstance(e, bool) or not isinstance(e, int) or e < 0
                                    for e in self.episodes):
            raise ConfigError(f"policy_eval episodes must be a non-empty tuple of integers "
                              f">= 0, got {self.episodes!r}")

    def check(self, cfg: TrainConfig) -> None:
        """Raises ConfigError for held-out indices the environment does not have."""
        top = cfg.env.n_warmup_states - 1
        bad = [e for e in self.episodes if e > top]
        if bad:
            raise ConfigError(f"policy_eval episodes must be in [0, {top}] (n_warmup_states "
                              f"{cfg.env.n_warmup_states}), got {bad}")


def held_out_env(env: EnvConfig) -> EnvConfig:
    """The training environment with the held-out warm-up states (scenario seed + 1000)."""
    import dataclasses

    return dataclasses.replace(env, scenario=dataclasses.replace(
        env.scenario, seed=env.scenario.seed + HELD_OUT_SEED_OFFSET))


def evaluate_policy_file(env: Any, policy_path: Path, episodes: tuple[int, ...]
                         ) -> list[dict[str, Any]]:
    """Drive a saved greedy policy on held-out warm-up states (in this process's SUMO).

    Returns:
        One dict per episode: ``episode, steps, arrived, timed_out, reward, cpu_s``.
    """
    from replication.agents.dqn import load_greedy_policy

    policy = load_greedy_policy(policy_path)
    rows = []
    for ep in episodes:
        t0 = time.process_time()
        obs, _ = env.reset(seed=int(ep), options={"warmup_index": int(ep)})
        reward, steps, term, trunc = 0.0, 0, False, False
        while not (term or trunc):
            obs, r, term, trunc, _ = env.step(policy(obs))
            reward += float(r)
            steps += 1
        rows.append({"episode": int(ep), "steps": steps, "arrived": bool(term),
                     "timed_out": bool(trunc and not term), "reward": reward,
                     "cpu_s": time.process_time() - t0})
    return rows


def _worker_main(env_cfg: EnvConfig, episodes: tuple[int, ...], inbox: Any, outbox: Any) -> None:
    """The worker process: one held-out environment, evaluations until ``None`` arrives
    (Ctrl-C is the trainer's; the worker ends with it whatever the signal:
    :func:`replication.procs.guard_worker`)."""
    from replication.procs import guard_worker

    guard_worker()
    from replication.agents.dqn import seed_torch
    from replication.sim.env import PlatoonEnv

    seed_torch(0)  # one thread; the greedy policy draws no random number
    env = None
    try:
        env = PlatoonEnv(env_cfg)
        while (job := inbox.get()) is not None:
            k, step, path = job
            rows = evaluate_policy_file(env, Path(path), episodes)
            outbox.put(("ok", k, step, rows))
    except Exception as exc:  # noqa: BLE001 - reported to the trainer, which raises
        outbox.put(("error", -1, -1, f"{type(exc).__name__}: {exc}"))
    finally:
        if env is not None:
            env.close()


class PolicyEvaluator:
    """The trainer's side of the held-out evaluations (see the module docstring)."""

    def __init__(self, spec: PolicyEval, cfg: TrainConfig, run_dir: Path) -> None:
        spec.check(cfg)
        self.spec, self.run_dir = spec, Path(run_dir)
        self.path = self.run_dir / EVAL_FILE
        self.snap_dir = self.run_dir / ".policy_eval"
        self.snap_dir.mkdir(exist_ok=True)
        old = load_policy_eval(self.run_dir)
        self.rows: list[dict[str, Any]] = old.to_dict("records") if old is not None else []
        self.done = {int(r["eval"]) for r in self.rows}
        self.pending: set[int] = set()
        ctx = mp.get_context("spawn")  # a fresh interpreter: its own libsumo
        self.inbox, self.outbox = ctx.Queue(), ctx.Queue()
        self.proc = ctx.Process(target=_worker_main,
                                args=(held_out_env(cfg.env), spec.episodes,
                                      self.inbox, self.outbox))
        self.proc.start()

    @classmethod
    def start(cls, spec: PolicyEval | None, cfg: TrainConfig, run_dir: Path
              ) -> PolicyEvaluator | None:
        """An evaluator for ``spec``, or None when ``spec`` is None (evaluation off)."""
        return None if spec is None else cls(spec, cfg, run_dir)

    def after_episode(self, agent: Any, step: int) -> None:
        """At an episode end: snapshot the policy if an evaluation point has passed, and
        collect finished evaluations."""
        self._submit(agent, step, step // self.spec.every)
        self._collect(block=False)

    def _submit(self, agent: Any, step: int, k: int) -> None:
        if k >= 1 and k not in self.done and k not in self.pending:
            path = self.snap_dir / f"policy-{k}.pt"
            agent.save_policy(path)  # reads the Q network; no random number drawn
            self.inbox.put((k, step, str(path)))
            self.pending.add(k)

    def _collect(self, block: bool) -> None:
        import queue

        changed = False
        while self.pending:
            try:
                msg = self.outbox.get(timeout=600) if block else self.outbox.get_nowait()
            except queue.Empty:
                if block:
                    raise RuntimeError(f"the policy evaluation worker of {self.run_dir} gave "
                                       f"no result within 10 min") from None
                break
            status, k, step, rows = msg
            if status != "ok":
                raise RuntimeError(f"the policy evaluation of {self.run_dir} failed: {rows}")
            self.pending.discard(k)
            self.done.add(k)
            self.rows += [{"eval": k, "step": step, **r} for r in rows]
            (self.snap_dir / f"policy-{k}.pt").unlink(missing_ok=True)
            changed = True
        if changed:
            df = pd.DataFrame(self.rows, columns=EVAL_COLUMNS).sort_values(["eval", "episode"])
            atomic_to_csv(df.reset_index(drop=True), self.path)

    def sync(self) -> None:
        """Wait for every pending evaluation and write them (before a training checkpoint)."""
        self._collect(block=True)

    def finish(self, agent: Any, step: int) -> None:
        """At the end of training: evaluate the final policy (the run's ``policy.pt``) as the
        last point (``ceil(step / every)``, unless that point was evaluated already), wait for
        the rest, stop the worker, drop the snapshots."""
        self._submit(agent, step, -(-step // self.spec.every))
        self.sync()
        self.close()

    def close(self) -> None:
        """Stop the worker (also after an error) and remove the snapshot folder."""
        if self.proc.is_alive():
            self.inbox.put(None)
            self.proc.join(timeout=30)
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join()
        shutil.rmtree(self.snap_dir, ignore_errors=True)


def load_policy_eval(run_dir: str | Path) -> pd.DataFrame | None:
    """A run's ``policy_eval.csv``, or None if it has none.

    A finished run's file is read through its manifest
    (:func:`replication.training.runfolder.finished_bytes`): an edited curve is never used.
    """
    import io

    from replication.training.runfolder import finished_bytes, read_manifest

    path = Path(run_dir) / EVAL_FILE
    if (Path(run_dir) / "done.json").exists():
        listed = EVAL_FILE in (read_manifest(Path(run_dir)) or {}).get("files", {})
        if not listed and not path.exists():
            return None
        return pd.read_csv(io.BytesIO(finished_bytes(Path(run_dir), EVAL_FILE)))
    return pd.read_csv(path) if path.exists() else None


