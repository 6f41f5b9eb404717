"""Command line: ``python -m replication {scenario,baseline,train,reproduce} ...``."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from replication.config import ALGOS, ConfigError

__all__ = ["main"]


def _parse_sets(items: list[str], flag: str = "--set") -> dict[str, Any]:
    """``["inflow=3000", "depart_lane=free"]`` -> typed overrides (see replication.params)."""
    from replication.params import parse_sets

    return parse_sets(items, flag)


def _env(args: argparse.Namespace):
    from replication.params import env_config

    return env_config(args.variant, _parse_sets(args.set))


def _cmd_scenario(args: argparse.Namespace) -> int:
    from replication.sim.scenario import build_scenario

    cfg = _env(args)
    files = build_scenario(cfg.scenario, cfg.time_limit)
    print(files.sumocfg)
    return 0


def _cmd_baseline(args: argparse.Namespace) -> int:
    from replication.studies.baseline import load_baseline

    cfg = _env(args)
    df = load_baseline(cfg, list(range(args.episodes)))
    summary = df.groupby("episode").agg(steps=("step", "max"), reward=("reward", "sum"),
                                        fuel=("fuel", "sum"))
    print(summary.to_string())
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from replication.config import TrainConfig
    from replication.params import agent_config
    from replication.training.train import run_training

    env = _env(args)
    agent = agent_config(_parse_sets(args.agent, "--agent"))
    seeds = args.seeds or [args.seed + i for i in range(args.batch_seeds)]
    cfgs = [TrainConfig(algo=args.algo, seed=s, total_steps=args.steps, env=env, agent=agent)
            for s in seeds]
    if args.checkpoint_every:
        cfgs = [dataclasses.replace(c, checkpoint_every=args.checkpoint_every) for c in cfgs]
    if args.batch_seeds == 1 or args.algo == "sb3_dqn":
        for cfg in cfgs:  # one run after another, as always
            print(run_training(cfg, progress=not args.no_progress))
        return 0
    from replication.training.batched import BatchedRunError, check_memory, run_batched

    batches = [cfgs[i:i + args.batch_seeds] for i in range(0, len(cfgs), args.batch_seeds)]
    try:
        check_memory(cfgs[0], len(batches[0]))  # every batch, before any simulation starts
        for batch in batches:
            for run_dir in run_batched(batch, progress=not args.no_progress):
                print(run_dir)
    except (ValueError, BatchedRunError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from replication.pipeline.reproduce import NotebookFailed, reproduce

    try:
        reproduce(args.profile, only=args.only or None, n_workers=args.workers,
                  backend=args.backend, ray_address=args.ray_address,
                  env_overrides=_parse_sets(args.set),
                  agent_overrides=_parse_sets(args.agent, "--agent"))
    except NotebookFailed as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from replication.pipeline import ablations

    study = ablations.get_study(args.name, args.seeds, args.steps)
    only = args.only or None
    if args.dry_run:
        print(ablations.describe_runs(study, only))
        return 0
    summary = ablations.run_study(study, workers=args.workers, only=only)
    print(f"summary: {ablations.study_dir(study)}")
    if summary is not None and len(summary):
        cols = ["variant", "seeds_done", "seeds_skipped", "last_timeout_step_mean",
                "timeout_free_step_mean", "early_reward_mean", "final_reward_mean"]
        print(summary[cols].to_string(index=False))
    if args.evaluate:
        standing = ablations.evaluate_study(study, only)
        if len(standing):
            print(standing[["variant", "seeds", "standing_share_mean", "arrived_mean",
                            "steps_mean"]].to_string(index=False))
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``error: ...``, exit status 2) and defaults in --help."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def _count(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that are the user's to fix: reported in one line, exit status 2."""
    from replication.sim.simslot import SimulationInUseError
    from replication.training.runfolder import RunFolderError
    from replication.training.train import ConfigMismatchError, TrainingDiverged

    return (ConfigError, ConfigMismatchError, RunFolderError, SimulationInUseError,
            TrainingDiverged)


_SETS = "override any scenario/env/reward field, e.g. --set inflow=3000 (repeatable)"


