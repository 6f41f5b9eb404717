"""Run many training runs in parallel, one run per process.

libsumo allows one simulation per process, so every run gets its own process:
``backend="process"`` uses a ``ProcessPoolExecutor`` with the ``spawn`` start method on
this machine; ``backend="ray"`` submits one Ray task per run (``pip install .[ray]``) to a
local Ray instance or to the cluster at ``ray_address``. On a cluster the run folders
must be on a file system shared by all nodes.

Each run is :func:`replication.training.train.run_training` with ``progress=False``, so finished
runs are skipped and interrupted runs resume from their checkpoint.

Runs that differ only in their seed are trained together (``batch_seeds``): one job per
batch runs :func:`replication.training.batched.run_batched`, one learner for the batch's
seeds and one SUMO worker process per seed. The results are bit for bit those of the
runs trained one at a time (``tests/test_batched.py``). ``batch_seeds=1`` (the default)
trains every run on its own as before: on this shared 2-core machine a batch was not
reliably faster on the SUMO road (between 0.7x and 1.4x per seed, docs/benchmarks.md).
``batch_seeds=K`` batches up to K seeds; ``batch_seeds=None`` splits every group of
seed-only variants into ``n_workers`` jobs at most, each of at most :data:`AUTO_BATCH`
seeds.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from replication.config import ConfigError, TrainConfig

__all__ = ["BACKENDS", "AUTO_BATCH", "plan_batches", "run_many"]

BACKENDS = ("process", "ray")

AUTO_BATCH = 10
"""Largest batch ``batch_seeds=None`` forms (a study variant's ten seeds)."""


def _run_one(cfg: TrainConfig, run_dir: str | None, env_fn: Callable | None,
             model_fn: Callable | None, policy_eval: Any = None) -> str:
    """Worker: one training run (top-level, so that it pickles under spawn and Ray)."""
    from replication.training.train import run_training

    return str(run_training(cfg, Path(run_dir) if run_dir is not None else None,
                            env_fn=env_fn, model_fn=model_fn, progress=False,
                            policy_eval=policy_eval))


def _run_batch(cfgs: list[TrainConfig], run_dirs: list[str], env_fn: Callable | None,
               model_fn: Callable | None, policy_eval: Any = None) -> list[Any]:
    """Worker: one batch of seeds (:func:`run_batched`); per run its folder or its error."""
    from replication.training.batched import run_batched

    try:
        return [str(d) for d in run_batched(cfgs, [Path(d) for d in run_dirs], env_fn=env_fn,
                                            model_fn=model_fn, progress=False,
                                            policy_eval=policy_eval)]
    except Exception as e:  # noqa: BLE001 - per run: the finished ones are kept
        return [d if (Path(d) / "done.json").exists() else e for d in run_dirs]


def plan_batches(cfgs: list[TrainConfig], batch_seeds: int | None, n_workers: int
                 ) -> list[list[int]]:
    """The jobs of :func:`run_many`: lists of indices of ``cfgs`` trained together.

    Args:
        cfgs: the runs.
        batch_seeds: most seeds per batch; None: at most :data:`AUTO_BATCH`, and small
            enough that the batches of each group of seed-only variants keep ``n_workers``
            processes busy (a group of 6 seeds on 3 workers: 3 batches of 2).
        n_workers: parallel jobs.
    """
    from replication.training.batched import batch_key, group_by_seed

    if batch_seeds is not None:
        return group_by_seed(cfgs, batch_seeds)
    sizes: dict[str, int] = {}
    for c in cfgs:
        sizes[batch_key(c)] = sizes.get(batch_key(c), 0) + 1
    out: list[list[int]] = []
    for key in dict.fromkeys(batch_key(c) for c in cfgs):
        idx = [i for i, c in enumerate(cfgs) if batch_key(c) == key]
        k = min(AUTO_BATCH, max(1, math.ceil(sizes[key] / n_workers)))
        out += [[idx[j] for j in g] for g in group_by_seed([cfgs[i] for i in idx], k)]
    return sorted(out)


def run_many(cfgs: list[TrainConfig], n_workers: int | None = None, backend: str = "process",
             ray_address: str | None = None, *, run_dirs: list[Path] | None = None,
             env_fn: Callable[[Any], Any] | None = None,
             model_fn: Callable[[Any, Any], Any] | None = None,
             batch_seeds: int | None = 1, policy_eval: Any = None) -> list[Path]:
    """Train every config of ``cfgs``, each seed batch in its own process; returns their
    run folders.

    Args:
        cfgs: the runs.
        n_workers: processes run at once (``process``) or Ray CPUs of a local instance;
            default ``min(len(cfgs), os.cpu_count())``.
        backend: ``"process"`` or ``"ray"``.
        ray_address: address of a running Ray cluster (``backend="ray"``); None starts a
            local instance.
        run_dirs: a folder per config; default :func:`replication.training.train.default_run_dir`.
        env_fn, model_fn: as for :func:`~replication.training.train.run_training`; must be
            picklable (top-level functions of an importable module).
        batch_seeds: most runs differing only in their seed trained together in one job
            (:func:`replication.training.batched.run_batched`); 1: every run on its own;
            None: :func:`plan_batches`' choice.
        policy_eval: a :class:`replication.training.policy_eval.PolicyEval`: every run
            evaluates its greedy policy on held-out states during training
            (``policy_eval.csv``; observation only, the run's results are unchanged), also
            the seeds of a batch (each with its own evaluation worker).

    Returns:
        The run folders, in the order of ``cfgs``.

    Raises:
        ValueError: invalid argument (the message names it), also a ``batch_seeds`` whose
            seeds the machine's memory cannot hold.
        ImportError: ``backend="ray"`` without Ray installed.
        RuntimeError: some runs failed (after all the others finished).
    """
    cfgs = list(cfgs)
    dirs = _checked_dirs(cfgs, n_workers, backend, ray_address, run_dirs)
    if not cfgs:
        return []
    n = n_workers if n_workers is not None else min(len(cfgs), os.cpu_count() or 1)
    batches = plan_batches(cfgs, batch_seeds, n)
    _check_batches(cfgs, batches)
    if policy_eval is not None:
        for c in cfgs:
            policy_eval.check(c)
    jobs = [((_run_one, cfgs[b[0]], str(dirs[b[0]]), env_fn, model_fn, policy_eval)
             if len(b) == 1 else
             (_run_batch, [cfgs[i] for i in b], [str(dirs[i]) for i in b], env_fn, model_fn,
              policy_eval))
            for b in batches]
    if backend == "process":
        out = _run_processes(jobs, n)
    else:
        out = _run_ray(jobs, n, ray_address)
    results: list[Any] = [None] * len(cfgs)
    for b, res in zip(batches, out, strict=True):
        if len(b) == 1:
            results[b[0]] = res
        else:
            for i, r in zip(b, res if isinstance(res, list) else [res] * len(b), strict=True):
                results[i] = r
    failed = [(str(d), e) for d, e in zip(dirs, results, strict=True)
              if isinstance(e, BaseException)]
    if failed:
        lines = "\n".join(f"  {d}: {type(e).__name__}: {e}" for d, e in failed)
        raise RuntimeError(f"{len(failed)} of {len(cfgs)} runs failed:\n{lines}") from failed[0][1]
    return [Path(r) for r in results]


def _checked_dirs(cfgs: list[TrainConfig], n_workers: int | None, backend: str,
                  ray_address: str | None, run_dirs: list[Path] | None) -> list[Path]:
    """The run folders, once every argument of :func:`run_many` is checked."""
    from replication.training.train import default_run_dir

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(map(repr, BACKENDS))}; "
                         f"got {backend!r}")
    if n_workers is not None and (isinstance(n_workers, bool) or not isinstance(n_workers, int)
                                  or n_workers < 1):
        raise ValueError(f"n_workers must be an integer >= 1 or None, got {n_workers!r}")
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address is only used with backend='ray', got "
                         f"backend={backend!r}")
    bad = [i for i, c in enumerate(cfgs) if not isinstance(c, TrainConfig)]
    if bad:
        raise ValueError(f"cfgs must be TrainConfig objects; items {bad} are not")
    if run_dirs is not None and len(run_dirs) != len(cfgs):
        raise ValueError(f"run_dirs must have one folder per config: {len(run_dirs)} folders "
                         f"for {len(cfgs)} configs")
    dirs = [Path(d) for d in run_dirs] if run_dirs is not None else [default_run_dir(c)
                                                                     for c in cfgs]
    resolved = [d.resolve() for d in dirs]
    dup = sorted({str(d) for d in resolved if resolved.count(d) > 1})
    if dup:
        raise ValueError(f"cfgs/run_dirs give the same run folder more than once: {dup}")
    return dirs


