"""The main command's floor (replication.pipeline.floor, issue 34): the windows a run of a
profile simulates, bare SUMO's speed here (real libsumo), and the line ``reproduce`` ends with
(its end-to-end check is in tests/test_idempotent.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from replication.pipeline import floor
from replication.profiles import get_profile


def test_every_planned_window_is_a_recording_with_its_steps() -> None:
    from replication.pipeline.experiments import evaluation_env_config

    p = get_profile("quick")
    plan = floor.planned_windows(p)
    ev, dt = p.evaluation, evaluation_env_config(p).scenario.dt
    longest = round(max((ev.window, *ev.long_windows)) / dt)
    trips = [k for k in plan if "-trips" in Path(k).name]
    assert trips and all(plan[k] > 0 for k in trips)
    assert set(plan.values()) == {0, round(ev.window / dt), longest}
    # a window cut from its trip-set rollout costs no steps of its own, and has one
    cut = [k for k, n in plan.items() if n == 0]
    assert len(cut) == len(trips)
    assert all(Path(k).suffix == Path(trips[0]).suffix for k in plan)


def test_only_what_the_run_wrote_counts(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("REPLICATION_DATA", str(tmp_path / "data"))
    p = get_profile("quick")
    plan = floor.planned_windows(p)
    assert floor.simulated_steps(p, floor.recorded()) == (0, 0)  # nothing there
    paid = sorted(k for k, n in plan.items() if n)[:3]
    for k in [*paid, *[k for k, n in plan.items() if n == 0][:2]]:
        Path(k).parent.mkdir(parents=True, exist_ok=True)
        Path(k).write_bytes(b"")
    assert floor.simulated_steps(p, frozenset()) == (3, sum(plan[k] for k in paid))
    assert floor.simulated_steps(p, floor.recorded()) == (0, 0)  # all there before


@pytest.mark.slow
def test_bare_sumo_steps_cost_something_and_bad_steps_are_refused() -> None:
    from replication.sim.sumo_sim import bare_step_seconds

    p = get_profile("quick")
    us = floor.bare_us_per_step(p, states=(0,), steps=50)
    assert 1.0 < us < 1e5
    with pytest.raises(ValueError, match="steps must be >= 1"):
        bare_step_seconds(None, Path("x"), 0)  # type: ignore[arg-type]


def test_the_line_names_the_floor_and_the_ratio() -> None:
    f = floor.Floor(windows=10, steps=6000, us_per_step=300.0, cores=2, processor="CPU X")
    assert f.seconds == pytest.approx(0.9)
    line = floor.floor_line(2.7, f)
    assert "floor 0.0 min (10 windows, 6000 SUMO steps x 300 us" in line
    assert "/ 2 processes, on CPU X" in line and line.endswith("ratio 3.00")
    idle = floor.floor_line(60.0, floor.Floor(0, 0, math.nan, 2, "CPU X"))
    assert "no SUMO window simulated" in idle and "ratio" not in idle
