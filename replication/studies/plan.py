"""The pre-registered analysis plan of the training studies (issue 36), as data.

Written and committed before the fresh runs of the primary test were trained (the commit
order on branch ``issue36`` is the evidence): :data:`PRIMARY` fixes the paper's hypothesis,
its measure, its test, its level, its seeds and its equivalence margins; :data:`FAMILIES`
fixes each study's secondary questions, one Holm family each, without duplicate hypotheses;
:data:`IMPLEMENTATION_CHECKS` is reported apart from the paper's questions. The verdicts
(:mod:`replication.pipeline.verdicts`) build their families from here and a test checks that
they are these (``tests/test_stats.py``). docs/studies.md, "The analysis plan", states the
same in words.

Arms are ``(study, variant)`` names of :mod:`replication.pipeline.registry`; this module
imports nothing of the project but the config error.
"""

from __future__ import annotations

from dataclasses import dataclass

from replication.config import ConfigError

__all__ = ["CENSOR_TAIL", "PRACTICAL_MIN", "Hypothesis", "TrendHypothesis", "Family",
           "Primary", "PRIMARY", "FAMILIES", "IMPLEMENTATION_CHECKS", "DESCRIPTIVE_METRICS",
           "MOSTLY_CENSORED", "all_families"]

Arm = tuple[str, str]

CENSOR_TAIL = 0.1
"""The censoring rule of the time-to-event measure "real steps until the last timeout": a run
whose last timed-out training episode ends in the last ``CENSOR_TAIL`` of its budget (after
step 27 000 of 30 000) has not been seen to stop timing out: it is censored at the budget
(time = budget, no event). Every other run has its event at ``last_timeout_step`` (0 if no
episode timed out), followed by at least a tenth of the budget (about 20 episodes) without a
timeout."""

MOSTLY_CENSORED = 0.5
"""Above this share of censored runs a variant is reported as "did not stop timing out within
the budget", not by a mean."""

PRACTICAL_MIN = {"last_timeout_step": 0.0, "timeouts": 0.0, "timeout_auc": 0.0,
                 "standing_share": 0.01}
"""The practical threshold per measure: a Holm-significant difference smaller than this is
"distinguishable, below the practical threshold" (standing: one percentage point of the
steps, as before; the learning measures: none)."""

DESCRIPTIVE_METRICS = ("timeouts", "timeout_auc")
"""Run measures tested in the same families as the primary measure but reported as
descriptive (each (family, measure) its own Holm correction; no claim rests on them)."""


@dataclass(frozen=True)
class Hypothesis:
    """A pairwise secondary question: arm ``a`` against arm ``b`` (two-sided)."""

    label: str
    """The comparison's label in the tables and the report."""
    claim: str
    """What a verdict would say is faster or slower."""
    a: Arm
    """``(study, variant)`` of arm a."""
    b: Arm
    """``(study, variant)`` of arm b."""
    where: str = ""
    """``N = 5`` and the like (empty: none)."""

    def __post_init__(self) -> None:
        if self.a == self.b:
            raise ConfigError(f"hypothesis {self.label!r}: a and b must differ, got {self.a}")


@dataclass(frozen=True)
class TrendHypothesis:
    """A rank trend of the measure over a study's x field (two-sided)."""

    label: str
    """The comparison's label."""
    claim: str
    """What a positive (slower) or negative (faster) trend is about."""
    study: str
    """The study whose runs the trend is over."""
    x: str = "planning_steps"
    """The AgentConfig field the runs are ranked by."""


@dataclass(frozen=True)
class Family:
    """One Holm family: a study's secondary questions (or the implementation checks)."""

    name: str
    """Short name (the ``family_name`` column of ``verdicts.csv``)."""
    home: str
    """The study whose ``verdicts.csv`` holds the family's rows."""
    question: str
    """What the family asks."""
    members: tuple[Hypothesis | TrendHypothesis, ...]
    """The hypotheses, corrected together (Holm at :attr:`Primary.alpha`)."""

    def __post_init__(self) -> None:
        labels = [m.label for m in self.members]
        if len(set(labels)) != len(labels) or not labels:
            raise ConfigError(f"family {self.name!r}: members must be some, with distinct "
                              f"labels, got {labels}")


