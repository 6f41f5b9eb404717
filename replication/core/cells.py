"""Binning vehicles into the state's cells (pure numpy, shared by the env and the baseline)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["bin_cells"]


def bin_cells(pos: ArrayLike, speed: ArrayLike, start: float, dx: float, n_cells: int,
              empty_speed: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Density (vehicles per cell) and mean speed of each cell from vehicle positions.

    A vehicle belongs to the cell holding its front. Vehicles outside
    ``[start, start + n_cells * dx)`` are ignored.

    Args:
        pos: front positions, m, shape (n,).
        speed: speeds, m/s, shape (n,).
        start: upstream boundary of the first cell, m.
        dx: cell length, m.
        n_cells: number of cells.
        empty_speed: speed reported for a cell with no vehicle, m/s.

    Returns:
        rho (n_cells,) in veh/cell and vbar (n_cells,) in m/s.
    """
    pos = np.asarray(pos, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    idx = np.floor((pos - start) / dx).astype(np.int64)
    ok = (idx >= 0) & (idx < n_cells)
    rho = np.bincount(idx[ok], minlength=n_cells).astype(np.float64)
    vsum = np.bincount(idx[ok], weights=speed[ok], minlength=n_cells)
    vbar = np.where(rho > 0, vsum / np.maximum(rho, 1.0), empty_speed)
    return rho, vbar
