"""The main command's floor on the machine it runs on (issue 34): SUMO's own stepping of every
window ``reproduce`` simulates, divided by the cores.

A window's cost has two parts: SUMO stepping the traffic (what bare ``libsumo.simulationStep``
takes from the same warm-up state, the platoon left to SUMO) and everything the project does
around it. No implementation of the evaluation can go below the first, so the floor of a run
is the SUMO steps of the windows it simulated times bare libsumo's seconds per step on this
machine, over the processes that step them at once. ``reproduce`` prints its wall time beside
that floor and their ratio when it ends (:func:`floor_line`), so a reader can compare a run on
their machine with the numbers in README, measured on another processor.

- :func:`evaluation_tasks` / :func:`planned_windows`: every window recording and trip-set
  rollout a run of the profile's notebooks 04 and 05 writes, with its SUMO steps (the
  rollouts at the longest window's steps: every committed one ended there, below the cap; a
  held-out window is the first steps of its rollout and costs none of its own);
- :func:`recorded` / :func:`simulated_steps`: which of them existed before the run, and the
  steps of the others;
- :func:`bare_us_per_step`: bare libsumo's cost per step here, from the evaluation's warm-up
  states (:func:`replication.sim.sumo_sim.bare_step_seconds`, in a child process).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from replication.profiles import Profile

__all__ = ["Floor", "evaluation_tasks", "planned_windows", "recorded", "simulated_steps",
           "bare_us_per_step", "measure_floor", "floor_line"]


@dataclass(frozen=True)
class Floor:
    """The floor of one run (:func:`measure_floor`)."""

    windows: int
    """Windows and trip-set rollouts the run simulated (missing when it started; a window cut
    from its rollout is not counted apart)."""
    steps: int
    """Their SUMO steps."""
    us_per_step: float
    """Bare libsumo on this machine, microseconds of CPU per step (median of the states)."""
    cores: int
    """Processes stepping windows at once (the evaluation's workers)."""
    processor: str
    """This machine's processor (:func:`replication.agents.numerics.processor`)."""

    @property
    def seconds(self) -> float:
        """The floor: ``steps * us_per_step / cores``, s."""
        return self.steps * self.us_per_step * 1e-6 / max(self.cores, 1)


def evaluation_tasks(p: Profile) -> tuple[list[tuple], list]:
    """The windows notebooks 04 and 05 of profile ``p`` record, as ``(env config, controller,
    state, EvalConfig)`` (held-out evaluation, demand sweep, training states, and under
    ``paper`` the studies' standing evaluation), and the controllers whose held-out windows
    are cut from a trip-set rollout. Without the profile's trained runs, the references'
    only."""
    from replication.config import EnvConfig, EvalConfig
    from replication.pipeline import ablations, experiments
    from replication.studies.trips import trip_controllers

    ev = p.evaluation
    try:
        runs = experiments.trained_runs(p)
    except FileNotFoundError:  # not trained (yet): no policy's window was simulated either
        runs = {}
    ctrls = experiments.evaluation_controllers(p, runs)
    base = experiments.evaluation_env_config(p)
    tasks = [(base, c, i, ev) for c in ctrls for i in range(p.eval_states)]
    for q in ev.sweep_inflows:
        cfg = base if q == base.scenario.inflow else EnvConfig.from_kwargs(base=base, inflow=q)
        cfg = experiments._eval_states_config(cfg, ev.sweep_states)
        tasks += [(cfg, c, i, ev) for c in ctrls for i in range(ev.sweep_states)]
    train = experiments._eval_states_config(experiments.env_config(p), len(p.eval_episodes))
    tasks += [(train, c, i, ev) for c in ctrls for i in p.eval_episodes]
    if p.name == "paper" and not p.custom:
        for name in ablations.STUDIES:
            study = ablations.get_study(name)
            tasks += [(env, c, i, EvalConfig()) for _, env, c in ablations._study_tasks(study)
                      for i in p.eval_episodes]
    return tasks, trip_controllers(ctrls, ev)


def planned_windows(p: Profile) -> dict[str, int]:
    """Every window recording and trip-set rollout of :func:`evaluation_tasks`: path -> the
    SUMO steps simulating it costs (0 for a window cut from its trip-set rollout)."""
    from replication.pipeline import experiments
    from replication.studies import evaluation as E

    ev = p.evaluation
    base = experiments.evaluation_env_config(p)
    tasks, trip_ctrls = evaluation_tasks(p)
    trip_steps = E._trip_steps(base, ev)[0]
    out: dict[str, int] = {}
    for c in trip_ctrls:
        for i in range(p.eval_states):
            out[str(E.trips_recording_path(base, c, i, ev))] = trip_steps
            out[str(E.recording_path(base, c, i, ev))] = 0
    for cfg, c, i, e in tasks:
        out.setdefault(str(E.recording_path(cfg, c, i, e)), round(e.window / cfg.scenario.dt))
    return out


def recorded(root: Path | None = None) -> frozenset[str]:
    """The recordings under the data folder's ``evaluation/`` now (call at a run's start)."""
    from replication.sim.rollout import RECORDING_SUFFIX
    from replication.sim.scenario import data_dir

    folder = Path(root) if root is not None else data_dir() / "evaluation"
    if not folder.exists():
        return frozenset()
    return frozenset(str(f) for f in folder.rglob(f"*{RECORDING_SUFFIX}"))


def simulated_steps(p: Profile, before: frozenset[str]) -> tuple[int, int]:
    """(simulations, SUMO steps) of profile ``p``'s recordings that were not in ``before``
    and exist now, windows cut from a trip-set rollout not counted apart: what the run
    simulated."""
    windows = steps = 0
    for path, n in planned_windows(p).items():
        if n and path not in before and Path(path).exists():
            windows += 1
            steps += n
    return windows, steps


def bare_us_per_step(p: Profile, states: tuple[int, ...] = (0, 1), steps: int = 600) -> float:
    """Bare libsumo's CPU microseconds per step here: ``steps`` steps from each of the
    profile's evaluation warm-up ``states`` (made if missing), each in a fresh child process;
    the median over the states."""
    import numpy as np

    from replication.pipeline import experiments
    from replication.sim.env import PlatoonEnv
    from replication.sim.sumo_sim import bare_step_seconds

    env = PlatoonEnv(experiments.evaluation_env_config(p))
    try:
        paths = [env.warmup_state(i) for i in states]
        files = env.files
    finally:
        env.close()
    per = [bare_step_seconds(files, path, steps) / steps for path in paths]
    return float(np.median(per) * 1e6)


def measure_floor(p: Profile, before: frozenset[str]) -> Floor:
    """The floor of a run of profile ``p`` that started with the recordings ``before``."""
    from replication.agents.numerics import processor
    from replication.studies.evaluation import default_workers

    windows, steps = simulated_steps(p, before)
    us = bare_us_per_step(p) if steps else float("nan")
    return Floor(windows, steps, us, default_workers(), processor())


def floor_line(wall_s: float, floor: Floor) -> str:
    """The sentence ``reproduce`` ends with: its wall time, the floor and their ratio."""
    if floor.steps == 0:
        return (f"wall time {wall_s / 60:.1f} min; no SUMO window simulated in this run (every "
                f"recording was there already), so no floor to compare with ({floor.processor})")
    return (f"wall time {wall_s / 60:.1f} min; floor {floor.seconds / 60:.1f} min "
            f"({floor.windows} windows, {floor.steps} SUMO steps x {floor.us_per_step:.0f} us "
            f"of bare libsumo per step / {floor.cores} processes, on {floor.processor}); "
            f"ratio {wall_s / floor.seconds:.2f}")
