"""Benchmark: the fused Adam step with subnormal moments, with and without flushing them.

The paper network's parameters (34-256-256-9); the moments either from a training
checkpoint (``--checkpoint data/runs/<run>/checkpoint.pt``: the Adam state a run really had)
or synthetic, with a share ``--share`` of the entries subnormal (units without gradient:
first moment 1e-39, second 1e-40, gradient 0). Prints the share of subnormal moments and the
microseconds per step, best of ``--rounds`` blocks, IEEE 754 (gradual underflow) against
:func:`replication.agents.dqn.fused_adam_` with
:class:`~replication.agents.dqn.FlushDenormals` (docs/assumptions.md A-23d). One thread.

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_subnormal.py [--share 0.2]
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import torch

from replication.agents.dqn import fused_adam_

SHAPES = [(256, 34), (256,), (256, 256), (256,), (9, 256), (9,)]
ADAM = {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0, "amsgrad": False,
        "maximize": False}
"""The agents' Adam (``make_optimizer``: torch's defaults but the learning rate)."""


def synthetic(share: float, seed: int = 0) -> tuple[list, list, list]:
    """First and second moments and gradients with ``share`` of the entries subnormal."""
    gen = torch.Generator().manual_seed(seed)
    m1, m2, g = [], [], []
    for sh in SHAPES:
        dead = torch.rand(sh, generator=gen) < share
        m1.append(torch.where(dead, 1e-39, torch.randn(sh, generator=gen) * 1e-4))
        m2.append(torch.where(dead, 1e-40, torch.rand(sh, generator=gen) * 1e-8))
        g.append(torch.where(dead, 0.0, torch.randn(sh, generator=gen) * 1e-3))
    return m1, m2, g


def from_checkpoint(path: str) -> tuple[list, list, list]:
    """The Adam moments of a checkpoint; gradients zero where the first moment is subnormal
    (a unit without gradient), small normal values elsewhere."""
    from replication.training.runfolder import load_checkpoint

    state = load_checkpoint(path)["agent"]["optimizer"]["state"]
    m1 = [state[k]["exp_avg"].clone() for k in sorted(state)]
    m2 = [state[k]["exp_avg_sq"].clone() for k in sorted(state)]
    gen = torch.Generator().manual_seed(0)
    g = [torch.where(_subnormal(m), 0.0, torch.randn(m.shape, generator=gen) * 1e-3)
         for m in m1]
    return m1, m2, g


def _subnormal(t: torch.Tensor) -> torch.Tensor:
    return (t != 0) & (t.abs() < torch.finfo(torch.float32).tiny)


def step_us(m1: list, m2: list, g: list, flush: bool, n: int, rounds: int) -> float:
    """Best-of-``rounds`` microseconds of one ``_fused_adam_`` over the six tensors."""
    best = float("inf")
    for _ in range(rounds):
        a, b = [t.clone() for t in m1], [t.clone() for t in m2]
        p = [torch.full(t.shape, 0.05) for t in m1]
        steps = [torch.tensor(1000.0) for _ in m1]
        t0 = time.perf_counter()
        for _ in range(n):
            fused_adam_(p, g, a, b, steps, ADAM, flush=flush)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def main(argv: list[str] | None = None) -> None:
    from replication.__main__ import at_least, script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", help="a training checkpoint.pt (default: synthetic)")
    ap.add_argument("--share", type=float, default=0.2, help="synthetic subnormal share")
    ap.add_argument("--steps", type=at_least(1), default=200, help="Adam steps per block")
    ap.add_argument("--rounds", type=at_least(1), default=5)
    args = ap.parse_args(argv)
    if not 0.0 <= args.share <= 1.0:
        ap.error(f"--share must be in [0, 1], got {args.share}")
    if args.checkpoint and not Path(args.checkpoint).is_file():
        ap.error(f"--checkpoint: {args.checkpoint} is not a file")
    torch.set_num_threads(1)
    m1, m2, g = from_checkpoint(args.checkpoint) if args.checkpoint else synthetic(args.share)
    n = sum(t.numel() for t in m1)
    sub = sum(int(_subnormal(t).sum()) for t in m1 + m2) / (2 * n)
    print(f"# {args.checkpoint or f'synthetic, share {args.share}'}; {n} parameters; "
          f"load {os.getloadavg()[0]:.2f}")
    print("| moments | subnormal share | IEEE 754 (us) | flushed (us) | ratio |")
    print("|---|---|---|---|---|")
    ieee = step_us(m1, m2, g, False, args.steps, args.rounds)
    flushed = step_us(m1, m2, g, True, args.steps, args.rounds)
    print(f"| {'checkpoint' if args.checkpoint else 'synthetic'} | {sub:.3f} | {ieee:.0f} | "
          f"{flushed:.0f} | {ieee / flushed:.1f} |")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
