"""The studies' registry: what a study is (:class:`Study`, its :class:`Variant` s) and the
studies of this repository by name (:data:`STUDIES`, :func:`get_study`).

Below both the studies' runner (:mod:`replication.pipeline.ablations`: configs, training,
tables) and their verdicts (:mod:`replication.pipeline.verdicts`), which read it; it imports
only the configs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from replication.config import ALGOS, ConfigError
from replication.studies.plan import PRIMARY

__all__ = ["Variant", "Study", "STUDIES", "TEN_SEEDS", "ROAD_WEIGHT", "get_study"]


def _pairs(value: Mapping[str, Any] | Iterable[tuple[str, Any]] | None
           ) -> tuple[tuple[str, Any], ...]:
    items = dict(value or {})
    for k, v in items.items():
        if isinstance(v, list):
            items[k] = tuple(v)
    return tuple(sorted(items.items()))


def _checked_seeds(owner: str, seeds: Sequence[int]) -> tuple[int, ...]:
    """``seeds`` as a tuple of ints; ConfigError naming ``owner`` unless they are distinct
    integers >= 0 (and some)."""
    out = tuple(int(s) for s in seeds)
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise ConfigError(f"{owner}: seeds must be distinct integers >= 0, got {out!r}")
    return out


@dataclass(frozen=True)
class Variant:
    """One arm of a study: an algorithm and its overrides on top of the study's base."""

    name: str
    """Short label, unique within the study (used in tables, plots and ``--only``)."""
    algo: str = "dyna"
    """``dqn`` or ``dyna``."""
    agent: tuple[tuple[str, Any], ...] = ()
    """AgentConfig field overrides, as a dict or (name, value) pairs."""
    env: tuple[tuple[str, Any], ...] = ()
    """EnvConfig / ScenarioConfig / RewardConfig field overrides (flat names)."""
    note: str = ""
    """What the variant stands for."""
    seeds: tuple[int, ...] | None = None
    """The variant's own training seeds instead of the study's (issue 20: the variants a
    verdict rests on run over ten seeds, the others over the study's three); a run shared
    with another study has the same seeds there (``tests/test_studies.py``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "agent", _pairs(self.agent))
        object.__setattr__(self, "env", _pairs(self.env))
        if self.seeds is not None:
            object.__setattr__(self, "seeds", _checked_seeds(f"variant {self.name!r}",
                                                             self.seeds))
        if self.algo not in ALGOS:
            raise ConfigError(f"variant {self.name!r}: algo must be one of "
                              f"{', '.join(map(repr, ALGOS))}, got {self.algo!r}")
        if not self.name or "/" in self.name:
            raise ConfigError(f"variant name must be non-empty without '/', got {self.name!r}")


@dataclass(frozen=True)
class Study:
    """A named list of training-run variants over seeds, with a budget of real steps."""

    name: str
    """Folder name of its results, ``data/results/studies/<name>/``."""
    question: str
    """What the study asks."""
    variants: tuple[Variant, ...]
    """The arms; every one is trained for every seed."""
    base_profile: str = "short"
    """Profile whose scenario variant, environment and agent overrides the runs start from
    (``short``: the paper's hyperparameters on the calibrated road)."""
    budget: int = 30_000
    """Real environment steps per run."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (a variant may have its own, :attr:`Variant.seeds`)."""
    checkpoint_every: int = 5_000
    """Real steps between checkpoints (an interrupted run resumes from the last one)."""
    early_steps: int = 20_000
    """The "early" phase of the summary: episodes ending within this many real steps
    (Sec. 4.4's horizon for "stops timing out")."""
    x: str = ""
    """AgentConfig field the summary plots on the x axis (e.g. ``planning_steps``); empty:
    the variants side by side."""
    seeds_given: bool = False
    """Whether :attr:`seeds` was asked for (``get_study(..., seeds=...)``, ``study
    --seeds``): then every variant runs over them, its own seeds aside."""
    confirmatory: bool = False
    """Whether the study holds a pre-registered test's fresh seeds (issue 36): its seeds are
    its own, neither given to nor taken from the same runs in other studies, so that the
    exploratory studies keep the seeds already read."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "variants", tuple(self.variants))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        names = [v.name for v in self.variants]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"study {self.name!r}: variant names must be unique, got {dup}")
        if not self.variants:
            raise ConfigError(f"study {self.name!r} has no variants")
        if isinstance(self.budget, bool) or not isinstance(self.budget, int) or self.budget < 1:
            raise ConfigError(f"study {self.name!r}: budget must be an integer >= 1, got "
                              f"{self.budget!r}")
        _checked_seeds(f"study {self.name!r}", self.seeds)

    def variant(self, name: str) -> Variant:
        """The variant called ``name``."""
        for v in self.variants:
            if v.name == name:
                return v
        raise ConfigError(f"study {self.name!r} has no variant {name!r}; variants: "
                          f"{', '.join(v.name for v in self.variants)}")


# --------------------------------------------------------------------------------------
# The registry
# --------------------------------------------------------------------------------------

_N_VALUES = (0, 1, 2, 5, 10, 20)

_SPARSE_REWARDS: tuple[tuple[str, dict[str, Any], str], ...] = (
    ("default", {}, "the default reward (per-cell bonus 5, timeout -(3000 + 1/m), 400 steps)"),
    ("no_cell_bonus", {"bonus_cell": 0.0},
     "no per-cell bonus: driving on is paid only at the end (bonus_end) and by less fuel"),
    ("no_cell_bonus_small_timeout", {"bonus_cell": 0.0, "timeout_base": 300.0},
     "no per-cell bonus and a timeout penalty of -(300 + 1/m) instead of -(3000 + 1/m)"),
    ("no_cell_bonus_short_limit", {"bonus_cell": 0.0, "time_limit": 200},
     "no per-cell bonus and a 200-step time limit (trained Dyna-Q episodes take about "
     "140 steps, 99 % under 260)"),
)

ROAD_WEIGHT = 0.011
"""The road-reward study's weight per vehicle-second on the controlled road: under Krauss on
the paper profile's held-out states the road holds 105 vehicles per step against 1.15 of
episode fuel per step, so the road's term weighs as much as the fuel's (A-21-R1)."""

TEN_SEEDS: dict[tuple[str, str], tuple[int, ...]] = {
    ("planning_model", "kalman"): tuple(range(10)),
    ("reward_density", "dqn no_cell_bonus"): tuple(range(10)),
    ("planning_steps", "N=0"): tuple(range(10)),
    ("planning_model", "untrained"): tuple(range(10)),
    ("planning_model", "persistence"): tuple(range(10)),
    ("replay_control", "replay N=5"): tuple(range(10)),
    ("reward_density", "dyna no_cell_bonus"): tuple(range(10)),
    # issue 36 item 5: the N = 20 arms, where the design decided, from 5 to 7 seeds
    ("planning_model", "kalman N=20"): tuple(range(7)),
    ("planning_model", "persistence N=20"): tuple(range(7)),
    ("replay_control", "replay N=20"): tuple(range(7)),
    # issue 36 item 5: every 3-seed arm of the sparse-reward study to 5 seeds
    ("reward_density", "dqn no_cell_bonus_small_timeout"): tuple(range(5)),
    ("reward_density", "dyna no_cell_bonus_small_timeout"): tuple(range(5)),
    ("reward_density", "dqn no_cell_bonus_short_limit"): tuple(range(5)),
    ("reward_density", "dyna no_cell_bonus_short_limit"): tuple(range(5)),
}
"""Registered variants (study, variant) trained over more seeds than their study's (issue 20:
seeds 0-9 for the variants a verdict of "F4 explained" rests on, 0-6 for the N = 20 ones whose
relapse the report discusses); through
:func:`variant_seeds` the same runs have them in every study (Dyna-Q N = 5 with the Kalman
model is planning_steps' N=5 and reward_density's and fuel_mode's default Dyna-Q). A
variant joins once all its seeds are committed (a fresh clone's notebook 05 trains
nothing)."""

STUDIES: dict[str, Study] = {
    "planning_steps": Study(
        name="planning_steps",
        question="Does Dyna-Q learn faster with more planning updates per real step? "
                 "(issue 13 item 1; Sutton and Barto's Fig. 8.2)",
        variants=tuple(Variant(f"N={n}", "dyna", {"planning_steps": n},
                               note=f"Dyna-Q with {n} model-planned updates per real step")
                       for n in _N_VALUES),
        x="planning_steps"),
    "replay_control": Study(
        name="replay_control",
        question="The fair control for planning: N extra updates per real step on replayed "
                 "real transitions instead of model-planned ones. If it learns as fast as "
                 "Dyna-Q with the same N, the model adds nothing beyond more updates. "
                 "(issue 13 item 2; N = 0 is planning_steps' N=0)",
        variants=tuple(Variant(f"replay N={n}", "dyna",
                               {"planning_steps": n, "planning_model": "replay"},
                               note=f"{n} extra TD updates per real step on replayed real "
                                    f"transitions (no model)")
                       for n in _N_VALUES if n > 0),
        x="planning_steps"),
    "planning_model": Study(
        name="planning_model",
        question="Which model plans: Dyna-Q N = 5 with the Kalman-updated macroscopic model "
                 "(the paper), the untrained one (fixed initial V and R) and persistence "
                 "(traffic unchanged, the platoon moved by its own kinematics); and at "
                 "N = 20, where replayed updates alone relapse, the Kalman model against "
                 "persistence. (issue 13 item 3)",
        variants=tuple(Variant(m, "dyna", {"planning_steps": 5, "planning_model": m},
                               note=note)
                       for m, note in (
                           ("kalman", "the macroscopic model, Kalman-updated (the paper)"),
                           ("untrained", "the macroscopic model at its initial V and R"),
                           ("persistence", "traffic unchanged, the platoon's kinematics")))
        + tuple(Variant(f"{m} N=20", "dyna", {"planning_steps": 20, "planning_model": m},
                        note=f"{note}, N = 20 (kalman N=20 is planning_steps' N=20)")
                for m, note in (("kalman", "the Kalman-updated model"),
                                ("persistence", "persistence")))),
    "reward_density": Study(
        name="reward_density",
        question="Does DQN become slow or unstable when driving on is not paid at every cell, "
                 "and does Dyna-Q's advantage appear? DQN and Dyna-Q N = 5 under the default "
                 "reward and three sparser ones. (issue 13 item 4)",
        variants=tuple(Variant(f"{algo} {name}", algo,
                               {"planning_steps": 5} if algo == "dyna" else {}, env,
                               note=f"{'DQN' if algo == 'dqn' else 'Dyna-Q N = 5'}: {note}")
                       for name, env, note in _SPARSE_REWARDS for algo in ("dqn", "dyna"))),
    "fuel_mode": Study(
        name="fuel_mode",
        question="Does what the fuel term measures change how the policies drive, in "
                 "particular whether they learn to stand in the two-lane section? DQN and "
                 "Dyna-Q N = 5 trained with each fuel_mode (assumption A3). (issue 13 item 6; "
                 "see evaluate_study)",
        variants=tuple(Variant(f"{algo} {mode}", algo,
                               {"planning_steps": 5} if algo == "dyna" else {},
                               {"fuel_mode": mode},
                               note=f"{'DQN' if algo == 'dqn' else 'Dyna-Q N = 5'}, "
                                    f"fuel_mode={mode}")
                       for mode in ("network_mean", "platoon", "vehicles")
                       for algo in ("dqn", "dyna"))),
    "peer_dqn": Study(
        name="peer_dqn",
        question="Is our DQN's speed our code's? Stable-Baselines3's DQN, a widely used "
                 "implementation, with the same hyperparameters and the same warm-up states, "
                 "beside ours. (issue 13, 'Why')",
        variants=(Variant("dqn", "dqn", note="our DQN (replication.agents.dqn)"),
                  Variant("sb3 dqn", "sb3_dqn",
                          note="Stable-Baselines3's DQN (replication.agents.peer; Huber "
                               "loss, A25)")),
        seeds=tuple(range(10))),  # issue 20: ten seeds, so that an exact test can decide
    "road_reward": Study(
        name="road_reward",
        question="Can learning reach the road's limit? DQN and Dyna-Q N = 5 trained with the "
                 "paper's reward plus a reward of the road, -road_weight x dt x the vehicles "
                 "on the controlled road (A-21-R1), at a weight that makes it as large as the "
                 "fuel term under Krauss; evaluated like every controller, against the "
                 "limit's search (issue 21 item 4, row N-limit)",
        variants=(Variant("dqn road", "dqn", {}, {"road_weight": ROAD_WEIGHT},
                          note=f"DQN, road_weight {ROAD_WEIGHT:g}"),
                  Variant("dyna road", "dyna", {"planning_steps": 5},
                          {"road_weight": ROAD_WEIGHT},
                          note=f"Dyna-Q N = 5, road_weight {ROAD_WEIGHT:g}"))),
    "f4_primary": Study(
        name="f4_primary",
        question="The pre-registered primary test (issue 36, replication.studies.plan.PRIMARY): "
                 "does Dyna-Q N = 5 stop timing out earlier than DQN, default reward, on fresh "
                 "seeds trained after the plan was committed?",
        variants=(Variant("dyna default", "dyna", {"planning_steps": 5},
                          note="Dyna-Q N = 5: the default reward (reward_density's dyna default)"),
                  Variant("dqn default", "dqn",
                          note="DQN: the default reward (reward_density's dqn default)")),
        seeds=PRIMARY.seeds, confirmatory=True),
}
"""The studies of issue 13, by name. Budget 30k real steps, seeds 0-2, the ``short``
profile's settings (the paper's hyperparameters on the calibrated road) unless stated."""


def get_study(name: str | Study, seeds: Sequence[int] | None = None,
              steps: int | None = None) -> Study:
    """The study called ``name``, optionally with other seeds or another budget.

    Raises:
        ConfigError: unknown study.
    """
    if isinstance(name, Study):
        study = name
    elif name in STUDIES:
        study = STUDIES[name]
    else:
        raise ConfigError(f"study must be one of {', '.join(map(repr, STUDIES))}; got {name!r}")
    if seeds is not None:
        from replication.config import check_seed_count

        seeds = list(seeds)  # a list given: its length, not a range, is bounded
        check_seed_count("the number of seeds", len(seeds))
        study = dataclasses.replace(study, seeds=tuple(seeds), seeds_given=True)
    if steps is not None:
        study = dataclasses.replace(study, budget=int(steps))
    return study
