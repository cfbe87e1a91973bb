"""A fleet split over 2 and 4 gloo processes on localhost chooses exactly what one process holding the same
candidates chooses ('fleet', 'agent', 'none', clusters); data-parallel gradient averaging and weight broadcast;
the single-process context and the errors of a misconfigured launch."""

from __future__ import annotations

import os
import socket
from datetime import timedelta
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch import nn

from lerobot_dfx.exploration.fleet import distributed_exploration_terms, fleet_moments, moment_standardize
from lerobot_dfx.exploration.scoring import _standardize, exploration_terms
from lerobot_dfx.rl.distributed import (
    DistributedContext,
    average_gradients,
    broadcast_module_,
    synchronize_optimizer_,
)

C, K, ALPHA, ROUNDS = 3, 5, 0.7, 8
CASES = [("fleet", "min"), ("fleet", "mean"), ("agent", "min"), ("none", "min")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _round(r: int, world: int) -> tuple[torch.Tensor, list[int]]:
    """Round r's whole-fleet q [N, C, K] and each rank's share of its agents (in rank order)."""
    g = torch.Generator().manual_seed(1000 * world + r)
    counts = torch.randint(0, 5, (world,), generator=g).tolist()
    if r == 0:
        counts = [0] * world  # nobody decides at this env step: every rank still takes part
    elif r <= world:
        counts[r - 1] = 0  # each rank in turn holds no deciding agent
    q = torch.randn(sum(counts), C, K, generator=g) * (1 + 4 * torch.rand(1, generator=g)) + 10 * r
    if r == 1:
        q = torch.full_like(q, 2.5)  # an all-equal fleet standardizes to 0
    return q, counts


def _share(q: torch.Tensor, counts: list[int], rank: int) -> torch.Tensor:
    start = sum(counts[:rank])
    return q[start:start + counts[rank]]


def _toy_module(seed: int) -> nn.Module:
    torch.manual_seed(seed)
    module = nn.Linear(4, 3)
    module.unused = nn.Parameter(torch.zeros(2))  # no rank's loss reaches it: grad stays None
    module.rank0_only = nn.Parameter(torch.ones(3))  # only rank 0's loss reaches it
    return module


def _loss(module: nn.Module, rank: int, seed: int) -> torch.Tensor:
    x = torch.randn(6, 4, generator=torch.Generator().manual_seed(seed + rank))
    loss = module(x).pow(2).mean()
    return loss + (module.rank0_only.sum() ** 2 if rank == 0 else 0.0)


def _worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port), OMP_NUM_THREADS="1")
    torch.set_num_threads(1)
    # A timeout turns a collective mismatch into an error instead of a hung test.
    ctx = DistributedContext.from_env(timeout=timedelta(seconds=60))
    res: dict = {}
    for normalization, value in CASES:
        for r in range(ROUNDS):
            q, counts = _round(r, world)
            terms = distributed_exploration_terms(_share(q, counts, rank), ALPHA, value, normalization, ctx)
            res[normalization, value, r] = (terms.e.argmax(dim=-1), terms.e)
    if world % 2 == 0:  # clusters of 2: the default group is reused, the subgroups are created on top of it
        cctx = DistributedContext.from_env(cluster_size=2, timeout=timedelta(seconds=60))
        res["cluster", "ranks"] = cctx.cluster
        for r in range(ROUNDS):
            q, counts = _round(r, world)
            terms = distributed_exploration_terms(_share(q, counts, rank), ALPHA, "min", "fleet", cctx)
            res["cluster", r] = (terms.e.argmax(dim=-1), terms.e)

    # A NaN on the last rank: every rank raises (after the collective), none is left waiting.
    q = torch.randn(2, C, K)
    if rank == world - 1:
        q[1, 0, 2] = float("nan")
    try:
        distributed_exploration_terms(q, ALPHA, "min", "fleet", ctx)
    except ValueError as err:
        res["nan"] = str(err)
    mean, std = fleet_moments(torch.full((rank, C), float(rank)), ctx)  # one-all-reduce moments, n = rank rows
    res["moments"] = (mean.item(), std.item())

    # Data parallel: rank 0's weights everywhere, then mean gradients.
    module = _toy_module(seed=rank)
    broadcast_module_(module, ctx)
    res["weights"] = {k: v.clone() for k, v in module.state_dict().items()}
    _loss(module, rank, seed=10).backward()
    res["local_grads"] = {k: None if p.grad is None else p.grad.clone() for k, p in module.named_parameters()}
    average_gradients(module.parameters(), ctx)
    res["mean_grads"] = {k: None if p.grad is None else p.grad.clone() for k, p in module.named_parameters()}
    optimizer = torch.optim.SGD(module.parameters(), lr=0.1)
    synchronize_optimizer_(optimizer, ctx)
    optimizer.zero_grad(set_to_none=True)
    _loss(module, rank, seed=20).backward()
    res["step_grads"] = {k: None if p.grad is None else p.grad.clone() for k, p in module.named_parameters()}
    optimizer.step()
    res["stepped"] = {k: v.clone() for k, v in module.state_dict().items()}
    ctx.barrier()
    torch.save(res, Path(out) / f"rank{rank}.pt")
    ctx.destroy()