def _build_parser() -> argparse.ArgumentParser:
    """The ``python -m replication`` parser: one subcommand per ``_add_<name>``."""
    parser = _Parser(prog="python -m replication", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_scenario(sub)
    _add_baseline(sub)
    _add_train(sub)
    _add_reproduce(sub)
    _add_study(sub)
    return parser


def _add_scenario(sub: Any) -> None:
    p = sub.add_parser("scenario", help="build the SUMO scenario and print its .sumocfg path")
    p.add_argument("--variant", default="calibrated", help="scenario variant (paper, calibrated)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SETS)
    p.set_defaults(fn=_cmd_scenario)


def _add_baseline(sub: Any) -> None:
    p = sub.add_parser("baseline", help="record the Krauss-driven platoon")
    p.add_argument("--variant", default="calibrated", help="scenario variant (paper, calibrated)")
    p.add_argument("--episodes", type=_count, default=2, help="episodes (warm-up states 0..N-1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SETS)
    p.set_defaults(fn=_cmd_baseline)


def _add_train(sub: Any) -> None:
    p = sub.add_parser("train", help="train agents (resumes an interrupted run); seeds "
                                     "trained together with --batch-seeds")
    p.add_argument("--algo", choices=ALGOS, default="dyna",
                   help="algorithm (sb3_dqn: Stable-Baselines3's DQN, the peer)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed (the first one with "
                                                       "--batch-seeds)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="several seeds (instead of --seed), in batches of --batch-seeds")
    p.add_argument("--batch-seeds", type=_count, default=1,
                   help="seeds trained together in one learner, one SUMO process each "
                        "(same results as one at a time, faster per seed; "
                        "docs/benchmarks.md); without --seeds: seeds SEED..SEED+K-1")
    p.add_argument("--steps", type=_count, default=200_000, help="real environment steps")
    p.add_argument("--checkpoint-every", type=int, default=0,
                   help="steps between checkpoints (0: TrainConfig's default, 10000)")
    p.add_argument("--variant", default="calibrated", help="scenario variant (paper, calibrated)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SETS)
    p.add_argument("--agent", action="append", default=[], metavar="KEY=VALUE",
                   help="AgentConfig field, e.g. --agent planning_steps=10 (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_train)


def _add_reproduce(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="run every notebook with papermill")
    p.add_argument("--profile", choices=("quick", "short", "paper"), default="quick",
                   help="budget of the reproduction")
    p.add_argument("--only", action="append", default=[], metavar="NN",
                   help="run only notebooks starting with this prefix (repeatable)")
    p.add_argument("--workers", type=_count, default=1, help="parallel training processes")
    p.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="where training runs")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="environment field for every notebook, e.g. --set inflow=3300")
    p.add_argument("--agent", action="append", default=[], metavar="KEY=VALUE",
                   help="agent field for training, e.g. --agent planning_steps=10")
    p.set_defaults(fn=_cmd_reproduce)


def _add_study(sub: Any) -> None:
    p = sub.add_parser("study", help="train (or reuse) a study's runs and write its summary")
    p.add_argument("name", help="study name (replication.pipeline.ablations.STUDIES), "
                                "e.g. planning_steps")
    p.add_argument("--workers", type=int, default=1, help="parallel training processes")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds (default: study's)")
    p.add_argument("--steps", type=int, default=None, help="real steps per run (default: budget)")
    p.add_argument("--only", action="append", default=[], metavar="VARIANT",
                   help="run only this variant (repeatable)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the runs, their folders, which are finished and the cost")
    p.add_argument("--evaluate", action="store_true",
                   help="then drive every finished policy on the evaluation episodes "
                        "(standing share past 700 m: standing.csv)")
    p.set_defaults(fn=_cmd_study)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m replication``."""
    import shlex

    from replication.pipeline.reproduce import resolve_data_paths
    from replication.sim.sumo_sim import SumoError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    args = parser.parse_args(argv)
    resolve_data_paths()  # a relative REPLICATION_DATA means the same folder everywhere
    try:
        return int(args.fn(args))
    except _user_errors() as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except SumoError as exc:  # SUMO's own message, in one line
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished work is kept, resume with: python -m replication "
              f"{shlex.join(argv)}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
