"""Measure the map of the road's limit over demand and roads (issue 35 item 3), resumable.

Per point (a road at a demand, or at a demand peak; replication/pipeline/limit_map.py): the
references and the five fixed rules on the first 16 held-out states over the 1200 s window,
then the bound; ``--search`` points are also searched with CMA-ES (their own folder). One JSON
per state is written atomically; a rerun reuses every finished state. Then ``map.csv`` and the
map's manifest (``data/results/limit-map/``), which is all the report reads.

    PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_map.py --workers 2
    PYTHONPATH=$PWD .venv/bin/python scripts/run_limit_map.py --only calibrated-3300 \\
        --search capacity_drop-3000 capacity_drop-3300

``--search`` adds to the points already searched (``config.json`` of the map keeps them);
``--table`` only rebuilds ``map.csv`` from the finished points.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    from replication.__main__ import at_least, script_parser
    from replication.pipeline.limit_map import MapConfig, map_dir, run_map, write_map

    ap = script_parser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=None, metavar="POINT",
                    help="points to measure now (default: every point)")
    ap.add_argument("--search", nargs="+", default=(), metavar="POINT",
                    help="points also searched with CMA-ES (added to the map's)")
    ap.add_argument("--workers", type=at_least(1), default=1)
    ap.add_argument("--table", action="store_true", help="only rebuild map.csv")
    args = ap.parse_args(argv)
    out = map_dir()
    old = out / "config.json"
    searched = tuple(json.loads(old.read_text()).get("searched", ())) if old.is_file() else ()
    config = dataclasses.replace(MapConfig(), searched=tuple(dict.fromkeys(
        (*searched, *args.search))))
    t0 = time.perf_counter()
    if not args.table:
        only = args.only
        if args.search and only is not None:
            only = list(dict.fromkeys((*only, *args.search)))
        run_map(config, out, workers=args.workers, only=only)
    done = [p.name for p in config.points() if (out / p.name / "manifest.json").is_file()]
    if len(done) == len(config.points()):
        table = write_map(config, out)
        print(f"map.csv: {len(table)} rows, {len(done)} points")
    else:
        print(f"map.csv not written: {len(done)} of {len(config.points())} points measured")
    print(f"done in {time.perf_counter() - t0:.0f} s; results in {out}")
    return 0


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
