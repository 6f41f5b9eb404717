"""Stable-Baselines3's DQN with this project's hyperparameters: a peer implementation.

It tells whether our DQN learns as fast as it does because of our code. The peer is
SB3's ``DQN`` (``stable_baselines3.DQN``, a widely used implementation) configured from the
same :class:`~replication.config.AgentConfig`:

AgentConfig -> SB3 DQN:

- ``lr``, ``gamma``, ``buffer_size``, ``batch_size`` -> ``learning_rate``, ``gamma``,
  ``buffer_size``, ``batch_size``;
- ``learning_starts``, ``train_freq`` -> the same, with ``gradient_steps=1``;
- ``target_update`` (hard copy every C real steps) -> ``target_update_interval``, ``tau=1``;
- ``eps_start`` to ``eps_end`` linearly over ``eps_decay_steps`` ->
  ``exploration_initial_eps``, ``exploration_final_eps``,
  ``exploration_fraction = eps_decay_steps / total_steps``;
- ``grad_clip`` (gradient norm) -> ``max_grad_norm``;
- ``hidden`` (ReLU MLP) -> ``policy_kwargs={"net_arch": hidden}``;
- our Q network's input map [low, high] -> [-1, 1] -> :class:`NormalizedObservation` around
  the environment.

What SB3 does its own way (docs/assumptions.md A25): the TD loss is the Huber loss (ours:
``loss``, mean squared error by default), and the optimiser's and the network's
initialisation come from its own code. :func:`export_policy` writes the trained network in the
format of :meth:`replication.agents.dqn.DQNAgent.save_policy` (input map included), so the
evaluation drives it like any other policy.

Only this module (and :mod:`replication.training.peer`, through it) imports
``stable_baselines3``; it is imported when a peer is built, not at import time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from replication.agents.dqn import Normalize, make_q_network, save_state
from replication.config import AgentConfig

__all__ = ["NormalizedObservation", "make_sb3_dqn", "export_policy", "load_sb3_model"]


class NormalizedObservation(gym.ObservationWrapper):
    """Observations mapped by our Q network's input map, ``(x - offset) / scale``.

    The map takes the observation space's finite ``[low, high]`` to ``[-1, 1]`` and leaves
    unbounded features unchanged (:class:`replication.agents.dqn.Normalize`), so SB3's MLP
    sees what our network's first linear layer sees.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        norm = Normalize(space.low, space.high)
        self._offset = norm.offset.numpy().astype(np.float32)
        self._scale = norm.scale.numpy().astype(np.float32)
        self.observation_space = gym.spaces.Box(
            low=((space.low - self._offset) / self._scale).astype(np.float32),
            high=((space.high - self._offset) / self._scale).astype(np.float32),
            dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return ((np.asarray(observation, dtype=np.float32) - self._offset)
                / self._scale).astype(np.float32)


def make_sb3_dqn(env: gym.Env, cfg: AgentConfig, total_steps: int, seed: int) -> Any:
    """SB3's DQN on ``env`` (already a :class:`NormalizedObservation`) with ``cfg``'s values.

    Args:
        env: the training environment, observations normalised.
        cfg: the agent's hyperparameters (the table in the module docstring).
        total_steps: the run's budget of real steps (sets ``exploration_fraction``).
        seed: SB3's seed (Python, numpy, torch and the action space).

    Raises:
        ImportError: stable-baselines3 is not installed (``pip install -e .``).
    """
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    model = DQN("MlpPolicy", env, learning_rate=cfg.lr, buffer_size=cfg.buffer_size,
               learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, tau=1.0,
               gamma=cfg.gamma, train_freq=cfg.train_freq, gradient_steps=1,
               target_update_interval=cfg.target_update,
               exploration_fraction=min(1.0, cfg.eps_decay_steps / total_steps),
               exploration_initial_eps=cfg.eps_start, exploration_final_eps=cfg.eps_end,
               max_grad_norm=cfg.grad_clip, policy_kwargs={"net_arch": list(cfg.hidden)},
               device="cpu", seed=seed, verbose=0)
    # SB3's own logger, with no output: without one, every learn() makes an empty folder
    # /tmp/SB3-<date> (SB3's default log folder); our episodes are logged by the runner
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def export_policy(model: Any, obs_low: np.ndarray, obs_high: np.ndarray, cfg: AgentConfig,
                  path: str | Path) -> None:
    """Write SB3's Q network as our ``policy.pt`` (input map first, then its linear layers).

    Args:
        model: a trained SB3 DQN.
        obs_low, obs_high: bounds of the *raw* observation space, shape (obs_dim,).
        cfg: the agent's config (``hidden``).
        path: the file.
    """
    obs_low = np.asarray(obs_low, dtype=np.float32)
    obs_high = np.asarray(obs_high, dtype=np.float32)
    sb3_linear = [m for m in model.q_net.q_net if isinstance(m, torch.nn.Linear)]
    n_actions = sb3_linear[-1].out_features
    net = make_q_network(obs_low.size, n_actions, tuple(cfg.hidden), obs_low, obs_high)
    ours = [m for m in net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for dst, src in zip(ours, sb3_linear, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
    save_state({"obs_dim": obs_low.size, "n_actions": n_actions, "hidden": list(cfg.hidden),
                "obs_low": obs_low.tolist(), "obs_high": obs_high.tolist(),
                "q_net": net.state_dict()}, path)


_SB3_ALGOS = ("PPO", "DQN", "A2C", "SAC", "TD3", "DDPG")
"""Stable-Baselines3 algorithms :func:`load_sb3_model` recognises in a saved model."""


def load_sb3_model(path: str | Path) -> Any:
    """A model saved by Stable-Baselines3 (``model.save("ppo.zip")``), loaded on the CPU with
    the algorithm its policy class belongs to (``stable_baselines3.dqn.policies`` -> DQN; the
    actor-critic policy of ``stable_baselines3.common.policies`` -> PPO, which A2C shares).

    Raises:
        ValueError: the file is no SB3 model of a known algorithm (names the file).
    """
    import json
    import zipfile

    import stable_baselines3

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
        module = str(data["policy_class"]["__module__"])
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path} is not a model saved by Stable-Baselines3 "
                         f"({type(exc).__name__}: {exc})") from exc
    parts = module.split(".")
    algo = parts[1].upper() if len(parts) > 1 and parts[0] == "stable_baselines3" else ""
    if algo == "COMMON":  # ActorCriticPolicy: PPO's and A2C's (the same network, the same
        algo = "PPO"      # deterministic actions whichever loads it)
    if algo not in _SB3_ALGOS:
        raise ValueError(f"{path}: unknown Stable-Baselines3 algorithm (policy class of "
                         f"{module}); known: {', '.join(_SB3_ALGOS)}")
    return getattr(stable_baselines3, algo).load(path, device="cpu")
