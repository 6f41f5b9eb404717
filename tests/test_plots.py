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


def _forest_summary() -> pd.DataFrame:
    rows = []
    for m, r in (("krauss", 0.0), ("dyna", 2.0), ("dqn", -1.0), ("speed_hold", 5.0)):
        row = {"method": m, "n": 8}
        for col in ("fuel_reduction_of_means_pct", "fuel_all_L_reduction_pct",
                    "tts_vehh_reduction_pct", "discharged_diff", "dfuel_length", "dfuel_rate"):
            key = col if not col.startswith("dfuel") else f"{col}_mean"
            row[key] = r
            row[f"{col}_ci_low"], row[f"{col}_ci_high"] = r - 1.0, r + 1.0
        row["dfuel_mean"] = 2 * r
        rows.append(row)
    return pd.DataFrame(rows)


def test_the_report_figures_from_the_tables(tmp_path) -> None:
    summary = _forest_summary()
    made = [plots.plot_forest(summary, tmp_path / "f.png", paper_fuel_pct=10.11),
            plots.plot_fuel_decomposition(summary, tmp_path / "d.png"),
            plots.plot_learning_curves(
                {a: pd.DataFrame({"step": [0, 50_000, 150_000], "mean": [-3000.0, -100, -50],
                                  "min": [-3500.0, -200, -60], "max": [-2500.0, -50, -40]})
                 for a in ("dyna", "dqn")}, tmp_path / "l.png")]
    for path in made:
        assert path.exists() and path.stat().st_size > 10_000
    studies = tmp_path / "studies" / "planning_steps"
    studies.mkdir(parents=True)
    (studies / "fig_planning_steps.png").write_bytes(made[0].read_bytes())
    (studies / "fig_planning_steps_policy.png").write_bytes(made[1].read_bytes())
    copies = plots.copy_study_figures(tmp_path / "studies", tmp_path / "figs")
    assert [c.name for c in copies] == ["study_planning_steps.png",
                                        "study_planning_steps_policy.png"]
    assert [c.read_bytes() for c in copies] == [m.read_bytes() for m in made[:2]]


def test_one_style_for_every_controller() -> None:
    from replication.pipeline import style

    # a display name finds the same style as its key (fig4 passed names, the others keys)
    assert style.method_style("Dyna-Q") == style.method_style("dyna") == style.METHODS["dyna"]
    assert style.method_style("DQN").colour != style.method_style("Dyna-Q").colour
    colours = [s.colour for s in style.METHODS.values()]
    assert len(set(colours)) == len(colours)
    assert plots._method_label("dqn") == ("DQN", style.METHODS["dqn"].colour)


def test_the_sweep_keeps_each_controller_inside_its_demand() -> None:
    demands = [2800.0, 3000.0, 3200.0, 3600.0]
    for n in (1, 3, 6):
        for k in range(n):
            x = plots.sweep_positions(np.array(demands), demands, k, n)
            assert np.all(np.abs(x - np.arange(len(demands))) < 0.5)


def test_the_lane_drop_on_the_cell_axis() -> None:
    # 200 m of preheating, 50 m cells, the drop at 700 m: between cells 10 and 11
    assert plots.lane_drop_cell(200.0, 50.0, 700.0) == 10.5
