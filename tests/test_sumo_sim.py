"""Issue 34: the per-step readings of :class:`replication.sim.sumo_sim.Simulation` are the
getter-based readings they replaced, to the bit (real SUMO through libsumo, no mocks).

Every value is compared as its IEEE bits (NaN included), step by step over a window from a
held-out warm-up state of the quick profile's evaluation: the snapshot, the cells of the
one-pass :meth:`Simulation.cells` against :func:`replication.core.cells.bin_cells` on the
reference snapshot, the observation, and the trip set's measures against the reference that
sorts the trip set every step; then whole windows with and without the reference readings.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pandas as pd
import pytest

from replication.core.cells import bin_cells
from replication.pipeline.experiments import evaluation_env_config
from replication.sim.env import PlatoonEnv
from replication.sim.rollout import window_rollout
from replication.sim.sumo_sim import Cells, Simulation, Snapshot, TripMeasures

STATE = 0
STEPS = 300


@pytest.fixture(scope="module")
def cfg():
    return dataclasses.replace(evaluation_env_config("quick"), platoon_control="agent")


def _bits(x: Any) -> np.ndarray:
    """The IEEE bits of a float or float array (so that NaN equals NaN and -0.0 is not 0.0)."""
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64)).view(np.uint64)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float) or isinstance(a, np.ndarray):
        return np.asarray(a).shape == np.asarray(b).shape and \
            np.array_equal(_bits(a), _bits(b)) and type(a) is type(b)
    return type(a) is type(b) and a == b


def _assert_snapshots(got: Snapshot, want: Snapshot, where: str) -> None:
    for f in dataclasses.fields(Snapshot):
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert _same(a, b), f"{where}: {f.name} {a!r} != {b!r}"
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype, f"{where}: {f.name} dtype"


def _reference_cells(sim: Simulation, cfg, count_platoon: bool, empty: float) -> Cells:
    """What :meth:`Simulation.cells` replaced: the reference snapshot binned by bin_cells."""
    sc = cfg.scenario
    snap = sim._snapshot_reference(include_preheat=False)
    pos, speed = snap.pos, snap.speed
    if count_platoon and snap.platoon_state == "running":
        pos, speed = np.append(pos, snap.platoon_pos), np.append(speed, snap.platoon_speed)
    rho, vbar = bin_cells(pos, speed, sc.preheat_length, sc.dx, sc.n_cells, empty)
    return Cells(rho, vbar, snap.platoon_pos, snap.platoon_speed, snap.platoon_state)


def _assert_cells(sim: Simulation, cfg, where: str) -> None:
    sc = cfg.scenario
    for count_platoon in (False, True):
        for empty in (float(sc.speed_limit), 0.0):
            got = sim.cells(sc.preheat_length, sc.dx, sc.n_cells, empty, count_platoon)
            want = _reference_cells(sim, cfg, count_platoon, empty)
            for f in dataclasses.fields(Cells):
                a, b = getattr(got, f.name), getattr(want, f.name)
                assert _same(a, b), f"{where} (count_platoon={count_platoon}, empty={empty}): " \
                                    f"{f.name} {a!r} != {b!r}"
                if isinstance(a, np.ndarray):
                    assert a.dtype == b.dtype == np.float64


def _assert_trips(got: TripMeasures, want: TripMeasures, where: str) -> None:
    for f in dataclasses.fields(TripMeasures):
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert _same(a, b), f"{where}: trip {f.name} {a!r} != {b!r}"


def test_every_reading_equals_the_getter_reference_step_by_step(cfg) -> None:
    """From a held-out warm-up state: the platoon at maximum acceleration until its episode
    ends, then SUMO alone; the trip set collected over the first half. At every step the
    snapshot (with and without the preheating section), the cells (the platoon counted or
    not, either empty-cell speed), the observation and the trip set's measures equal their
    references to the bit, and the platoon goes through running and arrived."""
    env = PlatoonEnv(cfg)
    try:
        env.reset(options={"warmup_index": STATE})
        sim = env._sim
        assert sim is not None
        env.begin_trips()
        ref_trips: dict[str, Any] = {"collect": True, "pending": set(), "road": set()}
        states, fuels, running = set(), [], True
        v_prev = None
        for k in range(1, STEPS + 1):
            if k == STEPS // 2 + 1:
                env.end_trip_loading()
                ref_trips["collect"] = False
            if running:
                obs, _, term, trunc, _ = env.step(env.action_space.n - 1)
                running = not (term or trunc)
                if trunc and not term:
                    env.release_platoon()
            else:
                obs = env.advance()
            where = f"step {k}"
            for pre in (True, False):
                _assert_snapshots(sim.snapshot(pre), sim._snapshot_reference(pre), where)
            _assert_cells(sim, cfg, where)
            v_prev = float(obs[1])
            assert np.array_equal(env._observe(v_prev).view(np.uint32),
                                  env._observe_reference(v_prev).view(np.uint32)), where
            got = env.trip_measures()
            want = sim._trip_measures_reference(ref_trips)
            _assert_trips(TripMeasures(**got), want, where)
            assert ref_trips["road"] == set(sim._trips["order"]) and \
                sim._trips["order"] == sorted(ref_trips["road"]), where
            states.add(sim.snapshot().platoon_state)
            fuels.append(got["fuel"])
        assert states == {"running", "arrived"}
        assert max(fuels) > 0 and not any(math.isnan(f) for f in fuels)
    finally:
        env.close()


def test_a_fresh_start_reads_the_pending_platoon_alike(cfg) -> None:
    """From SUMO's start (no warm-up state), before and after the platoon departs: the
    snapshot and cells equal the reference, through the states pending and running."""
    env = PlatoonEnv(cfg)
    sim = Simulation(env.files, cfg.scenario)
    try:
        sim.start(seed=cfg.scenario.seed)
        seen = set()
        depart = cfg.scenario.control_start_time
        for k in range(round(depart / cfg.scenario.dt) + 40):
            sim.step()
            if k % 10 and sim.time() < depart - 5:
                continue  # every 10th step before the departure, each one around and after it
            for pre in (True, False):
                _assert_snapshots(sim.snapshot(pre), sim._snapshot_reference(pre), f"t={k}")
            _assert_cells(sim, cfg, f"t={k}")
            seen.add(sim.snapshot().platoon_state)
        assert {"pending", "running"} <= seen
    finally:
        sim.close()


def _with_references(env: PlatoonEnv) -> None:
    """Make ``env`` observe and measure its trip set with the reference readings."""
    env._observe = env._observe_reference  # type: ignore[method-assign]
    ref: dict[str, Any] = {}
    begin, end = env.begin_trips, env.end_trip_loading

    def begin_trips() -> None:
        begin()
        ref.clear()
        ref.update(collect=True, pending=set(), road=set())

    def end_trip_loading() -> None:
        end()
        ref["collect"] = False

    def trip_measures() -> dict[str, float]:
        env.trip_measures_fast()  # type: ignore[attr-defined]  # keeps trips_left() counting
        return dict(vars(env._live_sim()._trip_measures_reference(ref)))

    env.trip_measures_fast = env.trip_measures  # type: ignore[attr-defined]
    env.begin_trips, env.end_trip_loading = begin_trips, end_trip_loading  # type: ignore
    env.trip_measures = trip_measures  # type: ignore[method-assign]


@pytest.mark.parametrize("action,remove", [(8, False), (0, False), (None, True)],
                         ids=["max_accel", "min_accel", "no_platoon"])
def test_a_window_with_its_trip_set_is_the_reference_s_to_the_bit(cfg, action, remove) -> None:
    """:func:`window_rollout` with the trip set and every cell observed: every column of
    the fast readings equals the column of the reference readings, bit for bit, dtype for
    dtype."""
    steps = cfg.time_limit
    frames = []
    for reference in (False, True):
        env = PlatoonEnv(cfg)
        try:
            if reference:
                _with_references(env)
            policy = None if action is None else (lambda obs, a=action: a)
            frames.append(window_rollout(env, policy, steps, STATE, seed=STATE,
                                         remove_platoon=remove, trips=(steps // 2, 3 * steps)))
        finally:
            env.close()
    got, want = frames
    assert list(got.columns) == list(want.columns) and len(got) == len(want) > steps
    for c in got.columns:
        a, b = got[c].to_numpy(), want[c].to_numpy()
        assert a.dtype == b.dtype, c
        if a.dtype.kind == "f":
            assert np.array_equal(_bits(a), _bits(b)), c
        else:
            assert pd.Series(a).equals(pd.Series(b)), c
