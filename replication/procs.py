"""Worker processes that end with their parent, whatever ends the parent.

Every process this project spawns for work (the evaluation's and the training's pools, the
limit search's and the calibration's, the held-out policy evaluator, the batched training's
environment workers) calls :func:`guard_worker` first: on Linux the kernel sends it SIGKILL
when its parent dies (``prctl(PR_SET_PDEATHSIG)``, through ``ctypes``), and on any system a
watchdog thread ends it within :data:`POLL_S` once its parent's pid is no longer its parent
(the fallback where ``prctl`` is missing, and for a parent that dies between the worker's
start and the ``prctl`` call). So a ``kill -9`` of ``reproduce`` (whose notebook kernel ends
itself when its parent goes, ipykernel's own poller), of ``evaluate`` or of ``study`` leaves
no worker behind (``tests/test_procs.py``).

Ctrl-C is the parent's to handle: a guarded worker ignores SIGINT (the terminal sends it to
the whole process group), so the parent prints its one-line resume message and stops its
workers; a worker never prints a ``KeyboardInterrupt`` traceback of its own. A worker of long
tasks (a training run) is guarded with :func:`guard_interruptible_worker` instead: Ctrl-C
interrupts the task under way (its ``KeyboardInterrupt`` goes back to the parent as the
task's result, through :func:`run_task`) and ends an idle worker without a word.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["guard_worker", "guard_interruptible_worker", "run_task", "POLL_S"]

POLL_S = 0.5
"""Seconds between two looks of the watchdog at the worker's parent."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _parent_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent dies; whether it was set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError, ValueError):
        return False


def _watch(parent: int, poll_s: float) -> None:
    while True:
        time.sleep(poll_s)
        if os.getppid() != parent:  # re-parented: the parent is gone
            os._exit(1)


def guard_worker(parent: int | None = None, poll_s: float = POLL_S,
                 ignore_sigint: bool = True) -> None:
    """Make this (worker) process end when its parent dies; call it first in the worker
    (a pool's ``initializer``, a process's target).

    Args:
        parent: the parent's pid (default: this process's parent now).
        poll_s: seconds between the watchdog's looks at the parent.
        ignore_sigint: ignore Ctrl-C (the parent stops the worker).
    """
    parent = os.getppid() if parent is None else int(parent)
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _parent_death_signal()
    if os.getppid() != parent:  # the parent died before the signal was asked for
        os._exit(1)
    threading.Thread(target=_watch, args=(parent, poll_s), daemon=True,
                     name="replication-parent-watchdog").start()


_IN_TASK = [False]


def _sigint(signum: int, frame: object) -> None:
    del signum, frame
    if _IN_TASK[0]:
        raise KeyboardInterrupt
    os._exit(130)  # idle (waiting for a task): nothing to stop, nothing to say


def guard_interruptible_worker() -> None:
    """:func:`guard_worker` for a pool of long tasks: Ctrl-C interrupts the task under way
    (run it through :func:`run_task`) and ends an idle worker silently."""
    guard_worker(ignore_sigint=False)
    signal.signal(signal.SIGINT, _sigint)


def run_task(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a worker of :func:`guard_interruptible_worker`, marked as
    under way (Ctrl-C raises ``KeyboardInterrupt`` in it rather than ending the worker)."""
    _IN_TASK[0] = True
    try:
        return fn(*args, **kwargs)
    finally:
        _IN_TASK[0] = False
