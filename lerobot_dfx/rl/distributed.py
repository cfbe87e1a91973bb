"""A fleet split over several processes: DF-ExpEnse fleet normalization and data-parallel learning with
torch.distributed (one process, a "shard", per `torchrun` rank, each holding some of the N agents).

DF-ExpEnse scores candidate m of agent n by e = v_bar + alpha * d_bar, where v_bar and d_bar are v and d
standardized over the whole fleet's N x C candidates ('fleet'; see `lerobot_dfx.exploration.scoring`). The mean and the
population std of a set split over shards follow from its sufficient statistics, which add up over shards:

    count = sum_r n_r C,   s1 = sum_r sum x,   s2 = sum_r sum x^2,
    avg(x) = s1 / count,   std(x) = sqrt(max(s2 / count - avg(x)^2, 0)),   x_bar = (x - avg(x)) / std(x)

Design:

* One collective per decision step. v and d share their count, so one all-reduce of the 6-vector
  [count, non-finite count, sum v, sum d, sum v^2, sum d^2] serves both (`fleet_sums`); the non-finite count lets every
  rank raise together when one shard's q holds a NaN, instead of the others waiting forever in the all-reduce.
* float64 sums. For float32 q, each square x^2 (48 significant bits) is exact in float64 and s2 / count - avg^2
  loses precision only for a spread near float32's own resolution of the values; an all-equal set keeps
  s1 / count == x exactly, so x - avg(x) == 0 and it standardizes to 0, as in `exploration._standardize`.
* Every rank participates at every env step, even with zero deciding agents (q of shape [0, C, K]): it
  contributes zeros. A rank that skipped the call would leave the others blocked in the all-reduce.
* Exactness. `moment_standardize` is the same formula for one process and for many; shards only change the order
  of the float64 additions (~1e-16 relative), far below the float32 rounding of the returned scores, so the
  choices equal those of `distributed_exploration_terms` on the concatenated candidates with world size 1. The
  moment formula and `exploration._standardize` (float32, two-pass) agree to float32 rounding: equal choices
  except for candidates whose scores tie to within it, allclose scores.
* Clusters (the paper's future work): with `cluster_size` c, ranks [0..c-1], [c..2c-1], ... each form a
  subgroup and the fleet statistics are reduced within the rank's cluster only, so each cluster is a fleet of its
  own. Learning (`average_gradients`, `broadcast_module_`) always spans the whole world: one shared agent.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import timedelta
from typing import NamedTuple

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from lerobot_dfx.errors import DfxError
from lerobot_dfx.exploration.scoring import ExplorationTerms, exploration_terms, validate_q, value_term

BACKENDS = ("gloo", "nccl")


def _attempt_store(rank: int, world_size: int, timeout: timedelta | None) -> dist.Store:
    """The rendezvous store, with keys private to this torchrun attempt.

    torchrun restarts every worker after a failure, against the same agent store: without a per-attempt prefix the
    new workers would read the dead ones' gloo addresses and fail to connect (Connection refused)."""
    attempt = os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")
    agent_hosts_it = os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == "True"
    store = dist.TCPStore(os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), world_size,
                          is_master=rank == 0 and not agent_hosts_it,
                          timeout=timeout or timedelta(minutes=30))
    return dist.PrefixStore(f"lerobot_dfx/attempt_{attempt}", store)