@dataclass(frozen=True)
class Primary:
    """The primary, confirmatory hypothesis (the paper's F4), fixed in advance."""

    label: str
    """Its label."""
    hypothesis: str
    """In words."""
    a: Arm
    """Dyna-Q N = 5 (the paper's agent)."""
    b: Arm
    """DQN."""
    seeds: tuple[int, ...]
    """The fresh seeds of both arms, trained after this plan was committed, one pair at a
    time in this order; if training stops before every pair is finished, the test runs on
    the complete pairs from the first seed on (:meth:`complete_pairs`), reported as a
    departure."""
    exploratory_seeds: tuple[int, ...]
    """The committed seeds already read (reported as exploratory, not confirmatory)."""
    metric: str = "last_timeout_step"
    """The run measure: real steps until the last timed-out training episode, censored by
    :data:`CENSOR_TAIL` (time-to-event)."""
    statistic: str = ("difference of restricted mean times to the last timeout (RMST at the "
                      "budget: the mean of the censored times)")
    """The test statistic."""
    test: str = "one-sided exact permutation test of the difference of restricted means"
    """The test (every split of the pooled runs enumerated)."""
    alternative: str = "less"
    """One-sided: arm a's restricted mean is lower (stops timing out earlier)."""
    alpha: float = 0.05
    """The level (a single test: no correction)."""
    power: float = 0.8
    """The power at which the detectable shift is stated."""
    margins: tuple[float, ...] = (80_000.0, 1_000.0)
    """Equivalence margins of the TOST, in real steps: the paper's gap (Dyna-Q stable within
    20k, DQN not within 100k) and a tight 1k."""
    equivalence_test: str = ("two one-sided exact permutation tests (TOST) of the shifted "
                             "difference of restricted means")
    """The equivalence test, each one-sided test at :attr:`alpha`."""
    supporting: tuple[str, ...] = (
        "log-rank test (statsmodels), one-sided by the sign of the observed minus expected",
        "Kaplan-Meier curves per arm with 95 % bands and the median with its interval",
        "IQM and probability of improvement (rliable) with stratified bootstrap intervals")
    """Reported beside the primary test; no verdict rests on them."""

    def __post_init__(self) -> None:
        if not 0.0 < self.alpha < 0.5:
            raise ConfigError(f"primary alpha must be in (0, 0.5), got {self.alpha!r}")
        if not 0.0 < self.power < 1.0:
            raise ConfigError(f"primary power must be in (0, 1), got {self.power!r}")
        if self.alternative not in ("less", "greater"):
            raise ConfigError(f"primary alternative must be 'less' or 'greater', got "
                              f"{self.alternative!r}")
        if set(self.seeds) & set(self.exploratory_seeds):
            raise ConfigError("primary seeds must be fresh: none of the exploratory seeds, "
                              f"got {sorted(set(self.seeds) & set(self.exploratory_seeds))}")
        if any(m <= 0 for m in self.margins):
            raise ConfigError(f"primary margins must be > 0, got {self.margins!r}")

    def complete_pairs(self, done_a: set[int], done_b: set[int]) -> tuple[int, ...]:
        """The seeds the test uses: the longest prefix of :attr:`seeds` finished in both
        arms (all of them when training completed)."""
        out = []
        for s in self.seeds:
            if s not in done_a or s not in done_b:
                break
            out.append(s)
        return tuple(out)


PRIMARY = Primary(
    label="Dyna-Q N = 5 against DQN, default reward (primary, fresh seeds)",
    hypothesis="Dyna-Q with N = 5 model-planned updates per real step stops timing out "
               "earlier than DQN (the paper's F4), under the default reward, in 30k real "
               "steps",
    a=("reward_density", "dyna default"), b=("reward_density", "dqn default"),
    seeds=tuple(range(10, 20)), exploratory_seeds=tuple(range(10)))
"""The primary hypothesis. n = 10 against 10 (the compute budget of the session that
pre-registered it; the power simulation on the exploratory spreads: 80 % power for a shift of
about 1.1k real steps at one-sided 0.05, docs/studies.md; the first commit's 0.80k came from
a simulation without the sampling error of the means, corrected before any fresh run was
read)."""

