"""Tests of the macroscopic model (replication/core/model.py): CTM, platoon ODE, Kalman filter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from replication.config import ConfigError, EnvConfig, ModelConfig, ScenarioConfig
from replication.core.model import (
    MacroModel,
    ctm_step,
    flow,
    inflow_to_flow,
    kalman_update,
    platoon_step,
    predict_step,
)
from replication.core.reward import reward

N = 16
DIM = 2 + 2 * N


def make_env(**scenario: object) -> EnvConfig:
    return EnvConfig(scenario=ScenarioConfig(**scenario))


def state(x: float, v: float, rho: np.ndarray | float, vbar: np.ndarray | float = 15.0
          ) -> np.ndarray:
    rho = np.broadcast_to(np.asarray(rho, dtype=float), (N,))
    vbar = np.broadcast_to(np.asarray(vbar, dtype=float), (N,))
    return np.concatenate([[x, v], rho, vbar])


def random_states(rng: np.random.Generator, B: int) -> np.ndarray:
    x = rng.uniform(200.0, 990.0, B)
    v = rng.uniform(0.0, 15.0, B)
    rho = rng.uniform(0.0, 22.0, (B, N)) * (rng.random((B, N)) > 0.2)
    vbar = rng.uniform(0.0, 15.0, (B, N))
    return np.concatenate([x[:, None], v[:, None], rho, vbar], axis=1)


# -- configuration ------------------------------------------------------------------------


def test_scenario_refuses_cfl_violation() -> None:
    with pytest.raises(ConfigError) as err:
        ScenarioConfig(dt=2.0)
    assert "dt" in str(err.value) and "dx" in str(err.value)


def test_model_refuses_v0_violating_cfl() -> None:
    # 2 * 30 * 1 = 60 > dx = 50
    with pytest.raises(ValueError, match="CFL") as err:
        MacroModel(EnvConfig(), ModelConfig(V0=30.0))
    assert isinstance(err.value, ConfigError)
    MacroModel(EnvConfig(), ModelConfig(V0=25.0))  # 2 * 25 * 1 = 50 <= 50 is allowed


def test_initial_parameters() -> None:
    m = MacroModel(EnvConfig())
    assert m.n_segments == 8
    np.testing.assert_allclose(m.V, 15.0)
    np.testing.assert_allclose(m.R, [20.0] * 5 + [40.0 / 3.0] * 3)
    np.testing.assert_allclose(m.P, np.tile(np.eye(2), (8, 1, 1)))
    np.testing.assert_array_equal(m.segment_of_cell, np.arange(16) // 2)


# -- cell transmission --------------------------------------------------------------------


@pytest.mark.parametrize("upstream", ["inflow", "zero_gradient"])
def test_conservation(upstream: str) -> None:
    rng = np.random.default_rng(0)
    B = 200
    rho = rng.uniform(0.0, 25.0, (B, N))
    V = rng.uniform(5.0, 25.0, N)
    R = rng.uniform(8.0, 30.0, N)
    dt, dx = 1.0, 50.0
    rho_next, F = ctm_step(rho, V, R, dt, dx, upstream, inflow_to_flow(3600.0, dx))
    change = rho_next.sum(axis=1) - rho.sum(axis=1)
    boundary = dt / dx * (F[:, 0] - F[:, -1])
    np.testing.assert_allclose(change, boundary, rtol=0, atol=1e-9)
    assert np.all(F >= 0)


def test_conservation_through_macromodel() -> None:
    env = EnvConfig()
    m = MacroModel(env)
    rng = np.random.default_rng(1)
    s = random_states(rng, 64)
    s_next, _ = m.predict(s, rng.integers(-5, 4, 64))
    _, F = ctm_step(s[:, 2:2 + N], m.V_cell, m.R_cell, 1.0, 50.0, "inflow",
                    inflow_to_flow(env.scenario.inflow, 50.0))
    np.testing.assert_allclose(s_next[:, 2:2 + N].sum(1) - s[:, 2:2 + N].sum(1),
                               (F[:, 0] - F[:, -1]) / 50.0, rtol=0, atol=1e-9)


def test_uniform_subcritical_density_stays_uniform() -> None:
    # rho = 5 < rho_cr = 10 with V = 15, R = 20: f = 15 * 5 * 0.75 = 56.25 veh*m/s per
    # cell, i.e. 56.25 / 50 * 3600 = 4050 veh/h entering upstream.
    env = make_env(inflow=4050.0)
    m = MacroModel(env)
    m.V[:] = 15.0
    m.R[:] = 20.0
    assert flow(5.0, 15.0, 20.0) == pytest.approx(inflow_to_flow(4050.0, 50.0))
    s = state(300.0, 10.0, 5.0, 11.25)
    for _ in range(5):
        s, _ = m.predict(s, 0.0)
        np.testing.assert_allclose(s[2:2 + N], 5.0, atol=1e-12)
        np.testing.assert_allclose(s[2 + N:], 15.0 * (1 - 5.0 / 20.0), atol=1e-12)


def test_empty_road_stays_empty() -> None:
    env = EnvConfig()
    m = MacroModel(env, ModelConfig(upstream="zero_gradient"))
    s_next, term = m.predict(state(250.0, 15.0, 0.0), 0.0)
    np.testing.assert_array_equal(s_next[2:2 + N], 0.0)
    np.testing.assert_allclose(s_next[2 + N:], m.V_cell)  # vbar = V = 15
    assert not term
    # with the scenario's inflow only the first cell receives vehicles:
    # min(3600 veh/h = 50 veh*m/s, S_1 = 75) * dt/dx = 1 vehicle
    m2 = MacroModel(env)
    s2, _ = m2.predict(state(250.0, 15.0, 0.0), 0.0)
    np.testing.assert_allclose(s2[2:2 + N], [1.0] + [0.0] * (N - 1), atol=1e-12)
    np.testing.assert_allclose(s2[2 + N:], [15.0 * (1 - 1 / 20)] + [15.0] * (N - 1))


def test_jammed_cell_blocks_inflow() -> None:
    # a cell denser than its R has zero supply: nothing enters it, densities stay >= 0
    rho = np.array([5.0, 25.0, 0.0])
    rho_next, F = ctm_step(rho, 15.0, 20.0, 1.0, 50.0, "zero_gradient")
    assert F[1] == 0.0
    assert np.all(rho_next >= 0)


# -- platoon ODE --------------------------------------------------------------------------


def test_platoon_unconstrained_kinematics() -> None:
    # dt = 0.5 s (CFL: 2 * 15 * 0.5 <= 50) distinguishes a dt^2/2 from the paper's a dt/2
    env = make_env(dt=0.5)
    m = MacroModel(env, ModelConfig(upstream="zero_gradient"))
    x, v, a = 300.0, 10.0, 2.0
    s_next, term = m.predict(state(x, v, 0.0), a)
    assert s_next[1] == pytest.approx(v + a * 0.5)
    assert s_next[0] == pytest.approx(x + v * 0.5 + a * 0.5**2 / 2)
    assert not term
    xs, vs = platoon_step(np.array([x]), np.array([v]), np.array([a]), np.array([15.0]), 0.5,
                          15.0)
    assert xs[0] == pytest.approx(x + v * 0.5 + a * 0.125)
    assert vs[0] == pytest.approx(11.0)


def test_platoon_speed_clipped_to_zero_and_v() -> None:
    m = MacroModel(EnvConfig(), ModelConfig(upstream="zero_gradient"))
    s, _ = m.predict(state(300.0, 14.0, 0.0), 3.0)  # 14 + 3 -> 15
    assert s[1] == pytest.approx(15.0)
    assert s[0] == pytest.approx(300.0 + (14.0 + 15.0) / 2)
    s, _ = m.predict(state(300.0, 1.0, 0.0), -5.0)  # 1 - 5 -> 0
    assert s[1] == 0.0
    assert s[0] == pytest.approx(300.5)
    # a segment whose V is below the speed limit caps the platoon at that V
    m.V[:] = 12.0
    s, _ = m.predict(state(300.0, 11.0, 0.0), 3.0)
    assert s[1] == pytest.approx(12.0)


def test_platoon_held_back_by_dense_cell() -> None:
    m = MacroModel(EnvConfig(), ModelConfig(upstream="zero_gradient"))
    rho = np.zeros(N)
    rho[2] = 18.0  # the front at 310 m is in cell 3 (300-350 m), R = 20
    s_next, _ = m.predict(state(310.0, 15.0, rho), 0.0)
    rho_next_cell = s_next[2 + 2]
    expected = 15.0 * (1 - rho_next_cell / 20.0)
    assert s_next[1] == pytest.approx(expected)
    assert s_next[1] < 3.0
    assert s_next[0] == pytest.approx(310.0 + (15.0 + expected) / 2)


def test_termination_at_road_end() -> None:
    m = MacroModel(EnvConfig())
    s_next, term = m.predict(state(990.0, 15.0, 0.0), 0.0)
    assert term and s_next[0] >= 1000.0
    s_next, term = m.predict(state(980.0, 5.0, 0.0), 0.0)
    assert not term


def test_count_platoon_moves_its_count() -> None:
    env = dataclasses.replace(EnvConfig(), count_platoon=True)
    m = MacroModel(env, ModelConfig(upstream="zero_gradient"))
    rho = np.zeros(N)
    rho[1] = 1.0  # the platoon alone, front at 295 m in cell 2
    s_next, _ = m.predict(state(295.0, 15.0, rho), 0.0)  # front -> 310 m, cell 3
    expected = np.zeros(N)
    expected[2] = 1.0
    np.testing.assert_allclose(s_next[2:2 + N], expected, atol=1e-12)


# -- batching -----------------------------------------------------------------------------


def test_batched_prediction_equals_single() -> None:
    rng = np.random.default_rng(2)
    m = MacroModel(EnvConfig())
    m.V[:] = rng.uniform(10.0, 20.0, 8)
    m.R[:] = rng.uniform(10.0, 25.0, 8)
    s = random_states(rng, 50)
    a = rng.integers(-5, 4, 50).astype(float)
    s_next, term = m.predict(s, a)
    for b in range(50):
        sb, tb = m.predict(s[b], a[b])
        np.testing.assert_allclose(s_next[b], sb, rtol=0, atol=1e-12)
        assert term[b] == tb
    actions = rng.integers(0, 9, 50)
    r, s2, t2 = m.transition(s, actions)
    assert r.shape == (50,) and s2.shape == (50, DIM) and t2.shape == (50,)
    for b in range(50):
        rb, sb, tb = m.transition(s[b], int(actions[b]))
        assert rb == pytest.approx(r[b])
        np.testing.assert_allclose(sb, s2[b], atol=1e-12)


def test_transition_reward_matches_reward_function() -> None:
    rng = np.random.default_rng(3)
    env = EnvConfig()
    m = MacroModel(env)
    s = random_states(rng, 20)
    actions = rng.integers(0, 9, 20)
    r, s_next, term = m.transition(s, actions)
    accel = env.a_min + actions
    s_ref, t_ref = m.predict(s, accel)
    np.testing.assert_allclose(s_next, s_ref)
    expected = reward(s, accel, s_ref, t_ref, False, env)["reward"]
    np.testing.assert_allclose(r, expected)
    with pytest.raises(ValueError):
        m.transition(s[0], 9)


def test_predict_step_is_pure() -> None:
    rng = np.random.default_rng(4)
    s = random_states(rng, 10)
    s_copy = s.copy()
    predict_step(s, np.zeros(10), 15.0, 20.0, dt=1.0, dx=50.0, x0=200.0, v_max=15.0)
    np.testing.assert_array_equal(s, s_copy)


# -- Kalman filter ------------------------------------------------------------------------


def test_kalman_update_closed_form() -> None:
    # V = 15, R = 20: phi = [15, 0.75]; P = I; observation rho = 10, y = 6, r = 1.
    # h = [1, -10]; P h = [1, -10]; h^T P h = 1 + 100 = 101; K = [1, -10] / 102.
    # predicted speed h^T phi = 15 - 7.5 = 7.5; innovation 6 - 7.5 = -1.5.
    # phi' = [15 - 1.5/102, 0.75 + 15/102] = [14.98529412, 0.89705882]
    # P' = I - K h^T = [[101, 10], [10, 2]] / 102
    # => V = 14.98529412, R = 14.98529412 / 0.89705882 = 16.70491803
    phi, P = kalman_update(np.array([15.0, 0.75]), np.eye(2), np.array([1.0, -10.0]), 6.0, 1.0)
    np.testing.assert_allclose(phi, [15.0 - 1.5 / 102.0, 0.75 + 15.0 / 102.0], rtol=1e-14)
    np.testing.assert_allclose(P, np.array([[101.0, 10.0], [10.0, 2.0]]) / 102.0, rtol=1e-14)
    assert phi[0] / phi[1] == pytest.approx(16.70491803)

    # the same through MacroModel.update: one nonempty cell in segment 0 (cell 1 empty)
    m = MacroModel(EnvConfig())
    rho = np.zeros(N)
    rho[0] = 10.0
    vbar = np.full(N, 15.0)
    vbar[0] = 6.0
    m.update(state(300.0, 10.0, rho, vbar))
    assert m.V[0] == pytest.approx(14.98529412)
    assert m.R[0] == pytest.approx(16.70491803)
    np.testing.assert_allclose(m.P[0], np.array([[101.0, 10.0], [10.0, 2.0]]) / 102.0)
    # the other segments saw only empty cells: unchanged
    np.testing.assert_allclose(m.V[1:], 15.0)
    np.testing.assert_allclose(m.P[1:], np.tile(np.eye(2), (7, 1, 1)))


def test_kalman_batched_over_segments() -> None:
    rng = np.random.default_rng(5)
    phi = rng.uniform(0.5, 15.0, (7, 2))
    P = np.tile(np.eye(2), (7, 1, 1)) * rng.uniform(0.5, 3.0, (7, 1, 1))
    h = np.stack([np.ones(7), -rng.uniform(0, 20, 7)], axis=1)
    y = rng.uniform(0, 15, 7)
    phi_b, P_b = kalman_update(phi, P, h, y, 1.0)
    for g in range(7):
        p1, P1 = kalman_update(phi[g], P[g], h[g], y[g], 1.0)
        np.testing.assert_allclose(phi_b[g], p1, atol=1e-14)
        np.testing.assert_allclose(P_b[g], P1, atol=1e-14)


def test_kalman_recovers_known_parameters() -> None:
    # Synthetic cells on a linear diagram with noise sd 0.5 m/s. With P0 = I, r = 1 and no
    # process noise the filter is recursive least squares with a unit-weight prior at the
    # initial (V0, V0/R0); after 300 steps x 2 cells per segment the prior is negligible.
    rng = np.random.default_rng(6)
    V_true = np.array([14.0, 13.0, 12.0, 11.0, 10.0, 12.0, 13.0, 14.5])
    R_true = np.array([22.0, 24.0, 18.0, 25.0, 16.0, 12.0, 14.0, 11.0])
    m = MacroModel(EnvConfig())
    seg = m.segment_of_cell
    for _ in range(300):
        rho = rng.uniform(0.0, 1.0, N) * R_true[seg]
        vbar = V_true[seg] * (1 - rho / R_true[seg]) + rng.normal(0.0, 0.5, N)
        m.update(state(300.0, 10.0, rho, vbar))
    np.testing.assert_allclose(m.V, V_true, atol=0.3)
    np.testing.assert_allclose(m.R, R_true, rtol=0.05)


def test_kalman_skips_empty_cells_and_clips() -> None:
    m = MacroModel(EnvConfig())
    m.update(state(300.0, 10.0, 0.0, 0.0))  # every cell empty, speed 0: no information
    np.testing.assert_allclose(m.V, 15.0)
    m_all = MacroModel(EnvConfig(), ModelConfig(kalman_cells="all"))
    m_all.update(state(300.0, 10.0, 0.0, 0.0))
    assert np.all(m_all.V < 15.0)
    # absurd observations are clipped to the bounds (V also to the CFL cap dx / (2 dt))
    m2 = MacroModel(EnvConfig(), ModelConfig(P0=1e4))
    m2.update(state(300.0, 10.0, 1.0, 100.0))
    assert np.all(m2.V <= 25.0) and np.all(m2.V >= 1.0)
    assert np.all((m2.R >= 2.0) & (m2.R <= 60.0))


def test_state_dict_copy_reset() -> None:
    m = MacroModel(EnvConfig())
    rho = np.full(N, 8.0)
    m.update(state(300.0, 10.0, rho, 9.0))
    sd = m.state_dict()
    c = m.copy()
    m.update(state(300.0, 10.0, rho, 3.0))
    np.testing.assert_allclose(c.V, sd["V"])
    assert not np.allclose(m.V, sd["V"])
    m.load_state_dict(sd)
    np.testing.assert_allclose(m.params()["V"], sd["V"])
    np.testing.assert_allclose(m.P, sd["P"])
    m.reset_params()
    np.testing.assert_allclose(m.V, 15.0)
    with pytest.raises(ValueError):
        m.load_state_dict({"V": np.zeros(3), "R": sd["R"], "P": sd["P"]})
