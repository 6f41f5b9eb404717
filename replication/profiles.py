"""Run profiles: how much of the replication to compute (``quick`` for CI, ``paper`` in full)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from replication.config import ConfigError, DropConfig, EvalConfig

__all__ = ["Profile", "PROFILES", "get_profile"]


@dataclass(frozen=True)
class Profile:
    """The budget of one reproduction."""

    name: str
    """Profile name."""
    variant: str
    """Scenario variant every notebook uses."""
    seeds: tuple[int, ...]
    """Training seeds (one run per algorithm and seed)."""
    train_steps: int
    """Real environment steps per training run."""
    checkpoint_every: int
    """Steps between training checkpoints."""
    eval_episodes: tuple[int, ...]
    """Warm-up states (evaluation episodes) for the baseline and the trained policies."""
    capacity_inflows: tuple[float, ...]
    """Inflows of the capacity diagram (notebook 01), veh/h; not the evaluation's demand sweep
    (``EvalConfig.sweep_inflows``, notebook 04)."""
    capacity_seeds: tuple[int, ...]
    """SUMO seeds of the capacity diagram."""
    capacity_duration: float
    """Simulated seconds per capacity-diagram point."""
    agent: tuple[tuple[str, object], ...] = ()
    """AgentConfig field overrides of this profile, as (name, value) pairs."""
    algos: tuple[str, ...] = ("dqn", "dyna")
    """Algorithms trained."""
    env: tuple[tuple[str, object], ...] = ()
    """Environment field overrides (any EnvConfig, ScenarioConfig or RewardConfig field),
    as (name, value) pairs: a study of another demand, bottleneck or reward."""
    custom: bool = False
    """Whether overrides were given on top of the named profile (see :attr:`key`)."""
    eval_states: int = 8
    """Held-out warm-up states (SUMO seeds 1000 + i) on which every controller is evaluated
    over the window (notebook 04); ``eval_episodes`` serve the baseline and the validation."""
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    """How the controllers are evaluated (window, references, demand sweep)."""
    capacity_drop: DropConfig = field(default_factory=DropConfig)
    """How each road's capacity drop is measured (notebook 01; issue 35)."""

    @property
    def key(self) -> str:
        """Folder name of the profile's results: its name, plus a hash of any overrides."""
        if not self.custom:
            return self.name
        import hashlib
        import json

        spec: dict[str, object] = {"env": self.env, "agent": self.agent}
        named = PROFILES[self.name]
        changed = {f.name: getattr(self.evaluation, f.name) for f in fields(EvalConfig)
                   if getattr(self.evaluation, f.name) != getattr(named.evaluation, f.name)}
        if self.eval_states != named.eval_states:
            changed["eval_states"] = self.eval_states
        if changed:  # only then: the keys of studies without evaluation overrides stay
            spec["evaluation"] = sorted(changed.items())
        blob = json.dumps(spec, sort_keys=True, default=str)
        return f"{self.name}-{hashlib.sha256(blob.encode()).hexdigest()[:8]}"


_EVAL_NAMES = frozenset(f.name for f in fields(EvalConfig))
"""Fields of :class:`EvalConfig`: overrides by these names change the evaluation."""

