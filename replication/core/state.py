"""The state of Sec. 3.1, laid out once: ``s = [x_p, v_p, rho_1..rho_n, vbar_1..vbar_n]``.

The environment builds it, the model predicts it, the reward reads it and the recorded
tables name its columns, all through :class:`StateLayout`, so the layout is written here
and nowhere else. Pure numpy; imports nothing from the package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["StateLayout"]


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity sits in a state vector of ``2 + 2 n`` numbers.

    ======  ==============  ================================================  ========
    index   symbol          meaning                                           unit
    ======  ==============  ================================================  ========
    0       x_p             position of the platoon's front on the road       m
    1       v_p             platoon speed                                     m/s
    2..     rho_1..rho_n    vehicles in each cell                             veh/cell
    2+n..   vbar_1..vbar_n  their mean speed                                  m/s
    ======  ==============  ================================================  ========

    Attributes:
        n_cells: number of cells n (16 in the paper).
    """

    n_cells: int

    X_P = 0
    """Index of the platoon's position."""
    V_P = 1
    """Index of the platoon's speed."""

    def __post_init__(self) -> None:
        if isinstance(self.n_cells, bool) or not isinstance(self.n_cells, int) \
                or self.n_cells < 1:
            raise ValueError(f"n_cells must be an integer >= 1, got {self.n_cells!r}")

    @classmethod
    def of(cls, s: ArrayLike) -> StateLayout:
        """The layout of states ``s`` of shape (..., 2 + 2n)."""
        dim = np.shape(s)[-1]
        if dim < 4 or dim % 2:
            raise ValueError(f"a state has 2 + 2n numbers, got a last axis of {dim}")
        return cls((dim - 2) // 2)

    @property
    def dim(self) -> int:
        """Length of the state vector, ``2 + 2n``."""
        return 2 + 2 * self.n_cells

    @property
    def rho(self) -> slice:
        """Slice of the cell densities."""
        return slice(2, 2 + self.n_cells)

    @property
    def vbar(self) -> slice:
        """Slice of the cell mean speeds."""
        return slice(2 + self.n_cells, 2 + 2 * self.n_cells)

    def rho_columns(self) -> list[str]:
        """``rho_1`` .. ``rho_n``: the density columns of a recorded table."""
        return [f"rho_{i}" for i in range(1, self.n_cells + 1)]

    def vbar_columns(self) -> list[str]:
        """``vbar_1`` .. ``vbar_n``: the speed columns of a recorded table."""
        return [f"vbar_{i}" for i in range(1, self.n_cells + 1)]

    def columns(self) -> list[str]:
        """The column names of the whole state, in order."""
        return ["x_p", "v_p", *self.rho_columns(), *self.vbar_columns()]

    def split(self, s: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(x_p (...,), v_p (...,), rho (..., n), vbar (..., n)) of states (..., 2 + 2n)."""
        s = np.asarray(s, dtype=np.float64)
        if s.shape[-1] != self.dim:
            raise ValueError(f"states must have {self.dim} numbers on the last axis, got "
                             f"{s.shape[-1]}")
        return s[..., self.X_P], s[..., self.V_P], s[..., self.rho], s[..., self.vbar]

    def pack(self, x_p: ArrayLike, v_p: ArrayLike, rho: ArrayLike, vbar: ArrayLike,
             dtype: type = np.float64) -> NDArray:
        """States (..., 2 + 2n) from their parts (the inverse of :meth:`split`)."""
        x_p, v_p = np.asarray(x_p, dtype=dtype), np.asarray(v_p, dtype=dtype)
        rho, vbar = np.asarray(rho, dtype=dtype), np.asarray(vbar, dtype=dtype)
        out = np.empty((*rho.shape[:-1], self.dim), dtype=dtype)
        out[..., self.X_P], out[..., self.V_P] = x_p, v_p
        out[..., self.rho], out[..., self.vbar] = rho, vbar
        return out
