"""K seeds in one learner: stacked Q networks, one fused TD step with batched products.

:class:`BatchedLearner` takes K agents (:class:`~replication.agents.dqn.DQNAgent` or
:class:`~replication.agents.dyna.DynaQAgent`, one per seed, all of the same config) and
trains them together. Each agent keeps everything that makes it *its* run: its replay
memory, its numpy Generator (exploration and minibatch draws), its epsilon schedule, its
target network, its Adam state and, for Dyna-Q, its own model and planning minibatches.
What is shared is only the dispatch of the tensor work:

- the weights of the K Q networks (and of the K target networks) are stacked into tensors
  ``W[l]`` of shape (K, out, in) and ``b[l]`` (K, out); every agent's ``nn.Linear``
  parameters become *views* of its slice, so the agent's own code (acting with numpy views,
  ``state_dict``, ``load_state_dict``, the target copy) keeps working unchanged;
- one TD update of all K seeds is one pass of batched products (``torch.baddbmm`` forward,
  ``torch.bmm`` backward) over (K, B, width) activations, the per-seed loss kernels, the
  per-seed gradient-norm clipping and one ``_fused_adam_`` call over the K x 2L parameter
  tensors (a batched Adam: one kernel launch, each tensor with its own moments and step).

**Same numbers as the sequential agents.** Every operation is the one
:class:`~replication.agents.dqn.FusedTD` runs, on the seed's slice: ``baddbmm``/``bmm``
compute each slice with the same BLAS kernel as ``addmm``/``mm`` on that slice alone, the
elementwise operations (normalisation, ReLU and its backward, the TD target, gather and
scatter, Adam) are per element, the reductions (bias gradients, per-seed gradient norms)
reduce each seed's slice in the same order, and the loss and its gradient are the same
kernels called on each seed's rows. So seed k's losses and weights do not depend on K or
on the other seeds of the batch, and equal those of a sequential run of seed k bit for bit
(``tests/test_batched.py`` checks both on the installed BLAS; docs/benchmarks.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from replication.agents.dqn import (
    _MSE_BACKWARD,
    _SMOOTH_L1_BACKWARD,
    _THRESHOLD_BACKWARD,
    DQNAgent,
    Normalize,
    fused_adam_,
    numpy_layers,
    td_target,
)

__all__ = ["BatchedLearner", "detached_state", "torch_rng_state"]


def _linears(net: nn.Sequential) -> list[nn.Linear]:
    return [m for m in net if isinstance(m, nn.Linear)]


def torch_rng_state() -> torch.Tensor:
    """torch's global generator state (what ``DQNAgent.state_dict`` records)."""
    return torch.get_rng_state()


def detached_state(agent: DQNAgent, torch_rng: torch.Tensor | None = None) -> dict[str, Any]:
    """``agent.state_dict()`` with the networks' tensors cloned out of the stacks.

    ``torch.save`` of a view writes the whole stacked storage (all K seeds); a clone holds
    only this seed's numbers, so the checkpoint is the one a sequential run would write.
    ``torch_rng``: the global generator state the agent's own process would have had (the
    K agents share one process); it is recorded, never used for training.
    """
    state = agent.state_dict()
    for key in ("q_net", "target_net"):
        state[key] = {k: v.clone() for k, v in state[key].items()}
    if torch_rng is not None:
        state["torch_rng"] = torch_rng
    return state


