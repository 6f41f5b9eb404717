"""Benchmark of the macroscopic model (replication/core/model.py); not a test.

Times (a) one batched prediction of ``64 x N`` transitions (the planning minibatches of one
real step of Dyna-Q with N planning updates) against a per-sample Python loop, and (b) one
Kalman update of all segments against a loop over segments, and prints a markdown table.

    python scripts/bench_model.py [--planning-steps 10] [--repeats 20]
"""

from __future__ import annotations

import platform
import sys
import time
from collections.abc import Callable

import numpy as np

from replication.config import EnvConfig
from replication.core.model import MacroModel, PersistenceModel, kalman_update


def _best_time(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``fn`` over ``repeats`` runs, s."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _cpu_name() -> str:
    """CPU model name from /proc/cpuinfo where available."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _states(rng: np.random.Generator, B: int, n: int) -> np.ndarray:
    x = rng.uniform(200.0, 990.0, B)
    v = rng.uniform(0.0, 15.0, B)
    rho = rng.uniform(0.0, 20.0, (B, n))
    vbar = rng.uniform(0.0, 15.0, (B, n))
    return np.concatenate([x[:, None], v[:, None], rho, vbar], axis=1)


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    parser = script_parser(description=__doc__.splitlines()[0])
    parser.add_argument("--planning-steps", type=at_least(1), default=10, help="N (default 10)")
    parser.add_argument("--repeats", type=at_least(1), default=20, help="timing repeats (best of)")
    args = parser.parse_args(argv)

    env = EnvConfig()
    model = MacroModel(env)
    n = model.n_cells
    B = 64 * args.planning_steps
    rng = np.random.default_rng(0)
    s = _states(rng, B, n)
    actions = rng.integers(0, env.n_actions, B)
    obs = _states(rng, 1, n)[0]

    accel = (env.a_min + actions).astype(np.float64)

    def predict_batched() -> object:
        return model.predict(s, accel)

    def predict_looped() -> object:
        return [model.predict(s[b], accel[b]) for b in range(B)]

    def batched() -> object:
        return model.transition(s, actions)

    def looped() -> object:
        return [model.transition(s[b], int(actions[b])) for b in range(B)]

    def update_all() -> object:
        m = model.copy()
        m.update(obs)
        return m

    def copy_only() -> object:
        return model.copy()

    persistence = PersistenceModel(env)

    def persistence_batched() -> object:
        return persistence.transition(s, actions)

    def persistence_looped() -> object:
        return [persistence.transition(s[b], int(actions[b])) for b in range(B)]

    def update_looped() -> object:
        # the same update, one segment and one cell at a time
        rho, vbar = obs[2:2 + n], obs[2 + n:]
        out = []
        for g in range(model.n_segments):
            phi = np.array([model.V[g], model.V[g] / model.R[g]])
            P = model.P[g]
            for i in np.flatnonzero(model.segment_of_cell == g):
                if rho[i] > 0:
                    phi, P = kalman_update(phi, P, np.array([1.0, -rho[i]]), vbar[i], 1.0)
            out.append((phi, P))
        return out

    loop_repeats = max(1, args.repeats // 5)
    t_pbatch = _best_time(predict_batched, args.repeats)
    t_ploop = _best_time(predict_looped, loop_repeats)
    t_batch = _best_time(batched, args.repeats)
    t_loop = _best_time(looped, loop_repeats)
    t_pers = _best_time(persistence_batched, args.repeats)
    t_pers_loop = _best_time(persistence_looped, loop_repeats)
    t_copy = _best_time(copy_only, args.repeats * 5)
    t_upd = max(_best_time(update_all, args.repeats * 5) - t_copy, 0.0)
    t_upd_loop = _best_time(update_looped, args.repeats)

    seg = model.n_segments
    print(f"Machine: {_cpu_name()}, Python "
          f"{platform.python_version()}, numpy {np.__version__}; best of {args.repeats} runs.")
    print()
    print("| operation | size | batched (one call) | per-sample Python loop | speed-up |")
    print("|---|---|---|---|---|")
    print(f"| `predict` | {B} transitions (64 x N, N = {args.planning_steps}) | "
          f"{t_pbatch * 1e3:.2f} ms = {t_pbatch / B * 1e6:.2f} us/transition | "
          f"{t_ploop * 1e3:.1f} ms = {t_ploop / B * 1e6:.1f} us/transition | "
          f"{t_ploop / t_pbatch:.0f}x |")
    print(f"| `transition` (predict + reward) | {B} transitions (64 x N, N = "
          f"{args.planning_steps}) | {t_batch * 1e3:.2f} ms = {t_batch / B * 1e6:.2f} us/transition"
          f" | {t_loop * 1e3:.1f} ms = {t_loop / B * 1e6:.1f} us/transition | "
          f"{t_loop / t_batch:.0f}x |")
    print(f"| `PersistenceModel.transition` (issue 13's naive model) | {B} transitions | "
          f"{t_pers * 1e3:.2f} ms = {t_pers / B * 1e6:.2f} us/transition | "
          f"{t_pers_loop * 1e3:.1f} ms = {t_pers_loop / B * 1e6:.1f} us/transition | "
          f"{t_pers_loop / t_pers:.0f}x |")
    print(f"| `update` (Kalman, Eq. 6) | {seg} segments x {model.cfg.cells_per_segment} cells |"
          f" {t_upd * 1e6:.1f} us = {t_upd / seg * 1e6:.2f} us/segment |"
          f" {t_upd_loop * 1e6:.1f} us = {t_upd_loop / seg * 1e6:.2f} us/segment |"
          f" {t_upd_loop / max(t_upd, 1e-12):.1f}x |")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