PROFILES: dict[str, Profile] = {
    "quick": Profile(name="quick", variant="calibrated", seeds=(0,), train_steps=3_000,
                     checkpoint_every=1_000, eval_episodes=(0, 1),
                     capacity_inflows=(1800.0, 3000.0, 3600.0, 4500.0), capacity_seeds=(0,),
                     capacity_duration=900.0,
                     # a short budget: explore for half of it and learn from step 500
                     agent=(("eps_decay_steps", 1_500), ("learning_starts", 500),
                            ("target_update", 250)),
                     eval_states=2,
                     evaluation=EvalConfig(sweep_inflows=(3000.0,), sweep_states=2),
                     capacity_drop=DropConfig(variants=("calibrated", "capacity_drop"),
                                              demands=(2800.0, 3400.0), seeds=(0,))),
    "short": Profile(name="short", variant="calibrated", seeds=(0, 1, 2), train_steps=50_000,
                     checkpoint_every=5_000, eval_episodes=(0, 1, 2, 3, 4, 5, 6, 7),
                     capacity_inflows=(1800.0, 2400.0, 2800.0, 3000.0, 3200.0, 3600.0, 4000.0,
                                    4800.0),
                     capacity_seeds=(0, 1, 2), capacity_duration=1200.0, eval_states=16,
                     evaluation=EvalConfig(sweep_states=8)),
    "paper": Profile(name="paper", variant="calibrated", seeds=(0, 1, 2), train_steps=200_000,
                     checkpoint_every=10_000, eval_episodes=(0, 1, 2, 3, 4, 5, 6, 7),
                     capacity_inflows=(1200.0, 1800.0, 2400.0, 3000.0, 3300.0, 3600.0, 3900.0,
                                    4200.0, 4800.0, 5400.0),
                     capacity_seeds=(0, 1, 2), capacity_duration=1800.0, eval_states=64,
                     evaluation=EvalConfig(sweep_states=16)),  # issue 10: 64 paired states
}
"""``quick``: small enough for CI, still real SUMO and real training; ``short``: the paper's
seeds and hyperparameters with a quarter of its budget (50k steps, about an hour on one core);
``paper``: Sec. 4.4's budget (200k steps x 3 seeds x both algorithms)."""


def get_profile(name: str | Profile, env_overrides: dict[str, object] | None = None,
                agent_overrides: dict[str, object] | None = None) -> Profile:
    """The profile called ``name``, optionally with environment and agent field overrides.

    Args:
        name: ``quick``, ``short`` or ``paper``; a :class:`Profile` is returned as it is
            (with no overrides), so every function can take either.
        env_overrides: EnvConfig / ScenarioConfig / RewardConfig fields, e.g.
            ``{"inflow": 3300, "bottleneck_lanes": 1}``.
        agent_overrides: AgentConfig fields, e.g. ``{"planning_steps": 10}``.

    Raises:
        ConfigError: unknown profile name, or an override that is no valid field or value
            (checked here, before anything runs).
    """
    import dataclasses

    from replication.params import agent_config, normalise_overrides, split_evaluation

    if isinstance(name, Profile):
        if env_overrides or agent_overrides:
            raise ConfigError("overrides go with a profile's name, not with a Profile object "
                              f"(got {name.key!r} and overrides)")
        return name
    if not isinstance(name, str) or name not in PROFILES:
        raise ConfigError(f"profile must be one of {', '.join(map(repr, PROFILES))}; got {name!r}")
    base = PROFILES[name]
    # typed and normalised (3300 -> 3300.0), so that the study's key does not depend on
    # how its numbers are written
    # the evaluation's fields travel with --set too (window, references, eval_states, ...)
    env_overrides, eval_over = split_evaluation(env_overrides)
    env_overrides = normalise_overrides(env_overrides, "env")
    agent_overrides = normalise_overrides(agent_overrides, "agent")
    if not env_overrides and not agent_overrides and not eval_over:
        _check_evaluation(base)
        return base
    env = tuple(sorted({**dict(base.env), **env_overrides}.items()))
    agent = tuple(sorted({**dict(base.agent), **agent_overrides}.items()))
    agent_config(dict(agent))  # validate the ranges now, before anything runs
    states = eval_over.pop("eval_states", base.eval_states)
    evaluation = dataclasses.replace(base.evaluation, **eval_over)
    p = dataclasses.replace(base, env=env, agent=agent, custom=True, eval_states=states,
                            evaluation=evaluation)
    _check_evaluation(p)
    return p


def _check_evaluation(p: Profile) -> None:
    """The profile's environment (its ranges) and the evaluation settings against it, before
    anything runs."""
    from replication.params import env_config

    env = env_config(p.variant, dict(p.env))
    p.evaluation.check_env(env, p.eval_states)
    if p.eval_states > 10_000 or p.evaluation.sweep_states > 10_000:
        raise ConfigError(f"eval_states (the number of held-out evaluation states) must be "
                          f">= 2 and <= 10000 (the warm-up states' range), got "
                          f"{p.eval_states}")
    from replication.params import agent_config, check_replay_memory

    check_replay_memory(agent_config(dict(p.agent)).buffer_size, 2 + 2 * env.scenario.n_cells,
                        p.train_steps)