@pytest.fixture(scope="module", params=[2, 4], ids=lambda w: f"world{w}")
def shards(request, tmp_path_factory) -> tuple[int, list[dict]]:
    world = request.param
    out = tmp_path_factory.mktemp(f"world{world}")
    os.environ["OMP_NUM_THREADS"] = "1"
    # fork: the children start from this process's imported torch instead of importing it again (2 slow cores),
    # and from its torch._dynamo, which the first optimizer built in a process imports (~10 s).
    torch.optim.SGD([nn.Parameter(torch.zeros(1))], lr=0.1)
    mp.start_processes(_worker, args=(world, _free_port(), str(out)), nprocs=world, join=True, start_method="fork")
    return world, [torch.load(out / f"rank{r}.pt") for r in range(world)]


def _gathered(results: list[dict], key) -> tuple[torch.Tensor, torch.Tensor]:
    """Every rank's choices and scores, concatenated in rank order: the fleet's [N] and [N, C]."""
    return torch.cat([res[key][0] for res in results]), torch.cat([res[key][1] for res in results])


@pytest.mark.parametrize("normalization,value", CASES)
def test_choices_equal_one_process_on_the_concatenated_candidates(shards, normalization, value):
    world, results = shards
    for r in range(ROUNDS):
        q, _ = _round(r, world)
        chosen, e = _gathered(results, (normalization, value, r))
        one = distributed_exploration_terms(q, ALPHA, value, normalization, DistributedContext())
        assert torch.equal(chosen, one.e.argmax(dim=-1)), f"round {r}"  # bitwise-equal choices
        torch.testing.assert_close(e, one.e, rtol=1e-6, atol=1e-6)
        if len(q):
            ref = exploration_terms(q, ALPHA, value, normalization)
            assert torch.equal(chosen, ref.e.argmax(dim=-1)), f"round {r}"
            torch.testing.assert_close(e, ref.e, rtol=1e-5, atol=1e-5)
            if normalization != "fleet":  # purely local: exploration_terms itself
                assert torch.equal(e, ref.e)
        if r == 1 and normalization != "none":
            assert (e == 0).all()


