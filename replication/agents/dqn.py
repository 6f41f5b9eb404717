"""DQN (Mnih et al. 2015) as used by the paper's baseline and by Dyna-Q (Sec. 3.2, 4.2).

CleanRL-style: one file, read top to bottom, no framework classes. The pieces are

- :func:`linear_epsilon`: the exploration schedule (Sec. 4.2: greedy probability rises
  linearly to 0.95 over the first 20,000 steps);
- :class:`ReplayBuffer`: a numpy ring buffer of (s, a, r, s', terminated);
- :func:`make_q_network`: an MLP whose first layer is a fixed input normalisation;
- :func:`td_target` and :func:`td_update`: one TD step on one minibatch (Algorithm 1,
  lines 9-10 and 14-15), with the discount gamma that Algorithm 1's printed loss omits;
- :class:`DQNAgent`: epsilon-greedy acting plus ``observe`` (store, learn, copy target).

Greedy actions use numpy *views* of the Q network's weights (zero-copy, so they always
follow the in-place optimiser updates): for one observation a numpy forward pass of the
34-256-256-9 network takes ~12 us against ~30-60 us for torch (measured, one thread).

Only this package imports torch. :func:`save_state` / :func:`load_state` write and read the
final policy (checkpoints: :mod:`replication.agents.checkpoint`).

Why one module of about 750 lines: CleanRL's one file per agent, read top to bottom; the
fused update and the portable greedy rule sit beside the code whose bits they must equal.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from replication.config import AgentConfig, to_dict
from replication.io import atomic_path

__all__ = [
    "linear_epsilon",
    "ReplayBuffer",
    "Normalize",
    "make_q_network",
    "numpy_layers",
    "numpy_forward",
    "make_optimizer",
    "td_target",
    "td_update",
    "FusedTD",
    "DQNAgent",
    "GreedyPolicy",
    "float64_layers",
    "portable_greedy",
    "reference_q_values",
    "load_greedy_policy",
    "seed_torch",
    "save_state",
    "load_state",
]


# --------------------------------------------------------------------------------------
# Exploration schedule
# --------------------------------------------------------------------------------------


def linear_epsilon(step: int, cfg: AgentConfig) -> float:
    """Exploration probability at real step ``step`` (0-based).

    Falls linearly from ``cfg.eps_start`` at step 0 to ``cfg.eps_end`` at
    ``cfg.eps_decay_steps`` and stays there (Sec. 4.2: greedy probability 0.95 after
    20,000 steps with the defaults).
    """
    frac = min(max(step, 0) / cfg.eps_decay_steps, 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


# --------------------------------------------------------------------------------------
# Replay memory
# --------------------------------------------------------------------------------------


class ReplayBuffer:
    """Fixed-capacity ring buffer; once full, each new transition replaces the oldest.

    Stores s and s' as float32 (obs_dim,), a as int64, r as float32 and ``terminated``
    as float32 (1.0 = true terminal, no bootstrap). Truncated transitions are stored with
    ``terminated = 0`` so that they still bootstrap.
    """

    def __init__(self, capacity: int, obs_dim: int) -> None:
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        # np.zeros is lazily backed by the OS: untouched rows cost no memory
        self.s = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.a = np.zeros(self.capacity, dtype=np.int64)
        self.r = np.zeros(self.capacity, dtype=np.float32)
        self.s_next = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)
        self.ptr = 0  # next row to write
        self.size = 0  # rows filled

    def __len__(self) -> int:
        return self.size

    def add(self, s: np.ndarray, a: int, r: float, s_next: np.ndarray, terminated: bool) -> None:
        """Append one transition, overwriting the oldest when full."""
        i = self.ptr
        self.s[i] = s
        self.a[i] = a
        self.r[i] = r
        self.s_next[i] = s_next
        self.terminated[i] = float(terminated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """``batch_size`` row indices drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return rng.integers(0, self.size, size=batch_size)

    def batch(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The stored transitions at rows ``idx``."""
        return {"s": self.s[idx], "a": self.a[idx], "r": self.r[idx],
                "s_next": self.s_next[idx], "terminated": self.terminated[idx]}

    def state_dict(self) -> dict[str, Any]:
        """Filled rows (as tensors, so checkpoints store them compactly) and the pointer."""
        n = self.size
        return {"capacity": self.capacity, "obs_dim": self.obs_dim, "ptr": self.ptr,
                "size": n,
                **{k: torch.from_numpy(getattr(self, k)[:n].copy())
                   for k in ("s", "a", "r", "s_next", "terminated")}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity or state["obs_dim"] != self.obs_dim:
            raise ValueError(f"replay buffer shape mismatch: saved (capacity, obs_dim) = "
                             f"({state['capacity']}, {state['obs_dim']}), this buffer "
                             f"({self.capacity}, {self.obs_dim})")
        n = int(state["size"])
        for k in ("s", "a", "r", "s_next", "terminated"):
            arr = getattr(self, k)
            arr[:n] = state[k].numpy()
            arr[n:] = 0
        self.size = n
        self.ptr = int(state["ptr"])


# --------------------------------------------------------------------------------------
# Q network
# --------------------------------------------------------------------------------------


class Normalize(nn.Module):
    """Fixed affine input map ``(x - offset) / scale`` taking [low, high] to [-1, 1].

    Features with an infinite or empty range are passed through unchanged.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        finite = np.isfinite(low) & np.isfinite(high) & (high > low)
        low, high = np.where(finite, low, -1.0), np.where(finite, high, 1.0)
        offset, scale = (low + high) / 2.0, (high - low) / 2.0
        self.register_buffer("offset", torch.as_tensor(offset, dtype=torch.float32))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale


def make_q_network(obs_dim: int, n_actions: int, hidden: tuple[int, ...],
                   obs_low: np.ndarray, obs_high: np.ndarray) -> nn.Sequential:
    """``Normalize -> [Linear -> ReLU] * len(hidden) -> Linear(n_actions)``."""
    layers: list[nn.Module] = [Normalize(obs_low, obs_high)]
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, n_actions))
    return nn.Sequential(*layers)


