"""Benchmark: where one evaluation window's time goes (issue 24).

Usage::

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_eval.py [--profile paper]
        [--controller max_accel] [--states 0 1 2] [--rounds 3]

For each held-out state of the profile's evaluation (warm-up states made first, not timed),
in turns, ``--rounds`` times:

- *bare libsumo*: ``libsumo.simulationStep`` alone for the window's steps from the same
  warm-up state (``--load-state``), the platoon left to SUMO: SUMO's own cost of the window;
- *window*: :func:`replication.sim.rollout.window_rollout` of the controller (speed
  command, getters, observation, reward, network measures, the row bookkeeping), without
  writing anything;
- *write*: writing that window as the evaluation stores it
  (:func:`replication.sim.rollout.write_recording`);
- *read*: reading it back and verifying it (:func:`replication.sim.rollout.read_recording`);
- *csv write / csv read*: the former CSV recording of the same window, for comparison;
- with ``--split-step``, *SUMO's step inside the window*: ``libsumo.simulationStep`` timed
  inside *window* (the rest of *window* is the reading, our Python and the state's load),
  in separate windows so that the timing does not slow the plain ones.

Prints one markdown row per measure: the median over rounds and states of the seconds per
window, and the share of the window. The coordinator's full-command floor is
``windows x bare libsumo / cores`` (docs/benchmarks.md). Record ``uptime`` beside numbers.
"""

from __future__ import annotations

import dataclasses
import io
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

_CLOCK = {"cpu": False}


def _clock() -> float:
    """Wall time, or this process's CPU time with ``--cpu`` (steadier on a shared machine;
    SUMO runs inside the process, so it is counted)."""
    return time.process_time() if _CLOCK["cpu"] else time.perf_counter()


def bare_window(env, index: int, steps: int) -> float:
    """Seconds of ``steps`` bare libsumo steps from warm-up state ``index`` (start excluded)."""
    import libsumo

    from replication.sim.scenario import sumo_binary

    path = env.warmup_state(index)
    env.close()
    args = ["-c", str(env.files.sumocfg), "--no-step-log", "true", "--no-warnings", "true",
            "--save-state.rng", "true", "--emissions.volumetric-fuel", "true",
            "--load-state", str(path)]
    libsumo.start([sumo_binary("sumo"), *args])
    try:
        t0 = _clock()
        for _ in range(steps):
            libsumo.simulationStep()
        return _clock() - t0
    finally:
        libsumo.close()


def step_in_window(run) -> float:
    """Seconds spent in ``libsumo.simulationStep`` while ``run()`` simulates a window."""
    import libsumo

    spent = [0.0]
    step = libsumo.simulationStep

    def timed(t: float = 0.0) -> None:
        t0 = _clock()
        step(t)
        spent[0] += _clock() - t0

    libsumo.simulationStep = timed
    try:
        run()
    finally:
        libsumo.simulationStep = step
    return spent[0]


