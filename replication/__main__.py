"""Command line: ``python -m replication {scenario,baseline,train,reproduce,study,evaluate} ...``.

Every subcommand has its own --help (python -m replication reproduce --help)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from replication.config import ALGOS, ConfigError

__all__ = ["main", "run_script", "run_guarded", "script_parser", "at_least"]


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

    from replication.config import TrainConfig, check_seed_count
    from replication.params import agent_config
    from replication.training.train import run_training

    check_seed_count("--batch-seeds", args.batch_seeds)  # before any list of seeds is built
    if args.seeds is not None:
        check_seed_count("the number of --seeds", len(args.seeds))
    env = _env(args)
    agent = agent_config(_parse_sets(args.agent, "--agent"))
    seeds = args.seeds or [args.seed + i for i in range(args.batch_seeds)]
    cfgs = [TrainConfig(algo=args.algo, seed=s, total_steps=args.steps, env=env, agent=agent)
            for s in seeds]
    if args.checkpoint_every:
        cfgs = [dataclasses.replace(c, checkpoint_every=args.checkpoint_every) for c in cfgs]
    from replication.params import check_replay_memory

    if args.batch_seeds == 1 or args.algo == "sb3_dqn":
        check_replay_memory(agent.buffer_size, 2 + 2 * env.scenario.n_cells,
                            cfgs[0].total_steps)
        for cfg in cfgs:  # one run after another, as always
            print(run_training(cfg, progress=not args.no_progress))
        return 0
    from replication.training.batched import BatchedRunError, check_memory, run_batched

    batches = [cfgs[i:i + args.batch_seeds] for i in range(0, len(cfgs), args.batch_seeds)]
    try:
        check_memory(cfgs[0], len(batches[0]))  # every batch, before any simulation starts
        check_replay_memory(agent.buffer_size, 2 + 2 * env.scenario.n_cells,
                            cfgs[0].total_steps)  # and each seed's memory on its own
        for batch in batches:
            for run_dir in run_batched(batch, progress=not args.no_progress):
                print(run_dir)
    except (ValueError, BatchedRunError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    return 0


def _check_ray(args: argparse.Namespace) -> None:
    """``--ray-address`` only with ``--backend ray``; an address that does not answer within
    :data:`replication.training.parallel.RAY_CONNECT_TIMEOUT_S` is named before any notebook
    runs (Ray itself would wait without a message)."""
    address = getattr(args, "ray_address", None)
    if address is None:
        return
    if getattr(args, "backend", "process") != "ray":
        raise ConfigError(f"--ray-address {address} is only used with --backend ray (got "
                          f"--backend {args.backend}); add --backend ray or drop the address")
    probe_ray_address(address)


def probe_ray_address(address: str, timeout_s: float | None = None) -> None:
    """See :func:`replication.training.parallel.probe_ray_address` (where ``run_many`` calls
    it too, so a Python caller cannot hang either)."""
    from replication.training.parallel import RAY_CONNECT_TIMEOUT_S
    from replication.training.parallel import probe_ray_address as probe

    probe(address, RAY_CONNECT_TIMEOUT_S if timeout_s is None else timeout_s)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from replication.pipeline.reproduce import NotebookFailed, reproduce

    _check_ray(args)
    from replication.io import read_paper_numbers

    read_paper_numbers()  # the report's reference values, verified before any notebook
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
    from replication.config import check_seed_count
    from replication.pipeline import ablations

    check_seed_count("--batch-seeds", args.batch_seeds)
    study = ablations.get_study(args.name, args.seeds, args.steps)
    _check_study_runs(ablations, study, args.only or None)
    only = args.only or None
    if args.dry_run:
        print(ablations.describe_runs(study, only))
        return 0
    from replication.training.policy_eval import PolicyEval

    summary = ablations.run_study(study, workers=args.workers, only=only,
                                  batch_seeds=args.batch_seeds,
                                  policy_eval=(PolicyEval(every=args.policy_eval)
                                               if args.policy_eval else None))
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


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from replication.pipeline.benchmark import controllers_dir, evaluate_controller, write_result
    from replication.profiles import get_profile

    sets = _parse_sets(args.set)
    result = evaluate_controller(args.policy, profile=args.profile, states=args.states,
                                 name=args.name, sets=sets, reuse=args.reuse,
                                 workers=args.workers)
    print(result.table())
    folder = write_result(result, controllers_dir(get_profile(args.profile, sets or None))
                          / result.name)
    print(f"tables: {folder}")
    return 0


def _check_study_runs(ablations: Any, study: Any, only: list[str] | None) -> None:
    """Every finished run of the study against its manifest, and no run locked by another
    process, before anything trains (each a one-line user error)."""
    from replication.training.runfolder import check_finished, run_lock

    for r in ablations.study_runs(study, only):
        if r.cfg is None or not r.run_dir.is_dir():
            continue
        if r.done:
            check_finished(r.run_dir)
            continue
        with run_lock(r.run_dir):  # RunLockedError names the process that holds it
            pass


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``error: ...``, exit status 2) and defaults in --help;
    ``epilog_fn`` computes the epilog only when the help is shown (it may import)."""

    def __init__(self, *args: Any, epilog_fn: Any = None, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        self.epilog_fn = epilog_fn

    def format_help(self) -> str:
        if self.epilog_fn is not None:
            self.epilog = self.epilog_fn()
        return super().format_help()

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter,
                     argparse.RawDescriptionHelpFormatter):
    """Defaults in the help, and the description and epilog as written (line breaks kept)."""