class FleetError(DfxError):
    """A shard lost the others (a rank died or cannot be reached): the run stops; resume from a checkpoint."""


ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass
class DistributedContext:
    """Where this shard stands in the fleet. The default is a single process: world size 1, no collectives."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    # None for a single process; 'gloo' (CPU) or 'nccl' (CUDA) otherwise.
    backend: str | None = None
    # Where collective buffers live: cuda:LOCAL_RANK for nccl, the CPU for gloo.
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    # Ranks per normalization cluster (world_size: one cluster, the whole fleet).
    cluster_size: int = 1
    # This rank's cluster as a process group; None is the default (world) group.
    cluster_group: dist.ProcessGroup | None = None

    @classmethod
    def from_env(
        cls,
        backend: str | None = None,
        device: str | torch.device = "cpu",
        cluster_size: int | None = None,
        timeout: timedelta | None = None,
    ) -> DistributedContext:
        """The context `torchrun` describes in RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT.

        WORLD_SIZE unset or 1: a single-process context, nothing initialized. Otherwise the default process group
        is initialized (or reused if the caller already did), with `backend` or, when None, nccl if `device` is
        CUDA and gloo if not, and every rank creates every cluster group, in rank order.
        """
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        cluster_size = world_size if cluster_size is None else cluster_size
        if cluster_size < 1 or world_size % cluster_size:
            raise ValueError(f"cluster_size must be >= 1 and divide the world size {world_size}, got {cluster_size}")
        device = torch.device(device)
        if world_size == 1:
            return cls(device=device)

        missing = [name for name in ("RANK", "MASTER_ADDR", "MASTER_PORT") if name not in os.environ]
        if missing:
            raise RuntimeError(f"WORLD_SIZE={world_size} but {', '.join(missing)} not set: launch with torchrun, "
                               f"or set all of {', '.join(ENV_VARS)}")
        rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        backend = backend or ("nccl" if device.type == "cuda" else "gloo")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "nccl":
            if device.type != "cuda":
                raise ValueError(f"the nccl backend needs a CUDA device, got {device}")
            device = torch.device("cuda", local_rank)  # one GPU per local rank
            torch.cuda.set_device(device)
        if not dist.is_initialized():
            try:
                dist.init_process_group(backend, store=_attempt_store(rank, world_size, timeout), rank=rank,
                                        world_size=world_size, timeout=timeout)
            except (RuntimeError, ValueError) as err:
                where = ", ".join(f"{name}={os.environ.get(name)}" for name in ENV_VARS)
                raise RuntimeError(f"torch.distributed ({backend}) failed to initialize with {where}: {err}") from err
        elif (dist.get_rank(), dist.get_world_size()) != (rank, world_size):
            raise RuntimeError(f"a process group is already initialized as rank {dist.get_rank()} of "
                               f"{dist.get_world_size()}, but RANK={rank}, WORLD_SIZE={world_size}")
        else:
            backend = str(dist.get_backend())  # the caller's group, whatever it was initialized with

        cluster_group = None
        if cluster_size < world_size:
            # new_group is itself a collective over the world: every rank creates every cluster, in the same order.
            for first in range(0, world_size, cluster_size):
                group = dist.new_group(list(range(first, first + cluster_size)), timeout=timeout)
                if first <= rank < first + cluster_size:
                    cluster_group = group
        return cls(rank, world_size, local_rank, backend, device, cluster_size, cluster_group)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def cluster(self) -> int:
        """Index of this rank's normalization cluster."""
        return self.rank // self.cluster_size

    def all_reduce_sum(self, tensor: Tensor, group: dist.ProcessGroup | None = None) -> Tensor:
        """Sum `tensor` in place over `group` (default: the world); a no-op for a single process."""
        if self.world_size > 1:
            self._on_device(tensor, lambda t: dist.all_reduce(t, op=dist.ReduceOp.SUM, group=group))
        return tensor

    def broadcast_(self, tensor: Tensor, src: int = 0) -> Tensor:
        """Overwrite `tensor` in place with rank `src`'s; a no-op for a single process."""
        if self.world_size > 1:
            self._on_device(tensor, lambda t: dist.broadcast(t, src=src))
        return tensor

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier()

    def destroy(self) -> None:
        """Tear down the default process group and with it every cluster group."""
        if self.world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()

    def _on_device(self, tensor: Tensor, collective) -> None:
        # nccl reduces CUDA tensors only: stage a tensor held elsewhere through the context's device.
        if tensor.device == self.device:
            collective(tensor)
        else:
            staged = tensor.to(self.device)
            collective(staged)
            tensor.copy_(staged)


