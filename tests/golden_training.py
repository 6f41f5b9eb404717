"""Seeded short training runs whose results are pinned in ``tests/data/golden_training.json``.

The fixture holds one set of results per numerical family (the processor's kernels, named
by :func:`replication.agents.numerics.fingerprint`; docs/assumptions.md A-30):

- ``committed-runs``: made from the code *before* the faster update path (issue 12) on the
  processor that trained the committed runs (MKL's AVX-512 paths of an Intel processor, by
  its bits; its fingerprint was not recorded then);
- one family per fingerprint added since, each with the numerical environment that made it
  (``python tests/golden_training.py --write`` adds or replaces this process's family, and
  ``--write`` under the variables of ``numerics.AVX2_FAMILY`` the AVX2 one).

``tests/test_agents.py`` recomputes the runs: bit for bit against the family of this
process's fingerprint, or, where the fingerprint has no family, within stated tolerances
of the committed runs' family, with a warning that names the processor.

Runs (real network size 34-256-256-9, batch 64):

- ``fake-*``: the 34-number fake platoon environment of ``scripts/bench_agents.py`` (numpy,
  no SUMO), DQN and Dyna-Q N = 5 with the real ``MacroModel``, MSE and Huber loss;
- ``sumo-*``: the calibrated SUMO road (real ``PlatoonEnv``), DQN and Dyna-Q N = 5.

The SUMO environment traces (``env-*``) do not depend on the processor's kernels and have
one entry each.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parent / "data" / "golden_training.json"

BASE = dict(learning_starts=100, target_update=100, eps_decay_steps=300, planning_steps=5)


def params_sha(agent) -> str:
    h = hashlib.sha256()
    for t in agent.q_net.state_dict().values():
        h.update(t.detach().contiguous().numpy().tobytes())
    return h.hexdigest()


def drive(agent, env, steps: int, seed: int) -> dict:
    """``steps`` real steps of ``agent`` on ``env``; every update's loss and the weights."""
    losses: list[float] = []
    obs, _ = env.reset(seed=seed)
    episode = 0
    for step in range(steps):
        a = agent.act(obs, step)
        obs2, r, term, trunc, _ = env.step(a)
        out = agent.observe(obs, a, float(r), obs2, bool(term), step)
        losses += [out["loss"], out.get("plan_loss", float("nan"))]
        obs = obs2
        if term or trunc:
            episode += 1
            obs, _ = env.reset(seed=seed * 1000 + episode)
    return {"losses": [None if np.isnan(x) else float(x) for x in losses],
            "params_sha256": params_sha(agent),
            "q0": agent.q_values(obs).astype(float).tolist()}


def run(name: str, **agent_overrides) -> dict:
    """The named golden run with the current code (optionally other AgentConfig fields)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from replication.agents.dqn import DQNAgent
    from replication.agents.dyna import DynaQAgent
    from replication.config import AgentConfig, EnvConfig
    from replication.core.model import MacroModel

    torch.set_num_threads(1)
    kind, algo, loss = name.split("-")
    cfg = AgentConfig(**{**BASE, "loss": loss, **agent_overrides})
    if kind == "fake":
        from bench_agents import FakePlatoonEnv

        env_cfg = EnvConfig()
        env = FakePlatoonEnv(env_cfg)
        steps = 300
    else:
        from replication.sim.env import PlatoonEnv

        env_cfg = EnvConfig.from_kwargs(variant="calibrated", time_limit=100,
                                        n_warmup_states=2)
        env = PlatoonEnv(env_cfg)
        steps = 250
    sp = env.observation_space
    args = (sp.shape[0], int(env.action_space.n), cfg, sp.low, sp.high, 7)
    if algo == "dqn":
        agent = DQNAgent(*args)
    else:
        agent = DynaQAgent(*args, model=MacroModel(env_cfg))
    try:
        return drive(agent, env, steps, seed=7)
    finally:
        env.close()


def env_trace(steps: int = 600, **env_kwargs) -> dict:
    """Observations, rewards and info of ``steps`` seeded SUMO steps with varied actions
    (pins ``PlatoonEnv.step``/``_observe``, ``Simulation.snapshot`` and the reward)."""
    from replication.config import EnvConfig
    from replication.sim.env import PlatoonEnv

    cfg = EnvConfig.from_kwargs(**{"variant": "calibrated", "time_limit": 150,
                                   "n_warmup_states": 2, **env_kwargs})
    env = PlatoonEnv(cfg)
    rng = np.random.default_rng(5)
    h = hashlib.sha256()
    rewards, infos = [], []
    try:
        obs, _ = env.reset(seed=11)
        h.update(obs.tobytes())
        episode = 0
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(int(rng.integers(cfg.n_actions)))
            h.update(obs.tobytes())
            rewards.append(float(r))
            infos.append(json.dumps({k: info[k] for k in sorted(info)}))
            if term or trunc:
                episode += 1
                obs, _ = env.reset(seed=11 + episode)
                h.update(obs.tobytes())
    finally:
        env.close()
    return {"obs_sha256": h.hexdigest(), "rewards": rewards,
            "info_sha256": hashlib.sha256("\n".join(infos).encode()).hexdigest()}


ENV_TRACES = {"env-calibrated": {}, "env-count-platoon-vehicles": {
    "count_platoon": True, "fuel_mode": "vehicles"}, "env-platoon-fuel-krauss": {
    "fuel_mode": "platoon", "platoon_control": "krauss"}}


NAMES = ("fake-dqn-mse", "fake-dyna-mse", "fake-dqn-huber", "fake-dyna-huber",
         "sumo-dqn-mse", "sumo-dyna-mse")

COMMITTED = "committed-runs"
"""The family that trained the committed runs (and made the first fixture)."""


def load() -> dict:
    """The fixture: ``{"format": 2, "families": {id: {"environment", "runs"}}, "env": {...}}``."""
    return json.loads(FIXTURE.read_text())


def main() -> None:
    from replication.agents import numerics

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--write", action="store_true",
                   help="add (or replace) this process's numerical family in the fixture")
    args = p.parse_args()
    runs = {name: run(name) for name in NAMES}
    env = numerics.environment()
    print(env["fingerprint"], {k: v["params_sha256"][:12] for k, v in runs.items()})
    if args.write:
        data = load()
        for fid, fam in data["families"].items():
            if fid != env["fingerprint"] and fam["runs"] == runs:
                print(f"(bit for bit the runs of family {fid})")
        data["families"][env["fingerprint"]] = {"environment": env, "runs": runs}
        FIXTURE.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