def reproduce_windows(profile: str) -> tuple[int, int, int, int]:
    """What ``reproduce --profile <profile>`` simulates on a fresh clone in notebooks 04 and
    05 (:func:`replication.pipeline.floor.planned_windows`): (window recordings, warm-up
    states, trip-set rollouts, simulated steps). A held-out window is the first steps of its
    trip-set rollout, so it costs no steps of its own; a trip-set rollout is counted at the
    longest window's steps (every committed one ended there, below the cap)."""
    from replication.pipeline import experiments, floor
    from replication.profiles import get_profile

    p = get_profile(profile)
    tasks, _ = floor.evaluation_tasks(p)
    plan = floor.planned_windows(p)
    trips = [k for k in plan if "-trips" in Path(k).name]
    warm = {(experiments.config_hash(cfg.scenario), i) for cfg, _, i, _ in tasks}
    return len(plan) - len(trips), len(warm), len(trips), sum(plan.values())


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--controller", default="max_accel",
                    help="a reference controller (krauss, max_accel, random, ...)")
    ap.add_argument("--states", type=at_least(0), nargs="+", default=[0, 1, 2])
    ap.add_argument("--rounds", type=at_least(1), default=3)
    ap.add_argument("--profile-window", action="store_true",
                    help="also print the cProfile top functions of one window")
    ap.add_argument("--cpu", action="store_true",
                    help="measure CPU time of this process instead of wall time")
    ap.add_argument("--split-step", action="store_true",
                    help="also time SUMO's step inside the window (extra windows)")
    ap.add_argument("--count", action="store_true",
                    help="also count the windows of `reproduce --profile <profile>` and print "
                         "the floor: windows x bare libsumo / cores")
    args = ap.parse_args(argv)
    _CLOCK["cpu"] = args.cpu

    from replication.pipeline import experiments
    from replication.profiles import get_profile
    from replication.sim.env import PlatoonEnv
    from replication.sim.rollout import (
        RECORDING_SUFFIX,
        read_recording,
        window_rollout,
        write_recording,
    )
    from replication.studies import evaluation as E
    from replication.studies.baseline import krauss_config

    p = get_profile(args.profile)
    cfg = experiments.evaluation_env_config(p)
    ev = p.evaluation
    ctrl = next(c for c in E.reference_controllers(ev) if c.name == args.controller)
    env_cfg = krauss_config(cfg) if ctrl.kind == "krauss" else dataclasses.replace(
        cfg, platoon_control="agent")
    steps = round(ev.window / cfg.scenario.dt)
    env = PlatoonEnv(env_cfg)
    for i in args.states:
        env.warmup_state(i)
    times: dict[str, list[float]] = {k: [] for k in (
        "bare libsumo", "window", "write", "read", "csv write", "csv read", "step in window")}
    tmp = Path(tempfile.mkdtemp())

    def one_window(i: int) -> pd.DataFrame:
        return window_rollout(env, E.make_policy(ctrl, cfg, ev, i), steps, i, seed=i,
                              remove_platoon=ctrl.kind == "removed")

    for _ in range(args.rounds):
        for i in args.states:
            times["bare libsumo"].append(bare_window(env, i, steps))
            t0 = _clock()
            df = one_window(i)
            times["window"].append(_clock() - t0)
            if args.split_step:
                times["step in window"].append(step_in_window(lambda i=i: one_window(i)))
            for k, (col, value) in enumerate({**ctrl.identity(), "episode": i}.items()):
                df.insert(k, col, value)
            key = E.recording_key(cfg, ctrl, i, ev)
            path = tmp / f"w{i}{RECORDING_SUFFIX}"
            t0 = _clock()
            write_recording(df, path, key)
            times["write"].append(_clock() - t0)
            t0 = _clock()
            read_recording(path, key)
            times["read"].append(_clock() - t0)
            t0 = _clock()
            text = df.to_csv(index=False)
            (tmp / "w.csv").write_text(text)
            times["csv write"].append(_clock() - t0)
            t0 = _clock()
            pd.read_csv(io.StringIO((tmp / "w.csv").read_text()), keep_default_na=False,
                        na_values=[""])
            times["csv read"].append(_clock() - t0)
    env.close()
    if args.profile_window:
        import cProfile
        import pstats

        env = PlatoonEnv(env_cfg)
        pr = cProfile.Profile()
        pr.enable()
        one_window(args.states[0])
        pr.disable()
        env.close()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)

    med = {k: float(np.median(v)) for k, v in times.items() if v}
    steps_per_window = steps
    size = (tmp / f"w{args.states[0]}{RECORDING_SUFFIX}").stat().st_size
    csv_size = (tmp / "w.csv").stat().st_size
    clock = "CPU" if args.cpu else "wall"
    print(f"# {clock} time; {args.profile}: controller {ctrl.name}, {steps}-step windows, states "
          f"{args.states}, {args.rounds} rounds; {platform.node()} {os.cpu_count()} cores; "
          f"load {os.getloadavg()}")
    print("| part | s per window (median) | share of window + write + read |")
    print("|---|---|---|")
    total = med["window"] + med["write"] + med["read"]
    own = med["window"] - med["bare libsumo"]
    rows = [("bare libsumo (SUMO's own stepping)", med["bare libsumo"]),
            ("our per-step work (window - bare)", own)]
    if args.split_step:
        rows += [("of which SUMO's step inside the window - bare",
                  med["step in window"] - med["bare libsumo"]),
                 ("of which the rest (reading, our Python, loading the state)",
                  med["window"] - med["step in window"])]
    rows += [(f"write ({size / 1e3:.0f} kB)", med["write"]), ("read + verify", med["read"]),
             (f"former CSV write ({csv_size / 1e3:.0f} kB)", med["csv write"]),
             ("former CSV read", med["csv read"])]
    for name, t in rows:
        print(f"| {name} | {t:.3f} | {100 * t / total:.0f} % |")
    print(f"| window + write + read | {total:.3f} | 100 % |")
    print(f"\nwindow / bare libsumo: {med['window'] / med['bare libsumo']:.2f}x")
    if args.count:
        n, warm, trips, steps = reproduce_windows(args.profile)
        cores = E.default_workers()
        per_step = med["bare libsumo"] / steps_per_window
        print(f"\n{n} window recordings ({trips} of them the first steps of as many trip-set "
              f"rollouts), {warm} warm-up states and {steps} simulated steps in `reproduce "
              f"--profile {args.profile}` (notebooks 04-05); floor (SUMO's own stepping of every "
              f"step / {cores} cores): {steps * per_step / cores / 60:.1f} min; at this "
              f"window's cost per step: "
              f"{steps * total / steps_per_window / cores / 60:.1f} min of simulation")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