def _check_batches(cfgs: list[TrainConfig], batches: list[list[int]]) -> None:
    """Every batch's memory, before any job starts (``ValueError`` naming batch_seeds)."""
    from replication.training.batched import check_memory

    for b in batches:
        if len(b) > 1:
            check_memory(cfgs[b[0]], len(b))


def _run_processes(jobs: list[tuple], n: int) -> list[Any]:
    """Every job in a pool of ``n`` spawned processes, with a progress bar of finished jobs
    (a training run or a batch of seeds; finished runs are skipped in an instant)."""
    import sys
    from concurrent.futures import as_completed

    # text (not tqdm.auto's widget), so an executed notebook keeps the final state
    from tqdm import tqdm

    from replication.procs import guard_interruptible_worker, run_task

    ctx = multiprocessing.get_context("spawn")  # workers end with this process (any signal);
    # Ctrl-C stops the runs under way (resumed from their checkpoints) without a traceback
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx,
                             initializer=guard_interruptible_worker) as pool:
        futures = [pool.submit(run_task, *job) for job in jobs]
        with tqdm(total=len(futures), desc="training runs", unit="run", file=sys.stderr,
                  mininterval=5.0, disable=len(futures) < 2) as bar:
            for _ in as_completed(futures):
                bar.update()
        out: list[Any] = []
        for fut in futures:
            try:
                out.append(fut.result())
            except Exception as e:  # noqa: BLE001 - reported together below
                out.append(e)
        return out