_N = (1, 2, 5, 10, 20)
_PS, _RC, _PM, _RD = "planning_steps", "replay_control", "planning_model", "reward_density"

_SPARSE = (("no_cell_bonus", "without the per-cell bonus"),
           ("no_cell_bonus_small_timeout", "without the bonus, timeout -300"),
           ("no_cell_bonus_short_limit", "without the bonus, 200-step limit"))

FAMILIES: tuple[Family, ...] = (
    Family("planning", _PS, "Does Dyna-Q stop timing out earlier with more planning updates "
           "than with none (N = 0 trains exactly as our DQN)? N = 5 against N = 0 on seeds "
           "0-9 is the primary hypothesis's exploratory set (once here, not again under "
           "reward_density)",
           tuple(Hypothesis(f"Dyna-Q N = {n} against N = 0 (planning against none)",
                            "planning", (_PS, f"N={n}"), (_PS, "N=0"), f"N = {n}")
                 for n in _N)
           + (TrendHypothesis("rank correlation with N over the planning_steps runs",
                              "more planning steps", _PS),)),
    Family("model against replay", _RC, "Does planning with the model beat as many extra "
           "updates on replayed real transitions, at each N; and how does the number of "
           "replayed updates act?",
           tuple(Hypothesis(f"Dyna-Q N = {n} with the model against {n} extra updates on "
                            f"replayed real transitions", "the model beyond more updates",
                            (_PS, f"N={n}"), (_RC, f"replay N={n}"), f"N = {n}")
                 for n in _N)
           + (TrendHypothesis("rank correlation with N over the replay_control runs",
                              "more replayed updates", _RC),)),
    Family("which model", _PM, "Which model plans: the Kalman-updated one against the "
           "untrained one and persistence, and persistence against replay at N = 20",
           (Hypothesis("Kalman-updated model against the untrained one",
                       "the Kalman-updated model", (_PM, "kalman"), (_PM, "untrained")),
            Hypothesis("Kalman-updated model against persistence, N = 5", "a model at all",
                       (_PM, "kalman"), (_PM, "persistence"), "N = 5"),
            Hypothesis("Kalman-updated model against persistence, N = 20", "a model at all",
                       (_PM, "kalman N=20"), (_PM, "persistence N=20"), "N = 20"),
            Hypothesis("Dyna-Q N = 20 planning with persistence against 20 extra updates on "
                       "replayed real transitions", "persistence beyond more updates",
                       (_PM, "persistence N=20"), (_RC, "replay N=20"), "N = 20"))),
    Family("sparse rewards", _RD, "Under sparser rewards, does Dyna-Q's advantage appear, and "
           "does DQN slow down against the default reward?",
           tuple(Hypothesis(f"Dyna-Q against DQN {label}", f"Dyna-Q {label}",
                            (_RD, f"dyna {v}"), (_RD, f"dqn {v}")) for v, label in _SPARSE)
           + tuple(Hypothesis(f"DQN {v} against DQN default", f"DQN {label}",
                              (_RD, f"dqn {v}"), (_RD, "dqn default"))
                   for v, label in _SPARSE)),
)
"""The paper's secondary questions, one Holm family per study (at :attr:`Primary.alpha`):
6 + 6 + 4 + 6 = 22 hypotheses, none twice ("Dyna-Q against DQN, default reward" on seeds 0-9
is "N = 5 against N = 0", the same per-seed values, kept once)."""

IMPLEMENTATION_CHECKS = Family(
    "implementation check", "peer_dqn", "Is our DQN's speed our code's? (not a question of "
    "the paper: reported apart)",
    (Hypothesis("our DQN against Stable-Baselines3's DQN with the same hyperparameters and "
                "warm-up states (A25)", "our DQN's code (against Stable-Baselines3's)",
                ("peer_dqn", "dqn"), ("peer_dqn", "sb3 dqn")),))
"""Our DQN against Stable-Baselines3's: a family of one, apart from the paper's."""


def all_families() -> tuple[Family, ...]:
    """:data:`FAMILIES` then :data:`IMPLEMENTATION_CHECKS` (the verdict tables' order)."""
    return (*FAMILIES, IMPLEMENTATION_CHECKS)
