"""The fuel polynomial k(v) and the reward components of Sec. 3.1."""

from __future__ import annotations

import numpy as np
import pytest

from replication.config import EnvConfig
from replication.core.reward import fuel_rate, reward, step_fuel


def test_fuel_polynomial_values() -> None:
    assert fuel_rate(0.0) == pytest.approx(0.99)
    # hand-evaluated: 5.7e-12*10^6 - 3.6e-9*10^5 + 7.6e-7*10^4 - 6.1e-5*10^3 + 1.9e-3*10^2
    #                 + 1.6e-2*10 + 0.99
    k10 = 5.7e-6 - 3.6e-4 + 7.6e-3 - 6.1e-2 + 1.9e-1 + 1.6e-1 + 0.99
    assert fuel_rate(10.0) == pytest.approx(k10, rel=1e-12)
    v = np.linspace(0, 15, 151)
    k = fuel_rate(v)
    assert k.shape == v.shape
    assert np.all(np.diff(k) > 0)  # increasing on [0, 15]
    assert 0.99 <= k.min() and k.max() < 1.49


def _state(x: float, v: float, rho: float, vbar: float, n: int = 16) -> np.ndarray:
    return np.concatenate([[x, v], np.full(n, rho), np.full(n, vbar)])


def test_reward_components() -> None:
    cfg = EnvConfig.from_kwargs(variant="paper", bonus_cell=5.0, bonus_end=50.0,
                                acc_weight=0.1, timeout_base=3000.0, timeout_per_m=1.0)
    s = _state(240.0, 10.0, 5.0, 10.0)
    s2 = _state(305.0, 12.0, 5.0, 10.0)  # crosses the boundaries at 250 and 300
    r = reward(s, 2.0, s2, False, False, cfg)
    assert r["r_bonus"] == pytest.approx(10.0)
    assert r["r_acc"] == pytest.approx(-0.4)
    assert r["r_ot"] == 0.0
    assert r["fuel"] == pytest.approx(fuel_rate(10.0))
    assert r["reward"] == pytest.approx(r["r_fc"] + r["r_bonus"] + r["r_ot"] + r["r_acc"])
    trunc = reward(s, 0.0, s2, False, True, cfg)
    assert trunc["r_ot"] == pytest.approx(-(3000.0 + 695.0))
    end = reward(_state(990.0, 12, 5, 10), 0.0, _state(1000.0, 12, 5, 10), True, False, cfg)
    assert end["r_bonus"] == pytest.approx(50.0)  # the end, no extra cell


def test_reward_batch_matches_single() -> None:
    cfg = EnvConfig.from_kwargs(variant="paper")
    rng = np.random.default_rng(0)
    S = np.array([_state(rng.uniform(200, 990), rng.uniform(0, 15), rng.uniform(0, 15),
                         rng.uniform(0, 15)) for _ in range(7)])
    S2 = S.copy()
    S2[:, 0] += rng.uniform(0, 30, 7)
    a = rng.integers(-5, 4, 7).astype(float)
    batch = reward(S, a, S2, np.zeros(7, bool), np.zeros(7, bool), cfg)
    for i in range(7):
        one = reward(S[i], a[i], S2[i], False, False, cfg)
        for key in one:
            assert batch[key][i] == pytest.approx(one[key])


def test_fuel_modes() -> None:
    s = _state(500.0, 4.0, 2.0, 10.0)
    assert step_fuel(s, "platoon", 1.0) == pytest.approx(fuel_rate(4.0))
    assert step_fuel(s, "network_mean", 1.0) == pytest.approx(fuel_rate(10.0))
    assert step_fuel(s, "vehicles", 1.0) == pytest.approx(32.0 * fuel_rate(10.0))
    with pytest.raises(ValueError, match="fuel_mode"):
        step_fuel(s, "bogus", 1.0)


@pytest.mark.parametrize("fuel_mode,road_weight", [("network_mean", 0.0), ("platoon", 0.0),
                                                   ("vehicles", 0.0), ("network_mean", 0.011)])
def test_reward_one_equals_batched_reward_bit_for_bit(fuel_mode, road_weight):
    """The environment's one-transition path (issue 12) gives reward()'s numbers exactly."""
    from replication.core.reward import reward_one

    cfg = EnvConfig.from_kwargs(fuel_mode=fuel_mode, road_weight=road_weight)
    sc = cfg.scenario
    rng = np.random.default_rng(1)
    n = sc.n_cells
    for k in range(3000):
        s = np.concatenate([[rng.uniform(150, 1050), rng.uniform(0, 15)],
                            rng.integers(0, 25, n) * (rng.random(n) < 0.8),
                            rng.uniform(0, 15, n)]).astype(np.float32)
        s2 = s.copy()
        s2[0] += rng.uniform(0, 40)
        s2[1] = rng.uniform(0, 15)
        s2[2:2 + n] = rng.permutation(s[2:2 + n]) if k % 7 else 0.0  # some empty roads
        a = float(rng.integers(-5, 4))
        term, trunc = bool(rng.random() < 0.3), bool(rng.random() < 0.3)
        want = {key: float(v) for key, v in reward(s, a, s2, term, trunc, cfg).items()}
        assert reward_one(s, a, s2, term, trunc, cfg) == want


def test_road_term_is_the_roads_vehicle_seconds_and_absent_by_default() -> None:
    """r_road = -road_weight * dt * sum(rho') (issue 21); at road_weight 0 the reward and the
    config's hash are the paper's."""
    from replication.config import RewardConfig, config_hash, to_dict
    from replication.core.reward import road_term

    base, road = EnvConfig.from_kwargs(), EnvConfig.from_kwargs(road_weight=0.5)
    n = base.scenario.n_cells
    s = np.zeros((2, 2 + 2 * n))
    s[:, 0], s[:, 2 + n:] = 300.0, 10.0
    s2 = s.copy()
    s2[0, 2:2 + n], s2[1, 2:2 + n] = 3.0, 0.0
    args = (np.zeros(2), s2, np.zeros(2, bool), np.zeros(2, bool))
    r0, r1 = reward(s, *args[:1], *args[1:], cfg=base), reward(s, *args, cfg=road)
    dt = base.scenario.dt
    np.testing.assert_array_equal(r1["reward"] - r0["reward"], [-0.5 * dt * 3.0 * n, 0.0])
    np.testing.assert_array_equal(road_term(s2[:, 2:2 + n], 0.5, dt), [-1.5 * dt * n, -0.0])
    assert "road_weight" not in to_dict(RewardConfig())  # the committed runs keep their names
    assert config_hash(EnvConfig.from_kwargs(road_weight=0.0)) == config_hash(base)
    assert config_hash(road) != config_hash(base)
    with pytest.raises(Exception, match="road_weight"):
        RewardConfig(road_weight=-1.0)
