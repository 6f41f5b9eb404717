"""Nothing outlives its command (issue 33 item 5): a worker ends when its parent dies,
whatever the signal, also under a notebook kernel that ``reproduce`` started in a session
of its own (``setsid``); and Ctrl-C is the parent's alone. Real processes, real SUMO."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest

from replication.io import repo_root


def _marked(mark: str) -> list[int]:
    """The pids of the live processes whose environment carries ``mark``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if f"REPLICATION_TEST_MARK={mark}".encode() in env.split(b"\0") and state != "Z":
            found.append(int(entry.name))
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _env(tmp_path: Path, mark: str) -> dict[str, str]:
    env = dict(os.environ, REPLICATION_TEST_MARK=mark, PYTHONPATH=str(repo_root()),
               REPLICATION_DATA=str(tmp_path / "data"),
               REPLICATION_FIGURES=str(tmp_path / "figures"), MPLBACKEND="Agg")
    return env


def _wait_gone(mark: str, timeout: float = 8.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while (left := _marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_guarded_worker_ends_with_its_parent_and_leaves_ctrl_c_to_it(tmp_path) -> None:
    mark = uuid.uuid4().hex
    script = textwrap.dedent("""
        import multiprocessing, sys, time
        from replication.procs import guard_worker

        def work():
            guard_worker()
            time.sleep(120)

        if __name__ == "__main__":
            p = multiprocessing.get_context("spawn").Process(target=work)
            p.start()
            print(p.pid, flush=True)
            time.sleep(120)
    """)
    (tmp_path / "parent.py").write_text(script)
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")],
                              env=_env(tmp_path, mark), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        child = int(parent.stdout.readline())
        time.sleep(1.0)  # the worker has guarded itself
        os.kill(child, signal.SIGINT)  # Ctrl-C is the parent's: the worker stays, silently
        time.sleep(0.5)
        assert child in _marked(mark)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        assert _wait_gone(mark, 5.0) == []
        assert "KeyboardInterrupt" not in parent.stderr.read()
    finally:
        for pid in _marked(mark):
            os.kill(pid, signal.SIGKILL)


NOTEBOOK = {
    "cells": [
        {"cell_type": "code", "execution_count": None, "metadata": {"tags": ["parameters"]},
         "outputs": [], "source": 'profile = "quick"\n'},
        {"cell_type": "code", "execution_count": None, "metadata": {}, "outputs": [],
         "source": textwrap.dedent("""
             import dataclasses

             from replication.pipeline.experiments import evaluation_env_config
             from replication.profiles import get_profile
             from replication.studies.evaluation import evaluate, reference_controllers

             p = get_profile(profile)
             cfg = dataclasses.replace(evaluation_env_config(p), n_warmup_states=8)
             # 8 warm-up states and 40 windows over two workers: the evaluation's pool
             evaluate(cfg, reference_controllers(p.evaluation), list(range(8)), p.evaluation,
                      workers=2)
         """)},
    ],
    "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3",
                                "language": "python"},
                 "language_info": {"name": "python"}},
    "nbformat": 4, "nbformat_minor": 5,
}


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_reproduce_leaves_no_process_of_it(tmp_path) -> None:
    """``reproduce`` runs a notebook (papermill's kernel, in a session of its own) whose
    evaluation's pool of two workers records windows; a SIGKILL of ``reproduce`` mid-way
    leaves none of its processes (kernel, workers, their resource tracker) a few seconds
    later."""
    mark = uuid.uuid4().hex
    nbs = tmp_path / "notebooks"
    nbs.mkdir()
    (nbs / "01_pool.ipynb").write_text(json.dumps(NOTEBOOK))
    code = ("from pathlib import Path\nfrom replication.pipeline.reproduce import reproduce\n"
            f"reproduce('quick', folder=Path({str(nbs)!r}), out_dir=Path({str(tmp_path)!r}) "
            f"/ 'executed')\n")
    proc = subprocess.Popen([sys.executable, "-c", code], env=_env(tmp_path, mark),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = [p for p in _marked(mark) if "spawn_main" in _cmdline(p)
                       and "resource_tracker" not in _cmdline(p)]
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        if len(workers) < 2:
            err = proc.stderr.read().decode() if proc.poll() is not None else ""
            pytest.fail(f"no worker pool started: {err}")
        time.sleep(2.0)  # mid-evaluation: the workers simulate
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        left = _wait_gone(mark, 8.0)
        assert left == [], [(p, _cmdline(p)) for p in left]
    finally:
        for pid in _marked(mark):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_during_a_study_is_the_resume_message_alone(tmp_path) -> None:
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) while a study
    trains with its policy-curve worker: the one-line resume message, no worker's
    ``KeyboardInterrupt`` traceback, and no process left (issue 33 item 7)."""
    mark = uuid.uuid4().hex
    argv = [sys.executable, "-m", "replication", "study", "planning_steps", "--only", "N=0",
            "--seeds", "0", "--steps", "3000", "--policy-eval", "500"]
    proc = subprocess.Popen(argv, env=_env(tmp_path, mark), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        runs = tmp_path / "data" / "runs"
        while time.monotonic() < deadline and proc.poll() is None:
            if list(runs.glob("*/.policy_eval")):  # the trainer started its worker
                break
            time.sleep(0.2)
        time.sleep(5.0)  # the worker waits for or evaluates a policy, the trainer trains
        assert proc.poll() is None, proc.stderr.read()
        os.killpg(proc.pid, signal.SIGINT)
        err = proc.communicate(timeout=120)[1]
        assert proc.returncode == 130, err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert "interrupted; finished work is kept, resume with: python -m replication study" \
            in err
        assert _wait_gone(mark, 8.0) == []
    finally:
        for pid in _marked(mark):
            os.kill(pid, signal.SIGKILL)
