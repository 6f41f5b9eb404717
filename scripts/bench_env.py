"""Benchmark: SUMO alone, bare libsumo stepping, and the environment's step rate.

Usage: ``.venv/bin/python scripts/bench_env.py [--variant calibrated] [--steps 3000]``.
Prints a markdown table (docs/benchmarks.md holds the numbers of a run). Bare libsumo, the
environment and the environment as it was before issue 12 (``LegacyPlatoonEnv``: the same
step with the former observation, snapshot and reward code) are measured in turns,
``--rounds`` times each; the row shows the round with the median ratio env / libsumo (every
ratio of the rounds in brackets), so that the numbers of a row share one load.
"""

from __future__ import annotations

import platform
import subprocess
import sys
import time

import numpy as np

from replication.config import EnvConfig
from replication.core.cells import bin_cells
from replication.core.reward import reward
from replication.sim.env import PlatoonEnv
from replication.sim.scenario import build_scenario, sumo_binary
from replication.sim.sumo_sim import PLATOON_ID, Snapshot, SumoError, _libsumo


class LegacyPlatoonEnv(PlatoonEnv):
    """The environment's step as before issue 12 (same numbers, former code path)."""

    def _snapshot(self):
        sim = self._sim
        ls = _libsumo()
        raw = getattr(ls, "_libsumo", None)
        get_ids = getattr(raw, "edge_getLastStepVehicleIDs", ls.edge.getLastStepVehicleIDs)
        get_pos = getattr(raw, "vehicle_getLanePosition", ls.vehicle.getLanePosition)
        get_speed = getattr(raw, "vehicle_getSpeed", ls.vehicle.getSpeed)
        pos, speed, p_pos, p_speed = [], [], np.nan, np.nan
        for edge, off in sim._edge_offsets(False):
            for vid in get_ids(edge):
                if vid == PLATOON_ID:
                    p_pos, p_speed = off + get_pos(vid), get_speed(vid)
                    continue
                pos.append(off + get_pos(vid))
                speed.append(get_speed(vid))
        state = "arrived" if sim.platoon_arrived else ("pending" if np.isnan(p_pos)
                                                        else "running")
        if state == "arrived":
            p_pos = self.config.scenario.road_length
        return Snapshot(sim.time(), np.array(pos), np.array(speed), float(p_pos),
                        float(p_speed), state)

    def _observe(self, v_prev):
        sc = self.config.scenario
        snap = self._snapshot()
        rho, vbar = bin_cells(snap.pos, snap.speed, sc.preheat_length, sc.dx, self._n,
                              self._empty_speed)
        if snap.platoon_state == "arrived":
            x_p, v_p = sc.road_length, (v_prev if v_prev is not None else sc.speed_limit)
        else:
            x_p, v_p = snap.platoon_pos, snap.platoon_speed
        obs = np.concatenate([[x_p, v_p], rho, vbar]).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(action)
        cfg, sim = self.config, self._sim
        sc = cfg.scenario
        v_p = float(self._obs[1])
        accel = float(cfg.action_to_accel(int(action)))
        speed_cmd = float(np.clip(v_p + accel * sc.dt, 0.0, sc.speed_limit))
        try:
            sim.set_platoon_speed(speed_cmd)
            sim.step()
            obs = self._observe(v_p)
        except SumoError:
            self._needs_reset = True
            raise
        self._steps += 1
        terminated = bool(sim.platoon_arrived)
        truncated = (not terminated) and self._steps >= cfg.time_limit
        comps = reward(self._obs, accel, obs, terminated, truncated, cfg)
        self._obs = obs
        if terminated or truncated:
            self._needs_reset = True
        info = {k: float(v) for k, v in comps.items() if k != "reward"}
        info.update(time=sim.time(), accel=accel, speed_cmd=speed_cmd)
        return obs.copy(), float(comps["reward"]), terminated, truncated, info


