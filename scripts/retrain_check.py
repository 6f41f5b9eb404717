"""Train committed runs again in a scratch folder and compare them with the committed ones.

The check behind any change to the training code that must not move a number (for
example flushing subnormal Adam moments, docs/assumptions.md A-23d): each run folder given
is trained again from its own ``config.json`` by the current code, one after the other (or
its seeds together with ``--batched``), and compared with the committed files by
:func:`replication.training.runfolder.retrained_differs` (``policy.pt`` and
``model_params.npz`` to the bit, ``metrics.csv`` but ``wall_time``; the backfill's check).
Prints one line per run with both wall times; exits 1 if any run differs.

    PYTHONPATH=$PWD .venv/bin/python scripts/retrain_check.py data/runs/dqn-seed0-... \\
        data/runs/dyna-seed0-...
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from replication.config import TrainConfig, from_dict
from replication.training.runfolder import finished_bytes, retrained_differs
from replication.training.train import run_training


def _wall(run: Path) -> float:
    return float(json.loads((run / "done.json").read_text())["wall_time"])


def main(argv: list[str] | None = None) -> int:
    from replication.__main__ import script_parser

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders")
    ap.add_argument("--batched", action="store_true",
                    help="train the runs together (they must differ only in their seed)")
    args = ap.parse_args(argv)
    runs = [r.resolve() for r in args.runs]
    for r in runs:
        if not (r / "done.json").exists():
            ap.error(f"runs: {r} is not a finished run folder (no done.json)")
    cfgs = [from_dict(TrainConfig, json.loads(finished_bytes(r, "config.json"))) for r in runs]
    failed = 0
    with tempfile.TemporaryDirectory(prefix="retrain-") as tmp:
        dirs = [Path(tmp) / r.name for r in runs]
        if args.batched:
            from replication.training.batched import run_batched

            run_batched(cfgs, dirs, progress=False)
        else:
            for c, d in zip(cfgs, dirs, strict=True):
                run_training(c, d, progress=False)
        for r, d in zip(runs, dirs, strict=True):
            bad = retrained_differs(r, d)
            failed += bool(bad)
            print(f"{r.name}: {'SAME' if not bad else 'DIFFERS in ' + ', '.join(bad)}; "
                  f"wall time committed {_wall(r) / 60:.1f} min, now {_wall(d) / 60:.1f} min",
                  flush=True)
    if failed:
        from replication.agents.numerics import retrain_hint

        print(retrain_hint().strip() or "This process should train as the committed runs "
              "were trained: a difference is a change of the code.", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
