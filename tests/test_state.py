"""The one state layout (Sec. 3.1): analytic checks, no simulation."""

from __future__ import annotations

import numpy as np
import pytest

from replication.config import EnvConfig
from replication.core.reward import split_state
from replication.core.state import StateLayout
from replication.sim.rollout import state_columns


def test_split_and_pack_are_inverse() -> None:
    lay = StateLayout(16)
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 15, size=(5, 3, lay.dim))
    parts = lay.split(s)
    assert [p.shape for p in parts] == [(5, 3), (5, 3), (5, 3, 16), (5, 3, 16)]
    np.testing.assert_array_equal(lay.pack(*parts), s)
    for a, b in zip(parts, split_state(s), strict=True):  # the reward reads the same layout
        np.testing.assert_array_equal(a, b)


def test_columns_match_the_environment() -> None:
    cfg = EnvConfig()
    lay = StateLayout(cfg.scenario.n_cells)
    assert lay.dim == cfg.scenario.obs_dim == 34
    assert lay.columns() == state_columns(16)
    assert lay.columns()[:3] == ["x_p", "v_p", "rho_1"] and lay.columns()[-1] == "vbar_16"
    assert StateLayout.of(np.zeros((2, 34))) == lay


@pytest.mark.parametrize("bad", [0, -1, 2.0, True])
def test_bad_cell_counts_are_named(bad) -> None:
    with pytest.raises(ValueError, match="n_cells"):
        StateLayout(bad)


def test_a_state_of_the_wrong_length_is_refused() -> None:
    with pytest.raises(ValueError, match="34 numbers"):
        StateLayout(16).split(np.zeros(33))
    with pytest.raises(ValueError, match="2 \\+ 2n"):
        StateLayout.of(np.zeros(33))