def numpy_layers(net: nn.Sequential) -> tuple[np.ndarray, np.ndarray, list]:
    """Zero-copy numpy views ``(offset, scale, [(W, b), ...])`` of a Q network.

    The views share memory with the parameters, so they follow in-place updates
    (optimiser steps, ``load_state_dict``) without any refresh.
    """
    norm = net[0]
    assert isinstance(norm, Normalize)
    linears = [(m.weight.detach().numpy(), m.bias.detach().numpy())
               for m in net if isinstance(m, nn.Linear)]
    return norm.offset.numpy(), norm.scale.numpy(), linears


def numpy_forward(obs: np.ndarray, offset: np.ndarray, scale: np.ndarray,
                  linears: list) -> np.ndarray:
    """Q values of one observation (obs_dim,) or a batch (B, obs_dim) in float32 numpy."""
    h = (np.asarray(obs, dtype=np.float32) - offset) / scale
    last = len(linears) - 1
    for i, (w, b) in enumerate(linears):
        h = h @ w.T + b
        if i < last:
            h = np.maximum(h, 0.0)
    return h


def make_optimizer(params, lr: float) -> torch.optim.Optimizer:
    """Adam with ``fused=True`` where the installed torch supports it on CPU."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


# --------------------------------------------------------------------------------------
# TD learning
# --------------------------------------------------------------------------------------


def td_target(r: torch.Tensor, q_next_target: torch.Tensor, terminated: torch.Tensor,
              gamma: float, q_next_online: torch.Tensor | None = None) -> torch.Tensor:
    """``r + gamma * (1 - terminated) * max_a' Q_target(s', a')``.

    With ``q_next_online`` (Double DQN) the next action is the online network's argmax
    and its value is read from the target network. Only true terminals stop the
    bootstrap; truncated transitions carry ``terminated = 0``.
    """
    if q_next_online is None:
        v_next = q_next_target.max(dim=1).values
    else:
        a_next = q_next_online.argmax(dim=1, keepdim=True)
        v_next = q_next_target.gather(1, a_next).squeeze(1)
    return r + gamma * (1.0 - terminated) * v_next


def td_update(q_net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer,
              s: np.ndarray, a: np.ndarray, r: np.ndarray, s_next: np.ndarray,
              terminated: np.ndarray, cfg: AgentConfig) -> float:
    """One gradient step on the TD loss of a minibatch; returns the loss value.

    Algorithm 1: L = (Q(s, a) - (r + gamma max_a' Q'(s', a')))^2, averaged over the batch
    (``cfg.loss = "huber"`` uses the smooth L1 loss instead), gradient norm clipped to
    ``cfg.grad_clip`` (0 disables).
    """
    s_t = torch.as_tensor(s, dtype=torch.float32)
    a_t = torch.as_tensor(a, dtype=torch.int64)
    r_t = torch.as_tensor(r, dtype=torch.float32)
    s2_t = torch.as_tensor(s_next, dtype=torch.float32)
    d_t = torch.as_tensor(terminated, dtype=torch.float32)
    with torch.no_grad():
        q_next_target = target_net(s2_t)
        q_next_online = q_net(s2_t) if cfg.double_q else None
        target = td_target(r_t, q_next_target, d_t, cfg.gamma, q_next_online)
    q_sa = q_net(s_t).gather(1, a_t.unsqueeze(1)).squeeze(1)
    if cfg.loss == "huber":
        loss = F.smooth_l1_loss(q_sa, target)
    else:
        loss = F.mse_loss(q_sa, target)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(q_net.parameters(), cfg.grad_clip)
    optimizer.step()
    return float(loss.item())


_SMOOTH_L1_BACKWARD = torch.ops.aten.smooth_l1_loss_backward.default
_MSE_BACKWARD = torch.ops.aten.mse_loss_backward.default
_THRESHOLD_BACKWARD = torch.ops.aten.threshold_backward.grad_input


class FlushDenormals:
    """Within the block, the CPU treats subnormal floats as zero (x86 FTZ/DAZ, through
    :func:`torch.set_flush_denormal`); after it, as IEEE 754 does.

    Used around Adam's step only. Once units of the Q network stop receiving gradient,
    their first and second moments decay geometrically (by beta1 = 0.9 and beta2 = 0.999 per
    update) through the subnormal range, where every x86 arithmetic operation costs about
    a hundred cycles: in a 30k-step Dyna-Q run about a fifth of the moments are subnormal
    and the fused Adam step costs about 1.5 ms instead of 0.05 ms
    (``scripts/bench_subnormal.py``, docs/benchmarks.md). A subnormal moment (below
    1.2e-38) moves a weight by at most ``lr * m / eps``, about 1e-33, which no float32
    weight of the networks can show, so the weights are the same to the bit (retrained
    committed runs, docs/assumptions.md A-23d). Only this thread's floating-point mode
    changes, and only inside the block: SUMO, numpy and the model never run with it.
    """

    __slots__ = ()

    def __enter__(self) -> None:
        torch.set_flush_denormal(True)

    def __exit__(self, *exc: object) -> None:
        torch.set_flush_denormal(False)


FLUSH_DENORMALS = FlushDenormals()
"""The one instance (stateless) for ``with FLUSH_DENORMALS:``."""


def fused_adam_(params: list[torch.Tensor], grads: list[torch.Tensor],
                exp_avg: list[torch.Tensor], exp_avg_sq: list[torch.Tensor],
                steps: list[torch.Tensor], group: dict[str, Any], flush: bool = True) -> None:
    """One fused Adam step over the tensors (``torch._fused_adam_``, in place) with the
    hyperparameters of ``group`` (an Adam param group: lr, betas, eps, weight_decay,
    amsgrad, maximize), the ``steps`` already advanced; subnormals flushed
    (:class:`FlushDenormals`) unless ``flush`` is False."""
    beta1, beta2 = group["betas"]
    with FLUSH_DENORMALS if flush else contextlib.nullcontext():
        torch._fused_adam_(params, grads, exp_avg, exp_avg_sq, [], steps,
                           amsgrad=group["amsgrad"], lr=group["lr"], beta1=beta1, beta2=beta2,
                           weight_decay=group["weight_decay"], eps=group["eps"],
                           maximize=group["maximize"], grad_scale=None, found_inf=None)


class FusedTD:
    """:func:`td_update` without autograd, module calls or optimiser bookkeeping.

    The same mathematics and, op for op, the same kernels in the same order as
    :func:`td_update` (the backward pass autograd would run, written out: the ``mm`` calls of
    ``AddmmBackward``, ``threshold_backward`` for ReLU, ``mse_loss_backward`` /
    ``smooth_l1_loss_backward``, the scatter of ``gather``'s backward; ``clip_grad_norm_``'s
    ``_foreach_norm``; fused Adam's ``_fused_adam_``), so a seeded run gives bit-for-bit the
    same weights (``tests/test_agents.py`` pins it against a fixture made with the autograd
    code). What it saves is the overhead around ~40 MFLOP of matrix products: the autograd
    graph, ``nn.Module`` calls, per-update allocations (activations and gradients live in
    preallocated buffers), the optimiser's and the clipping's Python grouping code, and the
    numpy fancy-indexing copies of the minibatch (rows are gathered straight from the
    replay memory into the input buffers).

    Works for the networks :func:`make_q_network` builds (``Normalize``, then ``Linear`` /
    ``ReLU`` pairs, then ``Linear``) with an ``Adam`` optimiser (fused or not; the non-fused
    one goes through ``optimizer.step()``).
    """

    def __init__(self, q_net: nn.Sequential, target_net: nn.Sequential,
                 optimizer: torch.optim.Optimizer, cfg: AgentConfig, batch_size: int) -> None:
        self.q_net, self.target_net, self.optimizer, self.cfg = q_net, target_net, optimizer, cfg
        norm = q_net[0]
        assert isinstance(norm, Normalize)
        self.offset, self.scale = norm.offset, norm.scale
        self.lin = [m for m in q_net if isinstance(m, nn.Linear)]
        self.tlin = [m for m in target_net if isinstance(m, nn.Linear)]
        self.params = [t for m in self.lin for t in (m.weight, m.bias)]
        assert self.params == [p for g in optimizer.param_groups for p in g["params"]]
        self.grads = [torch.zeros_like(p) for p in self.params]
        for p, g in zip(self.params, self.grads, strict=True):
            p.grad = g  # also what a non-fused optimizer.step() reads
        B = int(batch_size)
        self.B = B
        widths = [self.lin[0].in_features] + [m.out_features for m in self.lin]
        self.x = torch.empty(B, widths[0])  # normalised input
        self.h = [torch.empty(B, w) for w in widths[1:]]  # layer outputs (ReLU'd but last)
        self.x2 = torch.empty(B, widths[0])
        self.h2 = [torch.empty(B, w) for w in widths[1:]]
        self.h2_online = [torch.empty(B, w) for w in widths[1:]]  # Double DQN only
        self.dz = [torch.empty(B, w) for w in widths[1:]]  # gradients w.r.t. layer outputs
        self.dq = torch.zeros(B, widths[-1])
        self.one = torch.ones(())
        self.fused = bool(optimizer.defaults.get("fused"))
        self._bound: tuple | None = None
        self._tbufs: dict[int, tuple] = {}

    def bind(self, buffer: ReplayBuffer) -> None:
        """Use ``buffer``'s arrays as zero-copy tensors for :meth:`update_rows`."""
        self._bound = (buffer, torch.from_numpy(buffer.s), torch.from_numpy(buffer.a),
                       torch.from_numpy(buffer.r), torch.from_numpy(buffer.s_next),
                       torch.from_numpy(buffer.terminated))

    def _forward(self, lin: list, s: torch.Tensor, x: torch.Tensor,
                 h: list[torch.Tensor]) -> torch.Tensor:
        torch.sub(s, self.offset, out=x)
        x.div_(self.scale)
        inp, last = x, len(lin) - 1
        for i, m in enumerate(lin):
            torch.addmm(m.bias, inp, m.weight.T, out=h[i])
            if i < last:
                torch.clamp_min(h[i], 0, out=h[i])  # relu (aten::relu is clamp_min)
            inp = h[i]
        return h[-1]

    @torch.no_grad()
    def targets(self, r: torch.Tensor, s_next: torch.Tensor,
                terminated: torch.Tensor) -> torch.Tensor:
        """TD targets ``r + gamma (1 - terminated) max_a' Q_target(s', a')`` of any number of
        rows in one target-network forward pass (not for Double DQN, whose target depends
        on the online network of the moment). Row for row the same numbers as separate
        passes of ``batch_size`` rows: the matrix products compute each row on its own
        (``tests/test_agents.py`` checks this on the installed BLAS)."""
        n = s_next.shape[0]
        bufs = self._tbufs.get(n)
        if bufs is None:
            bufs = self._tbufs[n] = (torch.empty(n, self.x.shape[1]),
                                     [torch.empty(n, h.shape[1]) for h in self.h])
        q_next_target = self._forward(self.tlin, s_next, *bufs)
        return td_target(r, q_next_target, terminated, self.cfg.gamma)

    @torch.no_grad()
    def rows_independent(self, n_rows: int) -> bool:
        """Whether a target pass over ``n_rows`` rows gives every row the same bits as passes
        over ``batch_size`` rows, probed on random inputs with these shapes (the BLAS picks
        its kernels by shape; MKL here computes rows independently for the paper's network
        and batch, not for some tiny ones). Dyna-Q batches its targets only if true."""
        B = self.B
        if n_rows % B:
            return False
        gen = torch.Generator().manual_seed(0)
        s2 = torch.rand(n_rows, self.x.shape[1], generator=gen) * self.scale * 2 + (
            self.offset - self.scale)
        r, d = torch.zeros(n_rows), torch.zeros(n_rows)
        big = self.targets(r, s2, d).clone()
        parts = [self.targets(r[k:k + B], s2[k:k + B], d[k:k + B]).clone()
                 for k in range(0, n_rows, B)]
        return bool(torch.equal(big, torch.cat(parts)))

    @torch.no_grad()
    def update(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s_next: torch.Tensor,
               terminated: torch.Tensor, target: torch.Tensor | None = None) -> float:
        """One TD update on float32 tensors ``s`` (B, obs_dim), ``a`` (B,) int64, ``r``,
        ``s_next``, ``terminated``; returns the loss (as :func:`td_update`). ``target``:
        the TD targets if already computed by :meth:`targets` (then ``r``, ``s_next`` and
        ``terminated`` are not used)."""
        cfg = self.cfg
        if s.shape[0] != self.B:
            raise ValueError(f"FusedTD was built for batches of {self.B}, got {s.shape[0]}")
        if target is None:
            q_next_target = self._forward(self.tlin, s_next, self.x2, self.h2)
            q_next_online = None
            if cfg.double_q:
                q_next_online = self._forward(self.lin, s_next, self.x2, self.h2_online)
            target = td_target(r, q_next_target, terminated, cfg.gamma, q_next_online)
        q = self._forward(self.lin, s, self.x, self.h)
        a_idx = a.unsqueeze(1)
        q_sa = q.gather(1, a_idx).squeeze(1)
        # the kernels behind F.smooth_l1_loss / F.mse_loss (reduction 1 = mean, beta 1),
        # called directly: the Python wrappers and overload resolution cost more than them
        if cfg.loss == "huber":
            loss = torch._C._nn.smooth_l1_loss(q_sa, target, 1, 1.0)
            g = _SMOOTH_L1_BACKWARD(self.one, q_sa, target, 1, 1.0)
        else:
            loss = torch._C._nn.mse_loss(q_sa, target, 1)
            g = _MSE_BACKWARD(self.one, q_sa, target, 1)
        dz = self.dq
        dz.zero_()
        dz.scatter_add_(1, a_idx, g.unsqueeze(1))  # gather's backward
        grads, clip = self.grads, cfg.grad_clip > 0
        norms: list[torch.Tensor] = []
        for i in range(len(self.lin) - 1, -1, -1):
            inp = self.h[i - 1] if i > 0 else self.x
            torch.mm(dz.t(), inp, out=grads[2 * i])  # dW = dz^T inp (AddmmBackward, mat2)
            torch.sum(dz, 0, out=grads[2 * i + 1])  # db
            if clip:  # clip_grad_norm_'s per-tensor norms (CPU _foreach_norm), cache-hot
                norms += [torch.linalg.vector_norm(grads[2 * i + 1], 2.0),
                          torch.linalg.vector_norm(grads[2 * i], 2.0)]
            if i > 0:
                dh = self.dz[i - 1]
                torch.mm(dz, self.lin[i].weight, out=dh)  # d inp = dz W (AddmmBackward, mat1)
                dz = _THRESHOLD_BACKWARD(dh, self.h[i - 1], 0, grad_input=dh)
        if clip:
            total = torch.linalg.vector_norm(torch.stack(norms[::-1]), 2.0)
            coef = torch.clamp(cfg.grad_clip / (total + 1e-6), max=1.0)
            if coef.item() != 1.0:  # x * 1.0 == x exactly: skip the pass when not clipping
                torch._foreach_mul_(grads, coef)
        self._adam_step()
        return float(loss.item())

    def _adam_step(self) -> None:
        opt = self.optimizer
        state = opt.state
        p0 = self.params[0]
        if not self.fused or p0 not in state or len(state[p0]) == 0:
            opt.step()  # also initialises Adam's state on the first update
            return
        group = opt.param_groups[0]
        sts = [state[p] for p in self.params]
        steps = [st["step"] for st in sts]
        torch._foreach_add_(steps, 1)
        fused_adam_(self.params, self.grads, [st["exp_avg"] for st in sts],
                    [st["exp_avg_sq"] for st in sts], steps, group)

    def update_rows(self, idx: np.ndarray) -> float:
        """:meth:`update` on the replay rows ``idx`` of the bound buffer (see :meth:`bind`)."""
        _, s, a, r, s2, d = self._bound
        i = torch.from_numpy(idx)
        return self.update(s.index_select(0, i), a.index_select(0, i), r.index_select(0, i),
                           s2.index_select(0, i), d.index_select(0, i))


# --------------------------------------------------------------------------------------
# The agent
# --------------------------------------------------------------------------------------


class DQNAgent:
    """Epsilon-greedy DQN with a replay memory and a periodically copied target network.

    ``observe(s, a, r, s', terminated, step)`` is called once per real step with the
    0-based index ``step`` of that transition; it stores the transition and then

    - if ``step >= learning_starts`` and ``step % train_freq == 0``: one TD update on a
      minibatch sampled from the replay memory;
    - if ``step % target_update == 0``: copies the Q network into the target network.

    Args:
        obs_dim: observation length.
        n_actions: number of discrete actions.
        cfg: hyperparameters.
        obs_low, obs_high: per-feature bounds of the observation space; they fix the input
            normalisation to [-1, 1].
        seed: seeds the network initialisation (without touching torch's global generator)
            and the agent's own numpy Generator (exploration and minibatch sampling).
    """

    algo = "dqn"

    def __init__(self, obs_dim: int, n_actions: int, cfg: AgentConfig, obs_low: np.ndarray,
                 obs_high: np.ndarray, seed: int) -> None:
        torch.set_num_threads(1)  # one process = one simulation = one core
        self.obs_dim = int(obs_dim)
        self.n_actions = int(n_actions)
        self.cfg = cfg
        self.seed = int(seed)
        self.obs_low = np.asarray(obs_low, dtype=np.float32).reshape(self.obs_dim)
        self.obs_high = np.asarray(obs_high, dtype=np.float32).reshape(self.obs_dim)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.q_net = make_q_network(self.obs_dim, self.n_actions, cfg.hidden,
                                        self.obs_low, self.obs_high)
        self.target_net = make_q_network(self.obs_dim, self.n_actions, cfg.hidden,
                                         self.obs_low, self.obs_high)
        self.target_net.load_state_dict(self.q_net.state_dict())
        self.target_net.requires_grad_(False)
        self.optimizer = make_optimizer(self.q_net.parameters(), cfg.lr)
        self.buffer = ReplayBuffer(cfg.buffer_size, self.obs_dim)
        self.rng = np.random.default_rng(self.seed)
        self.n_updates = 0  # TD updates on real data
        self.n_target_copies = 0
        self._np_net = numpy_layers(self.q_net)
        self._td = FusedTD(self.q_net, self.target_net, self.optimizer, cfg, cfg.batch_size)
        self._td.bind(self.buffer)

    # -- acting --------------------------------------------------------------------------
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q values of one observation (n_actions,) or a batch (B, n_actions)."""
        return numpy_forward(obs, *self._np_net)

    def greedy(self, obs: np.ndarray) -> int:
        """argmax_a Q(obs, a) (ties: lowest index)."""
        return int(np.argmax(self.q_values(obs)))

    def act(self, obs: np.ndarray, step: int) -> int:
        """Epsilon-greedy action at real step ``step``."""
        if self.rng.random() < linear_epsilon(step, self.cfg):
            return int(self.rng.integers(self.n_actions))
        return self.greedy(obs)

    # -- learning ------------------------------------------------------------------------
    def learn_now(self, step: int) -> bool:
        """Whether real step ``step`` triggers a TD update."""
        return step >= self.cfg.learning_starts and step % self.cfg.train_freq == 0

    def real_update(self) -> float:
        """One TD update on a minibatch of stored real transitions."""
        idx = self.buffer.sample_indices(self.rng, self.cfg.batch_size)
        loss = self._td.update_rows(idx)  # = td_update(..., **self.buffer.batch(idx))
        self.n_updates += 1
        return loss

    def maybe_copy_target(self, step: int) -> None:
        """Algorithm 1, line 17: theta' <- theta every C = ``target_update`` real steps."""
        if step % self.cfg.target_update == 0:
            self.target_net.load_state_dict(self.q_net.state_dict())
            self.n_target_copies += 1

    def observe(self, s: np.ndarray, a: int, r: float, s_next: np.ndarray, terminated: bool,
                step: int) -> dict[str, float]:
        """Store one real transition and learn from the replay memory.

        Returns:
            ``{"loss": TD loss of this step's update, or nan if none}``.
        """
        self.buffer.add(s, a, r, s_next, terminated)
        loss = self.real_update() if self.learn_now(step) else math.nan
        self.maybe_copy_target(step)
        return {"loss": loss}

    # -- state -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly: networks, optimiser, replay memory, rngs,
        counters."""
        return {
            "algo": self.algo,
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "cfg": to_dict(self.cfg),
            "seed": self.seed,
            "q_net": self.q_net.state_dict(),
            "target_net": self.target_net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "n_updates": self.n_updates,
            "n_target_copies": self.n_target_copies,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["algo"] != self.algo:
            raise ValueError(f"state is of a {state['algo']!r} agent, this is {self.algo!r}")
        if (state["obs_dim"], state["n_actions"]) != (self.obs_dim, self.n_actions):
            raise ValueError(f"state has (obs_dim, n_actions) = ({state['obs_dim']}, "
                             f"{state['n_actions']}), this agent ({self.obs_dim}, "
                             f"{self.n_actions})")
        if state["cfg"] != to_dict(self.cfg):
            raise ValueError("state was saved with a different AgentConfig")
        self.q_net.load_state_dict(state["q_net"])
        self.target_net.load_state_dict(state["target_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.n_updates = int(state["n_updates"])
        self.n_target_copies = int(state["n_target_copies"])
        self._np_net = numpy_layers(self.q_net)

    # -- final policy ----------------------------------------------------------------------
    def save_policy(self, path: str | Path) -> None:
        """Save the greedy policy (Q network and its input normalisation) to ``path``."""
        save_state({"obs_dim": self.obs_dim, "n_actions": self.n_actions,
                    "hidden": list(self.cfg.hidden), "obs_low": self.obs_low.tolist(),
                    "obs_high": self.obs_high.tolist(), "q_net": self.q_net.state_dict()},
                   path)

    def load_policy(self, path: str | Path) -> None:
        """Load Q weights saved by :meth:`save_policy` into this agent (both networks)."""
        data = load_state(path)
        self.q_net.load_state_dict(data["q_net"])
        self.target_net.load_state_dict(data["q_net"])
        self._np_net = numpy_layers(self.q_net)


_U64 = 2.0 ** -53
"""The unit roundoff of float64."""


def float64_layers(net: nn.Sequential) -> tuple[np.ndarray, np.ndarray, list]:
    """``(offset, scale, [(W, b, W^T, R, B), ...])`` of a Q network in float64 (exact copies
    of the float32 parameters; ``R`` the largest row sum of ``|W|``, ``B`` the largest
    ``|b|``), for :func:`portable_greedy`."""
    offset, scale, linears = numpy_layers(net)
    out = []
    for w, b in linears:
        w64, b64 = w.astype(np.float64), b.astype(np.float64)
        out.append((w64, b64, np.ascontiguousarray(w64.T), float(np.abs(w64).sum(1).max()),
                    float(np.abs(b64).max())))
    return offset.astype(np.float64), scale.astype(np.float64), out


def reference_q_values(obs: np.ndarray, offset: np.ndarray, scale: np.ndarray,
                       layers: list) -> np.ndarray:
    """Q values of one observation (obs_dim,) in float64, every sum in one fixed order
    (the bias, then the inputs by index) and with elementwise operations only, so the same
    bits on every IEEE 754 processor whatever its vector width or BLAS. Slow (a numpy
    call per input of each layer, about 1 ms): :func:`portable_greedy` calls it only when
    the fast path cannot vouch for the argmax."""
    h = (np.asarray(obs, dtype=np.float64) - offset) / scale
    last = len(layers) - 1
    for i, (_, b, wt, _, _) in enumerate(layers):
        acc = b.copy()
        for k in range(wt.shape[0]):
            acc += wt[k] * h[k]
        h = np.maximum(acc, 0.0) if i < last else acc
    return h


def portable_greedy(obs: np.ndarray, offset: np.ndarray, scale: np.ndarray,
                    layers: list) -> int:
    """``argmax_a`` of :func:`reference_q_values` (ties: lowest index), at the speed of a
    float64 BLAS forward pass.

    The fast pass computes the Q values with the BLAS in float64 beside a bound on its
    error: with ``A_0 = max|x|`` and ``A_l = R_l A_(l-1) + B_l`` (``R_l`` the largest row
    sum of ``|W_l|``, ``B_l`` the largest ``|b_l|``; ReLU is 1-Lipschitz), any order of
    summation leaves every Q value within ``sum_l gamma(n_l + 1) A_L`` of the exact one,
    ``gamma(n) = n u / (1 - n u)`` (Higham, Accuracy and Stability of Numerical Algorithms,
    Sec. 3.1); the bound is doubled for the rounding of ``A`` itself. Both the fast pass and
    the reference obey it, so where the best action leads the second by more than four
    times the bound the two argmaxes agree; otherwise (a near-tie: docs/assumptions.md
    A-30) the reference decides. The action then does not depend on the processor, the
    BLAS or its threads, where float32 inference through the BLAS did (one flipped action
    changed a whole held-out episode between an AVX-512 and an AVX2 processor).
    """
    x = (np.asarray(obs, dtype=np.float64) - offset) / scale
    h, A, gamma, last = x, float(np.abs(x).max()), 0.0, len(layers) - 1
    for i, (w, b, _, R, B) in enumerate(layers):
        n = w.shape[1] + 1
        gamma += n * _U64 / (1.0 - n * _U64)
        z = w @ h + b
        A = R * A + B
        h = np.maximum(z, 0.0) if i < last else z
    err = 2.0 * gamma * A
    if h.size < 2:
        return 0
    top2 = np.partition(h, -2)[-2:]  # the second largest value, then the largest
    if top2[1] - top2[0] > 4.0 * err:  # False for NaN: the reference decides
        return int(np.argmax(h))
    return int(np.argmax(reference_q_values(obs, offset, scale, layers)))


class GreedyPolicy:
    """A saved greedy policy: ``policy(obs) -> action`` (:func:`portable_greedy`: the same
    action on every processor); ``policy.q_values(obs)``, float32 as the agent computes
    them while training."""

    def __init__(self, path: str | Path) -> None:
        torch.set_num_threads(1)
        data = load_state(path)
        self.obs_dim = int(data["obs_dim"])
        self.n_actions = int(data["n_actions"])
        self.net = make_q_network(self.obs_dim, self.n_actions, tuple(data["hidden"]),
                                  np.asarray(data["obs_low"]), np.asarray(data["obs_high"]))
        self.net.load_state_dict(data["q_net"])
        self._np_net = numpy_layers(self.net)
        self._net64 = float64_layers(self.net)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        return numpy_forward(obs, *self._np_net)

    def __call__(self, obs: np.ndarray) -> int:
        return portable_greedy(obs, *self._net64)


def load_greedy_policy(path: str | Path) -> Callable[[np.ndarray], int]:
    """The greedy policy saved by :meth:`DQNAgent.save_policy`, as ``obs -> action``."""
    return GreedyPolicy(path)


# --------------------------------------------------------------------------------------
# Seeding and checkpoint I/O (for the runner, which does not import torch itself)
# --------------------------------------------------------------------------------------


def seed_torch(seed: int) -> None:
    """``torch.manual_seed(seed)`` and one compute thread."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)


def save_state(obj: Any, path: str | Path) -> None:
    """``torch.save`` to ``path`` atomically (:func:`replication.io.atomic_path`)."""
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)


def load_state(path: str | Path) -> Any:
    """Load a file written by :func:`save_state`, without unpickling arbitrary objects."""
    return torch.load(path, map_location="cpu", weights_only=True)
