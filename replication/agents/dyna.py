"""Dyna-Q with the macroscopic model: Algorithm 1 of the paper (Sec. 3.2).

Each real step does what :class:`~replication.agents.dqn.DQNAgent` does and, between
the real TD update and the target copy (Algorithm 1, lines 11-16),

1. ``model.update(s')``: the Kalman update of the model parameters from the real next
   state (every real step, also before learning starts: it only fits V and R);
2. N = ``cfg.planning_steps`` planning updates, each one TD update on ``batch_size``
   (s, a) pairs sampled from the replay memory whose (r, s', terminated) come from
   ``model.transition(s, a)`` (only on steps that also do a real update, i.e. after
   ``learning_starts`` and every ``train_freq`` steps). All N minibatches are predicted
   in one batched model call: the model is fixed during the loop, so this is the same.

The model is anything with ``transition(s (B, obs_dim), a (B,)) -> (r (B,),
s' (B, obs_dim), terminated (B,))``, ``update(s' (obs_dim,))``, ``state_dict()`` and
``load_state_dict()``; the project's is :class:`replication.core.model.MacroModel`
(``AgentConfig.planning_model``: ``kalman``; ``untrained`` wraps it in ``FrozenModel``,
``persistence`` is ``PersistenceModel``, and ``replay`` has no model: each planning update
is a TD update on another minibatch of real replayed transitions).
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
import torch

from replication.agents.dqn import DQNAgent
from replication.config import AgentConfig

__all__ = ["Model", "DynaQAgent"]


class Model(Protocol):
    """The interface Dyna-Q needs from a model of the environment."""

    def transition(self, s: np.ndarray, action: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def update(self, s_next: np.ndarray) -> Any: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> Any: ...


class DynaQAgent(DQNAgent):
    """DQN plus the model's Kalman update and N planning updates per real step.

    Args:
        obs_dim, n_actions, cfg, obs_low, obs_high, seed: as for :class:`DQNAgent`.
        model: the environment model (see :class:`Model`); ``None`` exactly when
            ``cfg.planning_model == "replay"`` (planning on replayed real transitions).
    """

    algo = "dyna"

    def __init__(self, obs_dim: int, n_actions: int, cfg: AgentConfig, obs_low: np.ndarray,
                 obs_high: np.ndarray, seed: int, model: Model | None) -> None:
        super().__init__(obs_dim, n_actions, cfg, obs_low, obs_high, seed)
        if (model is None) != (cfg.planning_model == "replay"):
            raise ValueError(f"planning_model={cfg.planning_model!r} with model={model!r}: "
                             f"'replay' plans without a model (model=None), every other "
                             f"planning_model needs one")
        self.model = model
        self.n_planning_updates = 0
        # one target pass for the N + 1 minibatches of a real step, where that is bit for bit
        # the same as N + 1 passes (Double DQN's targets need the online net of the moment)
        n_rows = (cfg.planning_steps + 1) * cfg.batch_size
        self._batch_targets = (cfg.planning_steps > 0 and not cfg.double_q
                               and self._td.rows_independent(n_rows))

    def _planning_batch(self, n: int) -> tuple[torch.Tensor, ...]:
        """``n`` minibatches of planned transitions as tensors (s, a, r, s', terminated).

        The model does not change during the planning loop, so the ``n`` minibatches of
        (s, a) are drawn first and predicted in one batched ``model.transition`` call
        (the same transitions as ``n`` separate calls, at under half the model's cost).
        With ``cfg.planning_model == "replay"`` there is no model: the rows' own stored
        (r, s', terminated) are used, i.e. ``n`` more minibatches of real transitions.
        """
        idx = self.buffer.sample_indices(self.rng, n * self.cfg.batch_size)
        if self.model is None:
            b = self._td._bound
            i = torch.from_numpy(idx)
            return tuple(t.index_select(0, i) for t in b[1:])
        s, a = self.buffer.s[idx], self.buffer.a[idx]
        r_m, s_next_m, term_m = self.model.transition(s, a)
        return (torch.from_numpy(s), torch.from_numpy(a),
                torch.from_numpy(np.ascontiguousarray(r_m, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(s_next_m, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(term_m, dtype=np.float32)))

    def planning_updates(self, n: int) -> list[float]:
        """Algorithm 1, lines 11-16: ``n`` TD updates on model-predicted transitions."""
        B = self.cfg.batch_size
        s_t, a_t, r_t, s2_t, d_t = self._planning_batch(n)
        losses = []
        for k in range(n):
            b = slice(k * B, (k + 1) * B)
            # = td_update(q_net, target_net, optimizer, s[b], a[b], r_m[b], ...), see FusedTD
            losses.append(self._td.update(s_t[b], a_t[b], r_t[b], s2_t[b], d_t[b]))
        self.n_planning_updates += n
        return losses

    def _learn_batched(self, s_next: np.ndarray, n: int) -> tuple[float, list[float]]:
        """The real update, the Kalman update and ``n`` planning updates of one real step,
        with the TD targets of all ``n + 1`` minibatches from one target-network pass.

        The target network is fixed for the whole real step (it is copied after the
        planning loop), so this gives the same numbers as :meth:`real_update`,
        ``model.update`` and :meth:`planning_updates` one after the other: the minibatches
        are drawn from the agent's generator in the same order and the target pass computes
        each row on its own (used only where :meth:`FusedTD.rows_independent` says so).
        """
        B, td = self.cfg.batch_size, self._td
        idx = torch.from_numpy(self.buffer.sample_indices(self.rng, B))  # real_update's draw
        if self.model is not None:
            self.model.update(s_next)
        s_p, a_p, r_p, s2_p, d_p = self._planning_batch(n)
        _, bs, ba, br, bs2, bd = td._bound
        target = td.targets(torch.cat([br.index_select(0, idx), r_p]),
                            torch.cat([bs2.index_select(0, idx), s2_p]),
                            torch.cat([bd.index_select(0, idx), d_p]))
        loss = td.update(bs.index_select(0, idx), ba.index_select(0, idx), None, None, None,
                         target=target[:B])
        self.n_updates += 1
        losses = []
        for k in range(n):
            b = slice(k * B, (k + 1) * B)
            losses.append(td.update(s_p[b], a_p[b], None, None, None,
                                    target=target[B + k * B:B + (k + 1) * B]))
        self.n_planning_updates += n
        return loss, losses

    def observe(self, s: np.ndarray, a: int, r: float, s_next: np.ndarray, terminated: bool,
                step: int) -> dict[str, float]:
        """Store, real TD update, Kalman update, N planning updates, target copy.

        Returns:
            ``{"loss": real TD loss or nan, "plan_loss": mean planning loss or nan}``.
        """
        self.buffer.add(s, a, r, s_next, terminated)
        learn = self.learn_now(step)
        n = self.cfg.planning_steps if learn else 0
        if n > 0 and self._batch_targets:
            loss, plan = self._learn_batched(np.asarray(s_next), n)
        else:
            loss = self.real_update() if learn else math.nan
            if self.model is not None:
                self.model.update(np.asarray(s_next))
            plan = self.planning_updates(n) if n > 0 else []
        plan_loss = float(np.mean(plan)) if plan else math.nan
        self.maybe_copy_target(step)
        return {"loss": loss, "plan_loss": plan_loss}

    def state_dict(self) -> dict[str, Any]:
        """:meth:`DQNAgent.state_dict` plus the model's state and the planning counter."""
        model = None if self.model is None else self.model.state_dict()
        return {**super().state_dict(), "model": model,
                "n_planning_updates": self.n_planning_updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if self.model is not None:
            self.model.load_state_dict(state["model"])
        self.n_planning_updates = int(state["n_planning_updates"])