# ---- fleet normalization ---------------------------------------------------------------------------------------
def _moments(count: Tensor, s1: Tensor, s2: Tensor) -> tuple[Tensor, Tensor]:
    """Mean and population std from float64 sufficient statistics (count 0: mean 0, std 0)."""
    n = count.clamp(min=1)
    mean = s1 / n
    # Rounding can leave s2 / n - mean^2 a hair below 0 for a (nearly) constant set.
    std = (s2 / n - mean * mean).clamp(min=0).sqrt()
    return mean, std


def moment_standardize(x: Tensor, count: Tensor | float, s1: Tensor | float, s2: Tensor | float) -> Tensor:
    """(x - avg) / std with avg and the population std taken from count, s1 = sum x and s2 = sum x^2 (float64).

    The same formula whether the sums cover one process's x or a whole fleet's (then all-reduced). count, s1 and s2
    broadcast against x (several sets at once: x [2, n, C] with s1, s2 [2, 1, 1]). A set of equal values
    standardizes to 0, not NaN. Computed in float64, returned in x's dtype.
    """
    count, s1, s2 = (torch.as_tensor(t, dtype=torch.float64, device=x.device) for t in (count, s1, s2))
    mean, std = _moments(count, s1, s2)
    x64 = x.to(torch.float64)
    x_bar = torch.where(std > 0, (x64 - mean) / torch.where(std > 0, std, torch.ones_like(std)), torch.zeros_like(x64))
    return x_bar.to(x.dtype)


def _reduce(stats: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None) -> Tensor:
    return ctx.all_reduce_sum(stats, group=ctx.cluster_group if group is None else group)


def fleet_moments(x: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None = None) -> tuple[Tensor, Tensor]:
    """Mean and population std (float64) of the values x [n, C] of every shard of this rank's fleet group
    (default: its cluster; n may be 0). One all-reduce of [count, sum x, sum x^2]."""
    x64 = x.flatten().to(torch.float64)
    count = torch.tensor([x.numel()], dtype=torch.float64, device=x.device)
    count, s1, s2 = _reduce(torch.cat([count, x64.sum(0, keepdim=True), (x64 * x64).sum(0, keepdim=True)]), ctx, group)
    return _moments(count, s1, s2)


class FleetSums(NamedTuple):
    """Sufficient statistics of v and d over a fleet group (float64)."""

    count: Tensor  # candidates in the group (0-d)
    nonfinite: Tensor  # non-finite Q-values in the group's q (0-d)
    s1: Tensor  # [2]: sum v, sum d
    s2: Tensor  # [2]: sum v^2, sum d^2


def fleet_sums(v: Tensor, d: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None = None,
               nonfinite: int = 0) -> FleetSums:
    """The fleet group's (default: this rank's cluster's) sums of v and d [n, C], in ONE all-reduce of the 6 numbers
    [count, non-finite count, sum v, sum d, sum v^2, sum d^2]."""
    vd = torch.stack([v, d]).flatten(1).to(torch.float64)  # v and d side by side: every op serves both
    header = torch.tensor([v.numel(), nonfinite], dtype=torch.float64, device=v.device)
    stats = _reduce(torch.cat([header, vd.sum(1), (vd * vd).sum(1)]), ctx, group)
    return FleetSums(count=stats[0], nonfinite=stats[1], s1=stats[2:4], s2=stats[4:6])


def _validate(q: Tensor, value: str, normalization: str) -> None:
    # exploration_terms' checks, less N >= 1: a shard may hold no deciding agent at this env step.
    validate_q(q, value, normalization, min_agents=0)