def bench_sumo_binary(cfg: EnvConfig, steps: int) -> float:
    """Steps/s of the ``sumo`` binary over the first ``steps`` s (process start included)."""
    files = build_scenario(cfg.scenario, cfg.time_limit)
    t0 = time.perf_counter()
    subprocess.run([sumo_binary(), "-c", str(files.sumocfg), "--end", str(steps)], check=True,
                   capture_output=True)
    return steps / (time.perf_counter() - t0)


def bench_libsumo(cfg: EnvConfig, steps: int) -> float:
    """Steps/s of bare ``libsumo.simulationStep`` over the same traffic as the environment.

    Starts from the environment's warm-up state 0 and runs episodes of the environment's
    typical length (reloading the state with ``--load-state`` between them, excluded from the
    timing), so both measure the same congested road.
    """
    import libsumo

    env = PlatoonEnv(cfg)
    state = env.warmup_state(0)
    files = env.files
    env.close()
    args = ["-c", str(files.sumocfg), "--load-state", str(state), "--no-step-log", "true"]
    libsumo.start([sumo_binary(), *args])
    elapsed, done, horizon = 0.0, 0, 150
    while done < steps:
        n = min(horizon, steps - done)
        t0 = time.perf_counter()
        for _ in range(n):
            libsumo.simulationStep()
        elapsed += time.perf_counter() - t0
        done += n
        libsumo.load(args)
    libsumo.close()
    return steps / elapsed


def bench_env(cfg: EnvConfig, steps: int, cls=PlatoonEnv) -> tuple[float, float]:
    """(steps/s of ``env.step`` with observation and reward, ms per ``reset``).

    The platoon holds its speed (action 5, +0 m/s^2), so episodes last as long as the
    traffic lets it; resets are timed separately.
    """
    env = cls(cfg)
    env.reset(seed=0)  # builds the warm-up states outside the timing
    for i in range(cfg.n_warmup_states):
        env.warmup_state(i)
    n_resets, t_reset, t_step = 0, 0.0, 0.0
    t0 = time.perf_counter()
    env.reset(seed=0)
    t_reset += time.perf_counter() - t0
    n_resets += 1
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(5)
        t_step += time.perf_counter() - t0
        if term or trunc:
            t0 = time.perf_counter()
            env.reset()
            t_reset += time.perf_counter() - t0
            n_resets += 1
    env.close()
    return steps / t_step, 1000.0 * t_reset / n_resets


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    parser = script_parser(description=__doc__)
    parser.add_argument("--variant", action="append", default=[])
    parser.add_argument("--steps", type=at_least(1), default=3000)
    parser.add_argument("--rounds", type=at_least(1), default=3)
    args = parser.parse_args(argv)
    variants = args.variant or ["paper", "calibrated"]
    print(f"machine: {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}, steps per measurement: {args.steps}, median of "
          f"{args.rounds} rounds\n")
    print("| variant | sumo binary (steps/s) | bare libsumo (steps/s) | env.step (steps/s) "
          "| env / libsumo | env's own cost per step (us) | before: env.step (steps/s) "
          "| before: env / libsumo | before: own cost (us) | reset (ms) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for v in variants:
        cfg = EnvConfig.from_kwargs(variant=v)
        sb = bench_sumo_binary(cfg, args.steps)
        rounds = []
        for _ in range(args.rounds):  # in turns, so that the three of a round share the load
            ls = bench_libsumo(cfg, args.steps)
            es, rs = bench_env(cfg, args.steps)
            old = bench_env(cfg, args.steps, LegacyPlatoonEnv)[0]
            rounds.append((es / ls, ls, es, old, rs))
        # the round with the median ratio env / libsumo, so that every number of a row comes
        # from one round
        r, ls, es, old, rs = sorted(rounds)[len(rounds) // 2]
        own, own_old = 1e6 / es - 1e6 / ls, 1e6 / old - 1e6 / ls
        spread = ", ".join(f"{x[0]:.2f}" for x in rounds)
        print(f"| {v} | {sb:.0f} | {ls:.0f} | {es:.0f} | {r:.2f} ({spread}) | {own:.0f} | "
              f"{old:.0f} | {old / ls:.2f} | {own_old:.0f} | {rs:.1f} |")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
