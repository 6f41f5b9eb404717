"""Analytic and property checks of binning vehicles into cells (replication.core.cells)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from replication.core.cells import bin_cells


def test_bin_cells_by_the_front_of_each_vehicle() -> None:
    # cells of 50 m from 100 m: [100, 150), [150, 200), [200, 250)
    pos = [99.9, 100.0, 149.9, 150.0, 240.0, 250.0]
    speed = [1.0, 10.0, 20.0, 5.0, 7.0, 3.0]
    rho, vbar = bin_cells(pos, speed, start=100.0, dx=50.0, n_cells=3, empty_speed=15.0)
    np.testing.assert_array_equal(rho, [2.0, 1.0, 1.0])  # 99.9 and 250.0 lie outside
    np.testing.assert_allclose(vbar, [15.0, 5.0, 7.0])


def test_empty_cells_report_the_empty_speed() -> None:
    rho, vbar = bin_cells([], [], start=0.0, dx=10.0, n_cells=4, empty_speed=33.3)
    assert rho.shape == vbar.shape == (4,)
    np.testing.assert_array_equal(rho, 0.0)
    np.testing.assert_array_equal(vbar, 33.3)


@given(st.lists(st.tuples(st.floats(-100.0, 1100.0), st.floats(0.0, 40.0)), max_size=60),
       st.integers(1, 25))
def test_vehicles_and_their_speeds_are_conserved(vehicles: list[tuple[float, float]],
                                                 n_cells: int) -> None:
    pos = np.array([p for p, _ in vehicles], dtype=float)
    speed = np.array([v for _, v in vehicles], dtype=float)
    dx = 1000.0 / n_cells
    rho, vbar = bin_cells(pos, speed, start=0.0, dx=dx, n_cells=n_cells, empty_speed=-1.0)
    inside = (np.floor(pos / dx) >= 0) & (np.floor(pos / dx) < n_cells)
    assert rho.sum() == inside.sum()  # every vehicle on the cells counted once
    np.testing.assert_allclose((rho * np.where(rho > 0, vbar, 0.0)).sum(),
                               speed[inside].sum(), rtol=1e-9, atol=1e-9)
    assert np.all(vbar[rho == 0] == -1.0)
    assert np.all((vbar[rho > 0] >= 0.0) & (vbar[rho > 0] <= 40.0 + 1e-9))
