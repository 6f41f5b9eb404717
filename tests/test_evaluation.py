"""Fuel reduction, its two definitions and their bootstrap intervals (no simulation)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from replication.studies.evaluation import fuel_reduction, reduction_intervals, summarise


def _metrics(krauss: list[float], policy: dict[str, list[float]]) -> pd.DataFrame:
    rows = [{"controller": "krauss", "episode": i, "fuel": f} for i, f in enumerate(krauss)]
    for name, fuels in policy.items():
        rows += [{"controller": name, "episode": i, "fuel": f} for i, f in enumerate(fuels)]
    df = pd.DataFrame(rows)
    df["method"] = df["controller"].map(lambda c: c.split("-")[0])  # written at recording
    for col in ("reward", "travel_time", "share_congested", "peak_density"):
        df[col] = 0.0
    df["timed_out"] = False
    return df


def test_paper_arithmetic_is_the_reduction_of_means() -> None:
    iv = reduction_intervals(np.array([395.60]), np.array([440.12]))
    assert iv["of_means"] == pytest.approx(10.115, abs=1e-3)  # 1 - 395.60 / 440.12


def test_the_two_definitions_differ_when_episodes_differ() -> None:
    # a long Krauss episode (400 L, 25 % saved) and a short one (100 L, 0 % saved)
    iv = reduction_intervals(np.array([300.0, 100.0]), np.array([400.0, 100.0]))
    assert iv["of_means"] == pytest.approx(20.0)  # 1 - 400 / 500
    assert iv["mean_of"] == pytest.approx(12.5)  # (25 + 0) / 2


def test_intervals_are_seeded_and_contain_the_estimate() -> None:
    rng = np.random.default_rng(3)
    base = rng.uniform(150, 400, size=24)
    fuel = base * rng.uniform(0.7, 1.1, size=24)
    a, b = reduction_intervals(fuel, base, seed=1), reduction_intervals(fuel, base, seed=1)
    assert a == b
    for key in ("of_means", "mean_of"):
        assert a[f"{key}_ci_low"] < a[key] < a[f"{key}_ci_high"]
    wide = reduction_intervals(fuel[:6], base[:6], seed=1)
    assert (wide["mean_of_ci_high"] - wide["mean_of_ci_low"]
            > a["mean_of_ci_high"] - a["mean_of_ci_low"])


def test_summarise_pairs_every_seed_with_the_same_krauss_episode() -> None:
    krauss = [400.0, 100.0, 200.0]
    m = _metrics(krauss, {"dyna-seed0": [300.0, 100.0, 180.0],
                          "dyna-seed1": [320.0, 90.0, 200.0]})
    red = fuel_reduction(m)
    assert red.loc[red["controller"] == "dyna-seed1", "fuel_baseline"].tolist() == krauss
    s = summarise(m).set_index("method")
    assert s.loc["dyna", "n"] == 6 and s.loc["krauss", "n"] == 3
    dy = s.loc["dyna"]
    expected = 100 * (1 - np.mean([300, 100, 180, 320, 90, 200]) / np.mean(krauss * 2))
    assert dy["fuel_reduction_of_means_pct"] == pytest.approx(expected)
    assert dy["fuel_reduction_of_means_pct_ci_low"] <= expected
    assert expected <= dy["fuel_reduction_of_means_pct_ci_high"]
    assert s.loc["krauss", "fuel_reduction_of_means_pct"] == 0.0


def test_random_policy_is_seeded_and_uses_every_action() -> None:
    from replication.studies.evaluation import random_policy

    obs = np.zeros(34, dtype=np.float32)
    first = random_policy(9, seed=5)(obs)
    pol1, pol2 = random_policy(9, seed=5), random_policy(9, seed=5)
    seq1, seq2 = [pol1(obs) for _ in range(500)], [pol2(obs) for _ in range(500)]
    assert seq1 == seq2 and seq1[0] == first
    assert set(seq1) == set(range(9))


def test_the_fuel_difference_splits_into_length_and_rate() -> None:
    m = _metrics([400.0, 100.0], {"dyna-seed0": [300.0, 120.0]})
    m["steps"] = [300, 80, 250, 100]
    red = fuel_reduction(m)
    dy = red[red["controller"] == "dyna-seed0"]
    assert np.allclose(dy["dfuel_length"] + dy["dfuel_rate"], dy["dfuel"])
    # episode 0: 50 fewer steps at Krauss's 4/3 L/s, then 250 steps at 0.0667 L/s less
    assert dy["dfuel_length"].iloc[0] == pytest.approx(-50 * 400 / 300)
    assert dy["dfuel"].iloc[0] == pytest.approx(-100.0)


def test_speed_hold_holds_its_speed_then_drives_on() -> None:
    from replication.config import EnvConfig
    from replication.studies.evaluation import speed_hold_policy

    cfg = EnvConfig()
    pol = speed_hold_policy(cfg, 8.0)
    obs = np.zeros(cfg.scenario.obs_dim, dtype=np.float32)
    for x, v, accel in ((300.0, 15.0, -5), (300.0, 8.0, 0), (300.0, 7.0, 1), (300.0, 0.0, 3),
                        (750.0, 8.0, 3), (750.0, 15.0, 0)):
        obs[0], obs[1] = x, v
        assert cfg.action_to_accel(pol(obs)) == accel


@pytest.mark.slow
def test_recordings_are_keyed_by_the_policy_not_only_its_name(tmp_path) -> None:
    """Two policies called ``dyna-seed0`` (say of two profiles) never share an episode file."""
    from replication.config import EvalConfig
    from replication.pipeline.experiments import env_config
    from replication.studies.evaluation import Controller, evaluate, record_controller

    cfg, ev = env_config("quick"), EvalConfig()
    fast = Controller("max_accel", "max_accel", "policy", stem="dyna-seed0-aaaa")
    slow = Controller("speed_hold", "speed_hold", "policy", stem="dyna-seed0-bbbb")
    paths = [record_controller(cfg, c, [0], ev, tmp_path)[0] for c in (fast, slow)]
    assert paths[0] != paths[1] and all(p.exists() for p in paths)
    m = evaluate(cfg, [fast, slow], [0, 0], ev, tmp_path)  # reused, not re-simulated
    assert m.loc[0, "steps"] < m.loc[2, "steps"]  # full throttle arrives sooner


# -- recordings (issue 19's recorded episodes, issue 24's format) ---------------------------

def _window_like(n: int = 5) -> pd.DataFrame:
    """A small table with every kind of column a window recording has."""
    return pd.DataFrame({
        "controller": "krauss", "seed": -1, "episode": 3, "step": np.arange(n),
        "in_episode": np.arange(n) < 3, "x_p": np.float32(np.linspace(200, 300, n)).astype(float),
        "reward": np.linspace(-1.0, 1.0, n) / 3.0, "action": [np.nan, 1.0, 2.0, np.nan, np.nan],
        "terminated": [np.nan, False, True, np.nan, np.nan], "n_hdv": [60, 61, 62, 63, 64]})


def test_a_recording_reads_back_value_for_value(tmp_path) -> None:
    from replication.sim.rollout import read_recording, write_recording

    df = _window_like()
    path = write_recording(df, tmp_path / "w.npz", {"episode": 3})
    back = read_recording(path, {"episode": 3})
    assert list(back.columns) == list(df.columns)
    for col in df.columns:
        a, b = df[col].to_numpy(), back[col].to_numpy()
        assert all((x == y) or (x != x and y != y) for x, y in zip(a, b, strict=True)), col
    assert back["x_p"].dtype == np.float64 and back["n_hdv"].dtype == np.int64
    assert write_recording(df, tmp_path / "v.npz", {"episode": 3}).read_bytes() == \
        path.read_bytes()  # the same recording, the same bytes


def _edit_values(path) -> None:
    """Double one stored column inside the zip, leaving the manifest as it was."""
    import io
    import zipfile

    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    name = next(n for n in members if n != "__meta__.npy"
                and np.load(io.BytesIO(members[n])).dtype.kind == "f")
    arr = np.load(io.BytesIO(members[name])) * 2
    buf = io.BytesIO()
    np.save(buf, arr)
    members[name] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)


@pytest.mark.parametrize("damage", ["truncate", "edit", "empty", "swap", "garbage"])
def test_a_damaged_recording_is_refused_naming_the_file(tmp_path, damage) -> None:
    from replication.sim.rollout import (
        RecordingError,
        read_recording,
        recording_ok,
        write_recording,
    )

    path = write_recording(_window_like(), tmp_path / "w.npz", {"episode": 3})
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "edit":
        _edit_values(path)
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "swap":  # another state's recording copied in
        write_recording(_window_like().assign(episode=4), path, {"episode": 4})
    else:
        path.write_bytes(np.random.default_rng(0).bytes(500))
    with pytest.raises(RecordingError, match=str(path.name)):
        read_recording(path, {"episode": 3})
    assert not recording_ok(path, {"episode": 3})


def _flip_deep_in_compressed_data(path) -> None:
    """Flip one byte in the middle of the largest array's deflate stream, at the first place
    (from the middle on) where the stream no longer decodes (``zlib.error``)."""
    import struct
    import zipfile
    import zlib

    with zipfile.ZipFile(path) as zf:
        info = max(zf.infolist(), key=lambda i: i.compress_size)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26:
                                                    info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    for at in range(start + info.compress_size // 2, start + info.compress_size):
        raw[at] ^= 0xFF
        try:
            zlib.decompressobj(-15).decompress(bytes(raw[start:start + info.compress_size]))
        except zlib.error:
            path.write_bytes(bytes(raw))
            return
        raw[at] ^= 0xFF
    raise AssertionError("no byte of the stream breaks it")  # pragma: no cover


@pytest.mark.parametrize("damage", ["flip", "folder"])
def test_a_recording_that_does_not_decode_is_refused_and_replaced(tmp_path, damage,
                                                                   capsys) -> None:
    """A flipped byte deep in the compressed data (``zlib.error`` inside numpy's reader) and
    a folder in place of the file are damage like a failed hash: refused, reported once on
    stderr by :func:`recording_ok`, and written over by the next recording (issue 33)."""
    from replication.sim.rollout import (
        RecordingError,
        read_recording,
        recording_ok,
        write_recording,
    )

    path = write_recording(_window_like(), tmp_path / "w.npz", {"episode": 3})
    if damage == "flip":
        _flip_deep_in_compressed_data(path)
        with pytest.raises(RecordingError, match=str(path.name)):
            read_recording(path, {"episode": 3})
    else:
        path.unlink()
        (path / "inside").mkdir(parents=True)
    capsys.readouterr()
    assert not recording_ok(path, {"episode": 3})
    assert not recording_ok(path, {"episode": 3})  # checked again, said once
    write_recording(_window_like(), path, {"episode": 3})
    said = capsys.readouterr().err.splitlines()
    assert len(said) == 1 and path.name in said[0] and "simulated again" in said[0], said
    pd.testing.assert_frame_equal(read_recording(path, {"episode": 3}), _window_like(),
                                  check_dtype=False)


def test_no_flipped_bit_of_a_recording_escapes_as_another_error(tmp_path) -> None:
    """Every single-bit flip of a small recording is a :class:`RecordingError` (or reads
    back the same values), never zlib's, zip's or numpy's own exception (issue 33)."""
    from replication.sim.rollout import RecordingError, read_recording, write_recording

    path = write_recording(_window_like(), tmp_path / "w.npz", {"episode": 3})
    good = path.read_bytes()
    for at in range(len(good)):
        raw = bytearray(good)
        raw[at] ^= 1 << (at % 8)
        path.write_bytes(bytes(raw))
        try:
            read_recording(path, {"episode": 3})
        except RecordingError:
            pass


@pytest.mark.slow
def test_a_damaged_window_is_simulated_again_and_parallel_equals_serial(tmp_path) -> None:
    """Windows recorded over two processes equal those of one, value for value, and a
    truncated, edited, emptied, swapped or bit-flipped recording (``zlib.error``) and a
    folder in its place are simulated again (real SUMO)."""
    import dataclasses

    from replication.config import EvalConfig
    from replication.pipeline.experiments import env_config
    from replication.sim.rollout import read_recording
    from replication.studies.evaluation import (
        evaluate,
        recording_key,
        recording_path,
        reference_controllers,
    )

    cfg = dataclasses.replace(env_config("quick"), time_limit=100)
    ev = EvalConfig(window=150.0, references=("krauss", "random", "max_accel"))
    ev.check_env(cfg, 2)
    ctrls = reference_controllers(ev)
    serial = evaluate(cfg, ctrls, [0, 1], ev, tmp_path / "serial", workers=1)
    parallel = evaluate(cfg, ctrls, [0, 1], ev, tmp_path / "parallel", workers=2)
    pd.testing.assert_frame_equal(serial, parallel)
    for c in ctrls:
        for i in (0, 1):
            a = recording_path(cfg, c, i, ev, tmp_path / "serial")
            assert a.read_bytes() == recording_path(cfg, c, i, ev, tmp_path / "parallel"
                                                    ).read_bytes()
    paths = [recording_path(cfg, ctrls[1], i, ev, tmp_path / "serial") for i in (0, 1)]
    good = paths[0].read_bytes()
    for damage in ("truncate", "edit", "empty", "swap", "flip", "folder"):
        if damage == "truncate":
            paths[0].write_bytes(good[: len(good) // 3])
        elif damage == "edit":
            _edit_values(paths[0])
        elif damage == "empty":
            paths[0].write_bytes(b"")
        elif damage == "flip":  # zlib.error deep in the data (issue 33)
            _flip_deep_in_compressed_data(paths[0])
        elif damage == "folder":
            paths[0].unlink()
            (paths[0] / "inside").mkdir(parents=True)
        else:
            paths[0].write_bytes(paths[1].read_bytes())
        again = evaluate(cfg, ctrls, [0, 1], ev, tmp_path / "serial", workers=1)
        pd.testing.assert_frame_equal(again, serial)
        assert paths[0].read_bytes() == good, damage
    read_recording(paths[0], recording_key(cfg, ctrls[1], 0, ev))


def test_a_recording_of_the_former_layout_is_refused_and_a_read_counts_as_its_check(
        tmp_path) -> None:
    """Format 2 stacks the columns stored alike (a few arrays, not one per column); a file of
    format 1 is refused (so simulated again); a full read marks that file version verified,
    and a changed file is checked again."""
    import json
    import zipfile

    from replication.sim import rollout

    df = _window_like()
    path = rollout.write_recording(df, tmp_path / "w.npz", {"episode": 3})
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    with np.load(path) as z:
        const = [c for c, k in zip(df.columns, json.loads(str(z["__meta__"]))["kinds"],
                                   strict=True) if k == "const"]
    stored = {(arr.dtype.str, kind) for arr, kind in
              (rollout._column_array(df[c]) for c in df.columns if c not in const)}
    assert len(names) == 1 + len(stored) < len(df.columns)  # the manifest, one per dtype+kind
    rollout.read_recording(path, {"episode": 3})
    assert rollout._version(path, {"episode": 3}) in rollout._VERIFIED
    with np.load(path) as z:
        arrays = {n: z[n] for n in z.files}
    meta = json.loads(str(arrays["__meta__"]))
    arrays["__meta__"] = np.asarray(json.dumps({**meta, "format": 1}, sort_keys=True))
    np.savez_compressed(path, **arrays)
    with pytest.raises(rollout.RecordingError, match="unknown layout"):
        rollout.read_recording(path, {"episode": 3})
    assert not rollout.recording_ok(path, {"episode": 3})
