"""The Krauss baseline through the environment on the calibrated scenario (real SUMO)."""

from __future__ import annotations

import pandas as pd
import pytest

from replication.config import EnvConfig
from replication.sim.rollout import state_columns
from replication.studies.baseline import load_baseline, run_krauss_baseline
from replication.studies.calibration import congestion_stats


@pytest.mark.slow
def test_krauss_baseline_is_recorded_and_congests(tmp_path) -> None:
    cfg = EnvConfig.from_kwargs(variant="calibrated", n_warmup_states=1)
    paths = run_krauss_baseline(cfg, [0], root=tmp_path)
    assert paths[0].suffix == ".npz"
    df = load_baseline(cfg, [0], root=tmp_path)
    for col in ["step", "time", *state_columns(16), "reward", "r_fc", "r_bonus", "r_ot",
                "r_acc", "fuel", "terminated", "truncated"]:
        assert col in df.columns
    body = df[df["step"] > 0]
    assert body["terminated"].astype(bool).iloc[-1] or body["truncated"].astype(bool).iloc[-1]
    parts = body[["r_fc", "r_bonus", "r_ot", "r_acc"]].sum(axis=1)
    assert (body["reward"] - parts).abs().max() < 1e-9
    rho = df[[f"rho_{i}" for i in range(1, 17)]].to_numpy()
    up = congestion_stats(rho[:, :10])
    down = congestion_stats(rho[:, 10:])
    assert up["any_share"] >= 0.5 and up["peak"] >= 12  # the queue upstream of the lane drop
    assert down["peak"] <= 10  # flowing after it
    mtime = paths[0].stat().st_mtime_ns
    again = load_baseline(cfg, [0], root=tmp_path)  # reused, not re-simulated
    assert paths[0].stat().st_mtime_ns == mtime and len(again) == len(df)
    with pytest.raises(ValueError, match="warm-up indices"):
        run_krauss_baseline(cfg, [3], root=tmp_path)
    # issue 19: a truncated or emptied recording is simulated again, never used
    good = paths[0].read_bytes()
    for damaged in (good[: len(good) // 2], b""):
        paths[0].write_bytes(damaged)
        pd.testing.assert_frame_equal(load_baseline(cfg, [0], root=tmp_path), df)
        assert paths[0].read_bytes() == good