def test_clusters_are_independent_fleets(shards):
    world, results = shards
    assert [res["cluster", "ranks"] for res in results] == [rank // 2 for rank in range(world)]
    differs = False
    for r in range(ROUNDS):
        q, counts = _round(r, world)
        for cluster in range(world // 2):
            members = results[2 * cluster:2 * cluster + 2]
            chosen, e = _gathered(members, ("cluster", r))
            start = sum(counts[:2 * cluster])
            q_cluster = q[start:start + counts[2 * cluster] + counts[2 * cluster + 1]]
            one = distributed_exploration_terms(q_cluster, ALPHA, "min", "fleet", DistributedContext())
            assert torch.equal(chosen, one.e.argmax(dim=-1)), f"round {r}, cluster {cluster}"
            torch.testing.assert_close(e, one.e, rtol=1e-6, atol=1e-6)
        _, e_world = _gathered(results, ("fleet", "min", r))
        differs |= not torch.allclose(_gathered(results, ("cluster", r))[1], e_world)
    # With one cluster per world (world 2) the cluster fleet is the world fleet; with two it is not.
    assert differs == (world > 2)


def test_a_nan_on_one_shard_raises_on_every_shard(shards):
    world, results = shards
    assert "NaN" in results[-1]["nan"] and "[1, 0, 2]" in results[-1]["nan"]
    assert all("another shard" in res["nan"] for res in results[:-1])


def test_fleet_moments(shards):
    world, results = shards
    x = torch.cat([torch.full((rank, C), float(rank)) for rank in range(world)])
    expected = (x.double().mean().item(), x.double().std(correction=0).item())
    for res in results:
        assert res["moments"] == pytest.approx(expected, rel=1e-12)


def test_broadcast_and_average_gradients(shards):
    world, results = shards
    start = _toy_module(seed=0).state_dict()
    for res in results:
        for k, v in start.items():
            assert torch.equal(res["weights"][k], v)  # everyone starts from rank 0's weights
    for key_local, key_mean in (("local_grads", "mean_grads"), ("step_grads", None)):
        for name in start:
            grads = [res[key_local][name] for res in results]
            if all(g is None for g in grads):
                assert name == "unused" and all(res["mean_grads"][name] is None for res in results)
                continue
            # A None grad is a zero contribution: rank0_only's mean is rank 0's grad / world on every rank.
            mean = sum(g if g is not None else torch.zeros_like(start[name]) for g in grads) / world
            if key_mean:
                for res in results:
                    torch.testing.assert_close(res[key_mean][name], mean)
            else:  # synchronize_optimizer_: the SGD step used the mean gradient, identically on every rank
                before = results[0]["weights"][name]
                for res in results:
                    torch.testing.assert_close(res["stepped"][name], before - 0.1 * mean)
                    assert torch.equal(res["stepped"][name], results[0]["stepped"][name])


# ---- one process ------------------------------------------------------------------------------------------------
def _launch_env(monkeypatch, **env: str) -> None:
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)


def test_single_process_context_has_no_collectives(monkeypatch):
    _launch_env(monkeypatch)
    ctx = DistributedContext.from_env()
    assert (ctx.rank, ctx.world_size, ctx.backend, ctx.is_main, ctx.cluster) == (0, 1, None, True, 0)
    assert not dist.is_initialized()
    t = torch.arange(3.0)
    assert ctx.all_reduce_sum(t) is t and ctx.broadcast_(t) is t and torch.equal(t, torch.arange(3.0))
    ctx.barrier()
    module = _toy_module(seed=0)
    _loss(module, 0, seed=0).backward()
    grad = module.weight.grad.clone()
    average_gradients(module.parameters(), ctx)
    broadcast_module_(module, ctx)
    assert torch.equal(module.weight.grad, grad)
    ctx.destroy()


def test_cluster_size_must_divide_the_world(monkeypatch):
    _launch_env(monkeypatch, WORLD_SIZE="4", RANK="0", MASTER_ADDR="127.0.0.1", MASTER_PORT="1")
    for bad in (3, 0, 8):
        with pytest.raises(ValueError, match="divide the world size 4"):
            DistributedContext.from_env(cluster_size=bad)
    assert not dist.is_initialized()


def test_a_launch_without_rendezvous_names_the_env_vars(monkeypatch):
    _launch_env(monkeypatch, WORLD_SIZE="2", RANK="1")
    with pytest.raises(RuntimeError, match="MASTER_ADDR, MASTER_PORT not set.*torchrun"):
        DistributedContext.from_env()
    _launch_env(monkeypatch, WORLD_SIZE="2", RANK="0", MASTER_ADDR="127.0.0.1", MASTER_PORT="1")
    with pytest.raises(ValueError, match="nccl backend needs a CUDA device"):
        DistributedContext.from_env(backend="nccl")


def test_validation_allows_zero_agents_only():
    ctx = DistributedContext()
    for normalization in ("fleet", "agent", "none"):
        terms = distributed_exploration_terms(torch.empty(0, C, K), ALPHA, "min", normalization, ctx)
        assert terms.e.shape == (0, C)
    bad_shapes = ((torch.randn(2, 3), "must be"), (torch.randn(2, 0, K), "C >= 1"), (torch.randn(2, C, 1), "K >= 2"))
    for q, match in bad_shapes:
        with pytest.raises(ValueError, match=match):
            distributed_exploration_terms(q, ALPHA, "min", "fleet", ctx)
    with pytest.raises(ValueError, match="value must be"):
        distributed_exploration_terms(torch.randn(2, C, K), ALPHA, "max", "fleet", ctx)
    with pytest.raises(ValueError, match="normalization must be"):
        distributed_exploration_terms(torch.randn(2, C, K), ALPHA, "min", "world", ctx)
    q = torch.randn(2, C, K)
    q[0, 1, 0] = float("inf")
    with pytest.raises(ValueError, match=r"\[0, 1, 0\]"):
        distributed_exploration_terms(q, ALPHA, "min", "fleet", ctx)


@pytest.mark.parametrize("offset,scale", [(0.0, 1.0), (100.0, 0.01), (-3.0, 50.0)])
def test_moment_formula_agrees_with_exploration_standardize(offset, scale):
    x = torch.randn(7, C, generator=torch.Generator().manual_seed(0)) * scale + offset
    x64 = x.double()
    got = moment_standardize(x, x.numel(), x64.sum(), (x64 * x64).sum())
    assert got.dtype == x.dtype
    # float64 sums: as accurate as a float64 two-pass standardization, up to the float32 rounding of the result;
    torch.testing.assert_close(got, _standardize(x64, (0, 1)).float(), rtol=1e-6, atol=1e-6)
    # exploration._standardize works in float32: it agrees up to float32's rounding of x - avg(x), relative to std.
    rounding = 4e-6 * (1 + abs(offset) / scale)
    torch.testing.assert_close(got, _standardize(x, (0, 1)), rtol=0, atol=rounding)
    same = torch.full((40, C), 0.1)  # all equal (and an inexact sum of squares): 0, not NaN
    s64 = same.double()
    assert (moment_standardize(same, same.numel(), s64.sum(), (s64 * s64).sum()) == 0).all()
