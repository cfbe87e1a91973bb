"""A fleet split over several processes with torch.distributed (one process, a "shard", per `torchrun` rank, each
holding some of the N agents): the process group, data-parallel learning, and the plumbing that lets a run fail
or resume cleanly when a shard dies. DF-ExpEnse's fleet normalization over the shards is in
`lerobot_dfx.exploration.fleet`.

Learning (`average_gradients`, `broadcast_module_`) always spans the whole world: one shared agent. With
`cluster_size` c, ranks [0..c-1], [c..2c-1], ... each form a subgroup (`DistributedContext.cluster_group`) that the
fleet statistics are reduced within, so each cluster is a fleet of its own.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from lerobot_dfx.errors import ConfigError, DfxError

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


# ---- a finetune run on a fleet of shards: agreeing, sharing the learner, failing cleanly -------------------------
def share_learner_(agent: nn.Module, ctx: DistributedContext) -> None:
    """Synchronous data-parallel learning: every shard starts from rank 0's agent, and every optimizer of the agent
    averages its gradients over the shards before it steps."""
    broadcast_module_(agent, ctx)
    for optimizer in (v for v in vars(agent).values() if isinstance(v, torch.optim.Optimizer)):
        synchronize_optimizer_(optimizer, ctx)


def agreed(ctx, ok: bool, what: str) -> None:
    """Every shard learns whether all shards passed a check, so none waits for a shard that gave up."""
    flags = ctx.all_reduce_sum(torch.tensor([float(ok)], dtype=torch.float64, device=ctx.device))
    if ok and int(flags.item()) < ctx.world_size:
        raise ConfigError(f"rank {ctx.rank}: another shard failed {what}; see rank 0's error")


def stop_cleanly_on_sigterm(ctx) -> None:
    """torchrun stops the surviving shards with SIGTERM when one dies: say so, instead of dying silently."""
    import signal

    def handler(signum, frame):
        raise FleetError(f"rank {ctx.rank} of {ctx.world_size} was stopped by its launcher (SIGTERM), as torchrun does "
                         "when another shard died (its 'Root Cause' names it); rerun the same command with "
                         "--resume=true to continue from the last checkpoints (torchrun --max-restarts=N does this)")

    signal.signal(signal.SIGTERM, handler)


def fleet_lost(ctx, err: Exception, steps: int, ckpt_dir: Path) -> Exception:
    """The error a shard raises when a collective fails: another shard died (or the network went)."""
    from lerobot_dfx.rl.checkpoint import has_checkpoint
    where = f"its checkpoints are in {ckpt_dir / 'checkpoints'}" if has_checkpoint(ckpt_dir) else "it has no checkpoint yet"
    return FleetError(f"rank {ctx.rank} of {ctx.world_size} lost the fleet at {steps} env steps (another shard died "
                      f"or cannot be reached: {err}); {where}: rerun the same command with --resume=true "
                      "(torchrun --max-restarts=N does this itself)")