_EXAMPLES = """examples:
  python -m replication reproduce --profile quick            # CI-sized, a few minutes
  python -m replication reproduce                            # the paper profile (as make reproduce)
  python -m replication reproduce --profile paper --only 06  # only REPORT.md, from the tables
  python -m replication reproduce --profile short --set inflow=3300 --agent planning_steps=10
  python -m replication study planning_steps --dry-run
  python -m replication train --algo dyna --seed 0 --steps 20000
  python -m replication evaluate --policy mypkg.ctrl:policy --profile paper   # your controller
  python -m replication evaluate --policy ppo.zip --profile quick --states 2   # an SB3 model

--set takes any field of ScenarioConfig, EnvConfig, RewardConfig or EvalConfig (and eval_states),
--agent any field of AgentConfig: each is documented, with its allowed range, in
replication/config.py (docs/assumptions.md says which choice of the paper each one is)."""


def _reproduce_epilog() -> str:
    from replication.pipeline.reproduce import list_notebooks

    names = ", ".join(nb.stem for nb in list_notebooks())
    return f"notebooks (run in this order; --only NN selects): {names}\n\n{_EXAMPLES}"


def _study_epilog() -> str:
    from replication.pipeline.ablations import STUDIES

    return (f"studies: {', '.join(STUDIES)} (docs/studies.md)\n\n"
            "example: python -m replication study planning_steps --dry-run")


def _at_least(minimum: int) -> Any:
    """argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return value

    return parse


_count = _at_least(1)
"""argparse type: an integer >= 1."""
at_least = _at_least
"""argparse type factory for the scripts under ``scripts/``: ``at_least(1)`` is a count."""
_seed = _at_least(0)
"""argparse type: an integer >= 0."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that are the user's to fix: reported in one line, exit status 2."""
    from replication.io import ArtifactError
    from replication.sim.simslot import SimulationInUseError
    from replication.studies.evaluation import PolicyError
    from replication.training.runfolder import RunFolderError
    from replication.training.train import ConfigMismatchError, TrainingDiverged

    return (ConfigError, ConfigMismatchError, ArtifactError, RunFolderError,
            SimulationInUseError, TrainingDiverged, PolicyError)