def distributed_exploration_terms(
    q: Tensor, alpha: float, value: str, normalization: str, ctx: DistributedContext,
    group: dist.ProcessGroup | None = None,
) -> ExplorationTerms:
    """`exploration_terms` of this shard's q [n, C, K] (n >= 0), with 'fleet' standardizing over every shard of
    the fleet group (default: this rank's cluster). 'fleet' is a collective: every rank of the group calls it at
    every decision step, with n = 0 when none of its agents decides. 'agent' and 'none' are purely local."""
    _validate(q, value, normalization)
    n, c, _ = q.shape
    if normalization != "fleet":
        if n == 0:
            empty = q.new_empty(0, c)
            return ExplorationTerms(v=empty, d=empty, v_bar=empty, d_bar=empty, e=empty)
        return exploration_terms(q, alpha, value, normalization)

    nonfinite = ~torch.isfinite(q)
    bad = int(nonfinite.sum())
    if n == 0:  # no deciding agent here, yet a (zero) share of the fleet sums: q.std would warn on [0, C, K]
        v = d = q.new_empty(0, c)
    else:
        v = value_term(q, value)  # exploration_terms' v and d, op for op
        d = q.std(dim=-1, correction=1)
    sums = fleet_sums(v, d, ctx, group, nonfinite=bad)
    if bad:
        where = nonfinite.nonzero()[0].tolist()
        raise ValueError(f"q holds NaN or infinite Q-values (first at agent, candidate, head = {where})")
    if sums.nonfinite > 0:  # raised on every rank of the group, after the collective: nobody is left waiting
        raise ValueError(f"q of another shard (rank != {ctx.rank}) holds {int(sums.nonfinite)} NaN or infinite "
                         "Q-values; see that rank's error")
    # v and d standardized in one pass: their sums broadcast over the stacked [2, n, C].
    v_bar, d_bar = moment_standardize(torch.stack([v, d]), sums.count, sums.s1.view(2, 1, 1), sums.s2.view(2, 1, 1))
    e = v_bar + alpha * d_bar
    return ExplorationTerms(v=v, d=d, v_bar=v_bar, d_bar=d_bar, e=e)


# ---- synchronous data-parallel learning --------------------------------------------------------------------------
def average_gradients(parameters: Iterable[Tensor], ctx: DistributedContext) -> None:
    """Replace each parameter's .grad by its mean over all ranks, in one all-reduce of one flat buffer.

    A None grad is a zero contribution (that rank's loss did not reach the parameter); a parameter whose grad is
    None on every rank keeps None, so an optimizer still skips it. Each parameter carries a presence flag in the
    same buffer, which keeps the buffer layout identical on every rank whatever grads are None.
    """
    params = list(parameters)
    if ctx.world_size == 1 or not params:
        return
    dtype = params[0].dtype
    for p in params[1:]:
        dtype = torch.promote_types(dtype, p.dtype)
    grads = [(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1).to(ctx.device, dtype) for p in params]
    present = torch.tensor([float(p.grad is not None) for p in params], dtype=dtype, device=ctx.device)
    flat = ctx.all_reduce_sum(torch.cat([*grads, present]))
    offset, ranks_with_grad = 0, flat[-len(params):].tolist()
    for p, has_grad in zip(params, ranks_with_grad):
        total, offset = flat[offset:offset + p.numel()], offset + p.numel()
        if has_grad == 0:
            continue
        mean = (total / ctx.world_size).view_as(p).to(p.device, p.dtype)
        if p.grad is None:
            p.grad = mean  # the division made it its own tensor, not a view of the buffer
        else:
            p.grad.copy_(mean)


def synchronize_optimizer_(optimizer: torch.optim.Optimizer, ctx: DistributedContext) -> RemovableHandle:
    """Average the gradients of `optimizer`'s parameters over all ranks right before each of its steps (a step
    pre-hook), so an agent whose update() calls backward() then step() learns data-parallel unchanged."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    return optimizer.register_step_pre_hook(lambda *_: average_gradients(params, ctx))


def broadcast_module_(module: nn.Module, ctx: DistributedContext, src: int = 0) -> None:
    """Overwrite every parameter and buffer of `module` with rank `src`'s: one broadcast per dtype."""
    if ctx.world_size == 1:
        return
    by_dtype: dict[torch.dtype, list[Tensor]] = {}
    for t in module.state_dict().values():  # detached views sharing storage: copy_ writes the module
        by_dtype.setdefault(t.dtype, []).append(t)
    for dtype in sorted(by_dtype, key=str):  # the same order on every rank
        tensors = by_dtype[dtype]
        flat = ctx.broadcast_(torch.cat([t.reshape(-1).to(ctx.device) for t in tensors]), src=src)
        offset = 0
        for t in tensors:
            t.copy_(flat[offset:offset + t.numel()].view_as(t))
            offset += t.numel()