class BatchedLearner:
    """The TD learning of K agents that differ only in their seed, fused into one step.

    Args:
        agents: one agent per seed, same class, config, observation and action sizes.

    The agents' parameters are views of the learner's stacks until :meth:`release`.
    """

    def __init__(self, agents: list[DQNAgent]) -> None:
        if not agents:
            raise ValueError("a batched learner needs at least one agent")
        a0 = agents[0]
        for a in agents[1:]:
            if (type(a), a.cfg, a.obs_dim, a.n_actions) != (type(a0), a0.cfg, a0.obs_dim,
                                                            a0.n_actions):
                raise ValueError("the agents of a batch must differ only in their seed")
        self.agents = list(agents)
        self.K = K = len(agents)
        self.cfg = cfg = a0.cfg
        self.B = B = cfg.batch_size
        self.n_plan = cfg.planning_steps if a0.algo == "dyna" else 0
        self.L = len(_linears(a0.q_net))
        self.W, self.b = self._stack("q_net")
        self.tW, self.tb = self._stack("target_net")
        norms = [a.q_net[0] for a in agents]
        assert all(isinstance(n, Normalize) for n in norms)
        self.offset = torch.stack([n.offset for n in norms]).unsqueeze(1)  # (K, 1, in)
        self.scale = torch.stack([n.scale for n in norms]).unsqueeze(1)
        self.gW = [torch.zeros_like(w) for w in self.W]
        self.gb = [torch.zeros_like(b) for b in self.b]
        widths = [self.W[0].shape[2]] + [w.shape[1] for w in self.W]
        self.widths = widths
        self.x = torch.empty(K, B, widths[0])
        self.h = [torch.empty(K, B, w) for w in widths[1:]]
        self.x2 = torch.empty(K, B, widths[0])
        self.h2 = [torch.empty(K, B, w) for w in widths[1:]]
        self.h2_online = [torch.empty(K, B, w) for w in widths[1:]]
        self.dz = [torch.empty(K, B, w) for w in widths[1:]]
        self.dq = torch.zeros(K, B, widths[-1])
        self.g = torch.empty(K, B)
        self.one = torch.ones(())
        self._tbufs: dict[int, tuple] = {}
        rows = (self.n_plan + 1) * B
        self.rows = rows
        self.S = torch.empty(K, rows, widths[0])  # minibatches of one real step, per seed
        self.A = torch.empty(K, rows, dtype=torch.int64)
        self.R = torch.empty(K, rows)
        self.S2 = torch.empty(K, rows, widths[0])
        self.D = torch.empty(K, rows)
        self.params = [p for a in agents for m in _linears(a.q_net) for p in (m.weight,
                                                                             m.bias)]
        self.grads = [g[k] for k in range(K) for i in range(self.L)
                      for g in (self.gW[i], self.gb[i])]
        self.fused = bool(a0.optimizer.defaults.get("fused"))

    # -- stacks --------------------------------------------------------------------------
    def _stack(self, net: str) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Stack the agents' ``net`` weights and point their parameters at the slices."""
        lins = [_linears(getattr(a, net)) for a in self.agents]
        W = [torch.stack([ls[i].weight.detach() for ls in lins]) for i in range(self.L)]
        b = [torch.stack([ls[i].bias.detach() for ls in lins]) for i in range(self.L)]
        for k, ls in enumerate(lins):
            for i, m in enumerate(ls):
                m.weight.data = W[i][k]
                m.bias.data = b[i][k]
        for a in self.agents:
            a._np_net = numpy_layers(a.q_net)
        return W, b

    def release(self) -> None:
        """Give every agent standalone parameters again (copies of its slices)."""
        for a in self.agents:
            for net in (a.q_net, a.target_net):
                for m in _linears(net):
                    m.weight.data = m.weight.data.clone()
                    m.bias.data = m.bias.data.clone()
            a._np_net = numpy_layers(a.q_net)

    # -- forward and targets ---------------------------------------------------------------
    def _forward(self, W: list[torch.Tensor], b: list[torch.Tensor], s: torch.Tensor,
                 x: torch.Tensor, h: list[torch.Tensor]) -> torch.Tensor:
        """Q values (K, rows, n_actions) of states ``s`` (K, rows, in) into buffers."""
        torch.sub(s, self.offset, out=x)
        x.div_(self.scale)
        inp, last = x, self.L - 1
        for i in range(self.L):
            torch.baddbmm(b[i].unsqueeze(1), inp, W[i].transpose(1, 2), out=h[i])
            if i < last:
                torch.clamp_min(h[i], 0, out=h[i])
            inp = h[i]
        return h[-1]

    @staticmethod
    def _target(r: torch.Tensor, q_next_target: torch.Tensor, terminated: torch.Tensor,
                gamma: float, q_next_online: torch.Tensor | None = None) -> torch.Tensor:
        """:func:`td_target` of (K, rows) rewards: the same elementwise operations."""
        K, n, A = q_next_target.shape
        online = None if q_next_online is None else q_next_online.reshape(K * n, A)
        return td_target(r.reshape(K * n), q_next_target.reshape(K * n, A),
                         terminated.reshape(K * n), gamma, online).reshape(K, n)

    @torch.no_grad()
    def targets(self, r: torch.Tensor, s_next: torch.Tensor,
                terminated: torch.Tensor) -> torch.Tensor:
        """TD targets (K, rows) from the target networks (no Double DQN)."""
        n = s_next.shape[1]
        bufs = self._tbufs.get(n)
        if bufs is None:
            bufs = self._tbufs[n] = (torch.empty(self.K, n, self.widths[0]),
                                     [torch.empty(self.K, n, w) for w in self.widths[1:]])
        q = self._forward(self.tW, self.tb, s_next, *bufs)
        return self._target(r, q, terminated, self.cfg.gamma)

    # -- the fused update ------------------------------------------------------------------
    @torch.no_grad()
    def update(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor | None,
               s_next: torch.Tensor | None, terminated: torch.Tensor | None,
               target: torch.Tensor | None = None) -> list[float]:
        """One TD update of every seed: :meth:`FusedTD.update` on (K, B, ...) tensors.

        Args:
            s: states (K, B, obs_dim); a: actions (K, B) int64; r, terminated: (K, B);
            s_next: (K, B, obs_dim); target: TD targets (K, B) if already computed
                (then r, s_next and terminated are not used).

        Returns:
            The K losses (Python floats, as ``FusedTD.update`` returns them).
        """
        cfg, K, L = self.cfg, self.K, self.L
        if target is None:
            q_next_target = self._forward(self.tW, self.tb, s_next, self.x2, self.h2)
            q_next_online = None
            if cfg.double_q:
                q_next_online = self._forward(self.W, self.b, s_next, self.x2,
                                              self.h2_online)
            target = self._target(r, q_next_target, terminated, cfg.gamma, q_next_online)
        q = self._forward(self.W, self.b, s, self.x, self.h)
        a_idx = a.unsqueeze(2)
        q_sa = q.gather(2, a_idx).squeeze(2)  # (K, B)
        g = self.g
        losses = []
        for k in range(K):  # each seed's loss kernel on its own B rows (its mean over B)
            qk, tk = q_sa[k], target[k]
            if cfg.loss == "huber":
                losses.append(torch._C._nn.smooth_l1_loss(qk, tk, 1, 1.0))
                g[k] = _SMOOTH_L1_BACKWARD(self.one, qk, tk, 1, 1.0)
            else:
                losses.append(torch._C._nn.mse_loss(qk, tk, 1))
                g[k] = _MSE_BACKWARD(self.one, qk, tk, 1)
        dz = self.dq
        dz.zero_()
        dz.scatter_add_(2, a_idx, g.unsqueeze(2))
        clip = cfg.grad_clip > 0
        norms: list[torch.Tensor] = []
        for i in range(L - 1, -1, -1):
            inp = self.h[i - 1] if i > 0 else self.x
            torch.bmm(dz.transpose(1, 2), inp, out=self.gW[i])
            torch.sum(dz, 1, out=self.gb[i])
            if clip:
                norms += [torch.linalg.vector_norm(self.gb[i], 2.0, dim=1),
                          torch.linalg.vector_norm(self.gW[i], 2.0, dim=(1, 2))]
            if i > 0:
                dh = self.dz[i - 1]
                torch.bmm(dz, self.W[i], out=dh)
                dz = _THRESHOLD_BACKWARD(dh, self.h[i - 1], 0, grad_input=dh)
        if clip:
            total = torch.linalg.vector_norm(torch.stack(norms[::-1], dim=1), 2.0, dim=1)
            coef = torch.clamp(cfg.grad_clip / (total + 1e-6), max=1.0)  # (K,)
            if bool((coef != 1.0).any()):  # x * 1.0 == x: seeds not clipped keep their bits
                for gw, gb in zip(self.gW, self.gb, strict=True):
                    gw.mul_(coef[:, None, None])
                    gb.mul_(coef[:, None])
        self._adam_step()
        return torch.stack(losses).tolist()

    def _adam_step(self) -> None:
        """One Adam step of every seed's optimiser: one ``_fused_adam_`` over all tensors."""
        n_per = 2 * self.L
        fresh = [k for k, a in enumerate(self.agents)
                 if not self.fused or len(a.optimizer.state.get(a._td.params[0], {})) == 0]
        for k in fresh:  # the optimiser's own step (it also initialises its state)
            a = self.agents[k]
            mine = self.grads[k * n_per:(k + 1) * n_per]
            for p, g in zip(a._td.params, mine, strict=True):
                p.grad = g
            a.optimizer.step()
            for p, g in zip(a._td.params, a._td.grads, strict=True):
                p.grad = g
        rest = [k for k in range(self.K) if k not in fresh]
        if not rest:
            return
        params, grads, m1, m2, steps = [], [], [], [], []
        for k in rest:
            st = self.agents[k].optimizer.state
            for j in range(n_per):
                p = self.params[k * n_per + j]
                params.append(p)
                grads.append(self.grads[k * n_per + j])
                m1.append(st[p]["exp_avg"])
                m2.append(st[p]["exp_avg_sq"])
                steps.append(st[p]["step"])
        group = self.agents[0].optimizer.param_groups[0]
        torch._foreach_add_(steps, 1)
        fused_adam_(params, grads, m1, m2, steps, group)  # as FusedTD's (subnormals flushed)

    # -- one real step of every seed --------------------------------------------------------
    def _gather(self, k: int, rows: slice, idx: np.ndarray) -> None:
        """Replay rows ``idx`` of seed ``k`` into the step buffers at ``rows``."""
        _, bs, ba, br, bs2, bd = self.agents[k]._td._bound
        i = torch.from_numpy(idx)
        for src, dst in ((bs, self.S), (ba, self.A), (br, self.R), (bs2, self.S2),
                         (bd, self.D)):
            torch.index_select(src, 0, i, out=dst[k, rows])

    def _plan_rows(self, k: int, n: int) -> None:
        """Seed ``k``'s ``n`` planning minibatches (its own draws and model) into the step
        buffers after its real minibatch: ``DynaQAgent._planning_batch``."""
        s_p, a_p, r_p, s2_p, d_p = self.agents[k]._planning_batch(n)
        rows = slice(self.B, self.B + n * self.B)
        self.S[k, rows] = s_p
        self.A[k, rows] = a_p
        self.R[k, rows] = r_p
        self.S2[k, rows] = s2_p
        self.D[k, rows] = d_p

    def learn(self, s_next: list[np.ndarray], step: int) -> list[dict[str, float]]:
        """Every seed's learning after storing its transition of real step ``step``: what
        ``agent.observe`` does after ``buffer.add`` (all seeds are at the same step).

        Args:
            s_next: each seed's real next state (obs_dim,) (the model's Kalman update).
            step: the 0-based real step, the same for every seed.

        Returns:
            Per seed ``{"loss": ...}`` (DQN) or ``{"loss": ..., "plan_loss": ...}`` (Dyna-Q).
        """
        a0, B, K = self.agents[0], self.B, self.K
        learn = a0.learn_now(step)
        n = self.n_plan if learn else 0
        dyna = a0.algo == "dyna"
        nan = float("nan")
        loss, plan = [nan] * K, [[] for _ in range(K)]
        batch_targets = n > 0 and all(a._batch_targets for a in self.agents)
        if learn:
            real = slice(0, B)
            for k, a in enumerate(self.agents):  # each seed's draws, in the agent's order
                self._gather(k, real, a.buffer.sample_indices(a.rng, B))
                if dyna and a.model is not None:
                    a.model.update(np.asarray(s_next[k]))
                if n > 0:
                    self._plan_rows(k, n)
            if batch_targets:  # DynaQAgent._learn_batched: one target pass, N + 1 updates
                target = self.targets(self.R, self.S2, self.D)
                loss = self.update(self.S[:, real], self.A[:, real], None, None, None,
                                   target=target[:, real])
                for j in range(1, n + 1):
                    b = slice(j * B, (j + 1) * B)
                    for k, lk in enumerate(self.update(self.S[:, b], self.A[:, b], None,
                                                       None, None, target=target[:, b])):
                        plan[k].append(lk)
            else:
                loss = self.update(self.S[:, real], self.A[:, real], self.R[:, real],
                                   self.S2[:, real], self.D[:, real])
                for j in range(1, n + 1):
                    b = slice(j * B, (j + 1) * B)
                    for k, lk in enumerate(self.update(self.S[:, b], self.A[:, b],
                                                       self.R[:, b], self.S2[:, b],
                                                       self.D[:, b])):
                        plan[k].append(lk)
            for a in self.agents:
                a.n_updates += 1
                if dyna:
                    a.n_planning_updates += n
        elif dyna:
            for k, a in enumerate(self.agents):
                if a.model is not None:
                    a.model.update(np.asarray(s_next[k]))
        out = []
        for k, a in enumerate(self.agents):
            a.maybe_copy_target(step)
            row = {"loss": loss[k]}
            if dyna:
                row["plan_loss"] = float(np.mean(plan[k])) if plan[k] else nan
            out.append(row)
        return out