_SETS = "override any scenario/env/reward field, e.g. --set inflow=3000 (repeatable)"


def _build_parser() -> argparse.ArgumentParser:
    """The ``python -m replication`` parser: one subcommand per ``_add_<name>``."""
    from replication import __version__

    parser = _Parser(prog="python -m replication", description=__doc__, epilog=_EXAMPLES)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_scenario(sub)
    _add_baseline(sub)
    _add_train(sub)
    _add_reproduce(sub)
    _add_study(sub)
    _add_evaluate(sub)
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
    p = sub.add_parser("reproduce", help="run every notebook with papermill",
                       epilog_fn=_reproduce_epilog)
    p.add_argument("--profile", choices=("quick", "short", "paper"), default="paper",
                   help="budget of the reproduction (the default is make reproduce's)")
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
    p = sub.add_parser("study", help="train (or reuse) a study's runs and write its summary",
                       epilog_fn=_study_epilog)
    p.add_argument("name", help="study name (replication.pipeline.ablations.STUDIES), "
                                "e.g. planning_steps")
    p.add_argument("--workers", type=_count, default=1, help="parallel training processes")
    p.add_argument("--seeds", type=_seed, nargs="+", default=None,
                   help="seeds (default: study's)")
    p.add_argument("--batch-seeds", type=_count, default=1,
                   help="seeds of a variant trained together in one learner, one SUMO "
                        "process each (the same runs as one at a time; docs/benchmarks.md)")
    p.add_argument("--steps", type=_count, default=None,
                   help="real steps per run (default: budget)")
    p.add_argument("--only", action="append", default=[], metavar="VARIANT",
                   help="run only this variant (repeatable)")
    p.add_argument("--policy-eval", type=_at_least(0), default=2_500, metavar="STEPS",
                   help="evaluate the greedy policy on 4 held-out states every STEPS real "
                        "steps of the runs trained now (policy_eval.csv; 0: off; default "
                        "2500)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the runs, their folders, which are finished and the cost")
    p.add_argument("--evaluate", action="store_true",
                   help="then drive every finished policy on the evaluation episodes "
                        "(standing share past 700 m: standing.csv)")
    p.set_defaults(fn=_cmd_study)


