"""Every figure function writes its PNG and returns its path (synthetic tables, no SUMO)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from replication.pipeline import plots


def _recording(n_cells: int = 16, steps: int = 30) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    df = pd.DataFrame({"step": np.arange(steps + 1), "in_episode": np.arange(steps + 1) < 20,
                       "x_p": np.linspace(200.0, 1000.0, steps + 1),
                       "v_p": rng.uniform(0, 15, steps + 1)})
    for i in range(1, n_cells + 1):
        df[f"rho_{i}"] = rng.uniform(0, 17, steps + 1)
    return df


def test_the_evaluation_figures(tmp_path) -> None:
    rate = pd.DataFrame([{"method": m, "step": k, "mean": 1.1 + 0.01 * k, "std": 0.02,
                          "count": 10, "hdv_mean": 0.1} for m in ("krauss", "dyna", "dqn")
                         for k in range(1, 20)])
    sweep = pd.DataFrame([{"inflow": q, "method": m, "tts_vehh_reduction_pct": r,
                           "tts_vehh_reduction_pct_ci_low": r - 1,
                           "tts_vehh_reduction_pct_ci_high": r + 1}
                          for q in (2800.0, 3600.0) for m, r in (("krauss", 0.0),
                                                                  ("dyna", -3.0),
                                                                  ("no_platoon", 0.5))])
    rec = _recording()
    made = [plots.plot_fuel_rate_all(rate, tmp_path / "a.png"),
            plots.plot_network_sweep(sweep, tmp_path / "b.png"),
            plots.plot_trajectories({"Krauss": rec, "Dyna-Q": rec}, tmp_path / "c.png",
                                    200.0, 50.0),
            plots.plot_density_heatmaps({"mean": rec[[f"rho_{i}" for i in range(1, 17)]]
                                         .to_numpy()}, tmp_path / "d.png")]
    for path in made:
        assert path.exists() and path.stat().st_size > 10_000
    again = plots.plot_network_sweep(sweep, tmp_path / "b2.png")
    assert again.read_bytes() == made[1].read_bytes()  # the same data, the same file
