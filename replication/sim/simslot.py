"""One simulation per process, enforced: libsumo's one SUMO belongs to one open owner.

libsumo holds a single simulation per process: starting a second one silently replaces the
first, and whoever still holds the first then steps the second's SUMO. So
:meth:`replication.sim.sumo_sim.Simulation.start` calls :func:`check_free`, which raises
:class:`SimulationInUseError` while another simulation of this process is running and its
owner is still open: a :class:`~replication.sim.env.PlatoonEnv` that was reset and not closed
(bound with :func:`bind`), or a bare ``Simulation`` that was started and not closed.

Closed (or garbage-collected) environments do not count, so code that makes environments
one after another, closing each, works as before; several environments at once need one
process each, started fresh: Stable-Baselines3's ``SubprocVecEnv`` (``forkserver`` by default),
or ``gymnasium.make_vec(..., vectorization_mode="async", vector_kwargs={"context": "spawn"})``.
Under Linux's default ``fork`` a worker inherits the parent's open environment, so it is
refused while the parent holds one (the message says so).
"""

from __future__ import annotations

import os
import weakref
from typing import Any

__all__ = ["SimulationInUseError", "bind", "check_free", "HOW_TO_RUN_SEVERAL"]

HOW_TO_RUN_SEVERAL = (
    "run each environment in its own freshly started process: Stable-Baselines3's "
    "SubprocVecEnv, or gymnasium.make_vec('replication/Platoon-v0', num_envs=N, "
    "vectorization_mode='async', vector_kwargs={'context': 'spawn'}) "
    "(gymnasium.vector.AsyncVectorEnv with the spawn context: under Linux's default fork a "
    "worker inherits this process's open environment), and training runs with "
    "replication.training.parallel.run_many")


class SimulationInUseError(RuntimeError):
    """This process's one SUMO simulation is held by another open environment."""


_OWNERS: weakref.WeakKeyDictionary[Any, weakref.ref] = weakref.WeakKeyDictionary()
_PIDS: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()
"""The process each simulation was bound in (a forked child inherits the parent's)."""


def bind(sim: Any, owner: Any) -> None:
    """Record that ``owner`` (an environment, which keeps ``owner._sim``) holds ``sim``."""
    _OWNERS[sim] = weakref.ref(owner)
    _PIDS[sim] = os.getpid()


def check_free(sim: Any, active: list[Any]) -> None:
    """Raise unless every running simulation in ``active`` other than ``sim`` is abandoned.

    Args:
        sim: the simulation about to start.
        active: the process's started simulations (``sumo_sim._ACTIVE``).
    """
    for other in active:
        if other is sim or not getattr(other, "running", False):
            continue
        ref = _OWNERS.get(other)
        owner = ref() if ref is not None else None
        if ref is not None and (owner is None or getattr(owner, "_sim", None) is not other):
            continue  # its environment was closed or dropped: nobody can step it any more
        holder = (f"a {type(owner).__name__} that was reset and not closed" if owner is not None
                  else f"a Simulation of {getattr(other.files, 'folder', '?')} that was "
                       f"started and not closed")
        wanted = _OWNERS.get(sim)
        who = type(wanted()).__name__ if wanted is not None and wanted() is not None else \
            "simulation"
        forked = _PIDS.get(other, os.getpid()) != os.getpid()
        origin = (" (this process was forked from one that holds it: start the workers "
                  "with the spawn or forkserver context, or close it before they start)"
                  if forked else "")
        raise SimulationInUseError(
            f"cannot start a second SUMO {who} in this process: its one libsumo simulation "
            f"is held by {holder}{origin} (libsumo runs one simulation per process, so both "
            f"would drive the same SUMO); close the first (env.close()) before using "
            f"another, or {HOW_TO_RUN_SEVERAL}")