def _add_evaluate(sub: Any) -> None:
    p = sub.add_parser("evaluate", help="evaluate your controller against Krauss and the "
                                        "references on the profile's held-out states",
                       epilog="contracts (observation, actions, protocol): docs/benchmark.md")
    p.add_argument("--policy", required=True,
                   help="package.module:name (a callable obs -> action, or an SB3 model), a "
                        "Stable-Baselines3 .zip, a policy.pt or one of our run folders")
    p.add_argument("--profile", choices=("quick", "short", "paper"), default="paper",
                   help="whose held-out states and references")
    p.add_argument("--states", type=_count, default=None,
                   help="held-out states 0..N-1, N >= 2 (default: the profile's eval_states)")
    p.add_argument("--name", default=None, help="the controller's name (default: from --policy)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SETS)
    p.add_argument("--reuse", action="store_true",
                   help="reuse the windows recorded under this name (default: simulated again)")
    p.add_argument("--workers", type=_count, default=None,
                   help="processes for the references' missing windows (default: every core)")
    p.set_defaults(fn=_cmd_evaluate)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m replication``."""
    import shlex

    from replication.pipeline.reproduce import resolve_data_paths

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    args = parser.parse_args(argv)
    resolve_data_paths()  # a relative REPLICATION_DATA means the same folder everywhere

    def run() -> int:
        _check_data_folders()
        return int(args.fn(args))

    return run_guarded(run, f"python -m replication {shlex.join(argv)}")


def script_parser(**kwargs: Any) -> argparse.ArgumentParser:
    """The argument parser of a script under ``scripts/``: one-line errors (``error: ...``,
    exit status 2) and the defaults in ``--help``, as ``python -m replication``."""
    return _Parser(**kwargs)


def run_script(fn: Any, argv: list[str] | None = None) -> int:
    """Run a script's ``fn(argv)`` (under ``scripts/``) as ``python -m replication`` runs a
    subcommand (:func:`run_guarded`): the user's errors are one line and exit status 2, the
    machine's one line and status 1, Ctrl-C the resume line and 130; returns the status."""
    import shlex

    argv = list(sys.argv[1:] if argv is None else argv)
    name = f"python {sys.argv[0]}" if sys.argv and sys.argv[0] else "the script"
    from replication.pipeline.reproduce import resolve_data_paths

    resolve_data_paths()

    def run() -> int:
        _check_data_folders()
        status = fn(argv)
        return 0 if status is None else int(status)

    return run_guarded(run, shlex.join([name, *argv]))


def run_guarded(run: Any, command: str) -> int:
    """``run()``'s exit status, with every expected error in one line on stderr: the user's
    (:func:`_user_errors`) and the policies' status 2; SUMO's, a lack of memory and the
    machine's (full disk, read-only folder) 1; Ctrl-C 130 with the line that resumes
    ``command``. Anything else is a bug and keeps its traceback."""
    from replication.sim.sumo_sim import SumoError

    user = _user_errors()
    try:
        return int(run())
    except user as exc:
        return _one_line(exc, 2)
    except SumoError as exc:  # SUMO's own message, in one line
        return _one_line(exc, 1)
    except MemoryError as exc:
        return _one_line(f"not enough memory ({exc or 'MemoryError'}); a smaller replay "
                         f"memory (--agent buffer_size=...) or fewer workers fit", 1)
    except OSError as exc:  # the machine's: full disk, read-only or missing folder
        from replication.io import describe_os_error

        msg = describe_os_error(exc)
        if msg is None:
            raise
        return _one_line(msg, 1)
    except RuntimeError as exc:  # run_many: some runs failed, for reasons of the user's
        if isinstance(exc.__cause__, user) and "runs failed" in str(exc):
            return _one_line(exc, 2)
        from replication.io import describe_os_error

        msg = describe_os_error(exc)  # torch's "enforce fail" on a full disk
        if msg is None:
            raise
        return _one_line(msg, 1)
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished work is kept, resume with: {command}", file=sys.stderr)
        return 130


def _one_line(exc: BaseException | str, status: int) -> int:
    print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
    return status


def _check_data_folders() -> None:
    """``REPLICATION_DATA`` / ``REPLICATION_FIGURES`` must be folders (or not exist yet) and the
    boolean variables booleans (:func:`replication.config.check_env_flags`); the temporary
    files an interrupted write left in the data folder's caches are removed."""
    import os
    from pathlib import Path

    from replication.config import check_env_flags
    from replication.io import StorageError, remove_stale_temporaries

    check_env_flags()
    for var in ("REPLICATION_DATA", "REPLICATION_FIGURES"):
        value = os.environ.get(var)
        if value and Path(value).exists() and not Path(value).is_dir():
            raise StorageError(f"{var}={value} is a file, not a folder; point {var} at a "
                               f"folder (it is created if missing) or unset it")
    import shutil
    import time

    from replication.sim.scenario import data_dir

    root = data_dir()
    if root.is_dir():  # run folders are cleaned under their lock (runfolder.run_lock)
        for sub in root.iterdir():
            if sub.is_dir() and sub.name != "runs":
                remove_stale_temporaries(sub, min_age_s=600.0, recursive=True)
        scenarios = root / "scenarios"  # build_scenario's half-built or set-aside folders
        for tmp in scenarios.glob(".*") if scenarios.is_dir() else []:
            try:
                if tmp.is_dir() and time.time() - tmp.stat().st_mtime > 600.0:
                    shutil.rmtree(tmp, ignore_errors=True)
            except OSError:
                continue


if __name__ == "__main__":
    sys.exit(main())
