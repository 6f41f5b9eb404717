"""Which documented SUMO driver settings give the lane drop a capacity drop (issue 35, item 1).

Each setting is a set of ScenarioConfig overrides on the calibrated road (Krauss
``accel``, ``tau``, ``sigma``; LC2013 ``lcAssertive``, ``lcCooperative``, ``lcSpeedGain``;
``departSpeed``), measured exactly as notebook 01 measures each road
(``replication.studies.capacity``) over a coarser grid. Prints one markdown table row per
setting (docs/calibration.md, "The capacity drop", has the output) and writes the runs to
``--out`` (CSV).

    PYTHONPATH=$PWD .venv/bin/python scripts/capacity_drop_settings.py --workers 2

A bad setting is one line on stderr and exit status 2, before anything runs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

SETTINGS: dict[str, dict[str, object]] = {
    "calibrated (accel 2.6)": {},
    "accel 1.5": {"hdv_accel": 1.5},
    "accel 1.0 (the capacity_drop road)": {"hdv_accel": 1.0},
    "accel 1.0, tau 1.0": {"hdv_accel": 1.0, "hdv_tau": 1.0},
    "sigma 0.9": {"hdv_sigma": 0.9},
    "lcAssertive 0.3": {"hdv_lc_assertive": 0.3},
    "lcCooperative 0, lcSpeedGain 5": {"hdv_lc_cooperative": 0.0, "hdv_lc_speed_gain": 5.0},
    "departSpeed desired": {"depart_speed": "desired"},
}
"""The settings tried, by name: overrides of the calibrated road."""


def main(argv: list[str] | None = None) -> int:
    """Measure every setting (a bad argument is one line and exit 2, before anything runs)."""
    import pandas as pd

    from replication.__main__ import at_least, script_parser
    from replication.config import DropConfig, scenario_variant
    from replication.io import atomic_to_csv
    from replication.studies.capacity import drop_runs, drop_summary

    ap = script_parser(prog="capacity_drop_settings.py", description=__doc__.splitlines()[0])
    ap.add_argument("--demands", type=float, nargs="+",
                    default=[2600.0, 2800.0, 3000.0, 3200.0, 3400.0, 3600.0, 3800.0, 4000.0])
    ap.add_argument("--seeds", type=at_least(0), nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=at_least(1), default=1)
    ap.add_argument("--out", type=Path, default=Path("data/calibration/drop_settings.csv"))
    args = ap.parse_args(argv)
    dc = DropConfig(demands=tuple(args.demands), seeds=tuple(args.seeds))
    roads = {name: scenario_variant("calibrated", **ov) for name, ov in SETTINGS.items()}
    print("| setting | C veh/h | q_d veh/h | drop % [95 % CI] | first breakdown veh/h |")
    print("|---|---:|---:|---:|---:|")
    frames = []
    t0 = time.perf_counter()
    for name, cfg in roads.items():
        runs = drop_runs(cfg, dc, workers=args.workers).assign(setting=name)
        frames.append(runs)
        r = drop_summary(runs.assign(variant=name)).iloc[0]
        drop = ("n/a" if pd.isna(r["drop_pct"]) else
                f"{r['drop_pct']:.1f} [{r['drop_ci_low']:.1f}, {r['drop_ci_high']:.1f}]")
        print(f"| {name} | {r['capacity']:.0f} | {r['discharge']:.0f} | {drop} | "
              f"{r['breakdown_demand']:.0f} |", flush=True)
    atomic_to_csv(pd.concat(frames, ignore_index=True), args.out)
    print(f"{len(SETTINGS)} settings in {time.perf_counter() - t0:.0f} s; runs in {args.out}",
          file=sys.stderr)
    return 0

if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