RAY_CONNECT_TIMEOUT_S = 10.0
"""Seconds to wait for a Ray cluster's address to answer before giving up."""


def probe_ray_address(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`ConfigError` unless ``HOST:PORT`` (or ``ray://HOST:PORT``) answers as a
    gRPC server (Ray's GCS or client server) within ``timeout_s`` (``auto`` and ``local``
    are left to Ray)."""
    import socket

    text = address.strip()
    if text in ("auto", "local"):
        return
    hostport = text.split("://", 1)[1] if "://" in text else text
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--ray-address must be HOST:PORT (or ray://HOST:PORT, auto), got "
                          f"{address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            sock.sendall(_H2_PREFACE)  # Ray's GCS and client server speak gRPC (HTTP/2)
            head = _recv_exactly(sock, 9)
        why = None if len(head) == 9 and head[3] == 0x04 else "no gRPC answer"
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
    if why is not None:
        raise ConfigError(f"no Ray cluster answers at {address} ({why}, waited at most "
                          f"{timeout_s:g} s); start it (ray start --head --port {port}) or "
                          f"give the right --ray-address")


_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
"""HTTP/2's client preface and an empty SETTINGS frame: a gRPC server answers with its own
SETTINGS frame (type 4)."""


def _recv_exactly(sock: Any, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _run_ray(jobs: list[tuple], n: int, ray_address: str | None) -> list[Any]:
    try:
        import ray
    except ImportError as e:
        raise ImportError("backend='ray' needs Ray: pip install .[ray]") from e
    if not ray.is_initialized():
        if ray_address is None:
            ray.init(num_cpus=n)
        else:
            probe_ray_address(ray_address, RAY_CONNECT_TIMEOUT_S)  # Ray would wait silently
            ray.init(address=ray_address)
    tasks = {fn: ray.remote(num_cpus=1)(fn) for fn in (_run_one, _run_batch)}
    refs = [tasks[job[0]].remote(*job[1:]) for job in jobs]
    out: list[Any] = []
    for ref in refs:
        try:
            out.append(ray.get(ref))
        except Exception as e:  # noqa: BLE001 - reported together below
            out.append(e)
    return out
