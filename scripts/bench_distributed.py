"""Benchmark of the per-decision communication cost of a fleet split over processes (gloo, localhost), measured
side by side in one run for world sizes 1, 2 and 4:

1. one decision round of `distributed_exploration_terms` ('fleet': one all-reduce of 6 float64 numbers) of a
   shard of `--agents-per-shard` agents (M candidates, K heads), next to the single-process `exploration_terms` of
   the same shard and of the whole fleet (world x agents-per-shard agents in one process), and a bare all-reduce
   of the same 6 numbers (the communication floor);
2. one `average_gradients` (one all-reduce of one flat buffer) of every trainable parameter of the default DSRL-NA
   agent (DSRLConfig(), built-in task dims: ~0.79M floats), and of its critic Q^A alone (what one optimizer's
   step pre-hook reduces).

Each rank times its rounds after a barrier; the table reports the slowest rank's mean per round.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_distributed.py [--rounds 2000] [--grad-rounds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import tempfile
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.exploration.fleet import distributed_exploration_terms
from lerobot_dfx.exploration.scoring import exploration_terms
from lerobot_dfx.rl.distributed import DistributedContext, average_gradients


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _per_round_us(fn, rounds: int, ctx: DistributedContext) -> float:
    for _ in range(max(1, rounds // 10)):  # warm-up: first collectives set up gloo's pairs
        fn()
    ctx.barrier()
    start = time.perf_counter()
    for _ in range(rounds):
        fn()
    return (time.perf_counter() - start) / rounds * 1e6


def _worker(rank: int, world: int, port: int, args: argparse.Namespace, agent: DSRLNAAgent, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port), OMP_NUM_THREADS="1")
    torch.set_num_threads(1)
    ctx = DistributedContext.from_env()
    g = torch.Generator().manual_seed(rank)
    n, m, k, alpha = args.agents_per_shard, args.m, args.k, 0.5
    q = torch.randn(n, m, k, generator=g)
    q_fleet = torch.randn(world * n, m, k, generator=g)
    stats = torch.zeros(6, dtype=torch.float64)
    rounds = args.rounds
    times = {
        "shard_local": _per_round_us(lambda: exploration_terms(q, alpha), rounds, ctx),
        "fleet_single": _per_round_us(lambda: exploration_terms(q_fleet, alpha), rounds, ctx),
        "distributed": _per_round_us(lambda: distributed_exploration_terms(q, alpha, "min", "fleet", ctx), rounds, ctx),
        "all_reduce": _per_round_us(lambda: ctx.all_reduce_sum(stats), rounds, ctx),
    }
    for name, module in (("grads_agent", agent), ("grads_q_action", agent.q_action)):
        params = [p for p in module.parameters() if p.requires_grad]
        for p in params:
            p.grad = torch.randn(p.shape, generator=g)
        times[name] = _per_round_us(lambda: average_gradients(params, ctx), args.grad_rounds, ctx)
    (Path(out) / f"rank{rank}.json").write_text(json.dumps(times))  # JSON: nothing here is ever unpickled
    ctx.destroy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2000, help="decision rounds timed per world size")
    parser.add_argument("--grad-rounds", type=int, default=20, help="average_gradients calls timed per world size")
    parser.add_argument("--worlds", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--agents-per-shard", type=int, default=4)
    parser.add_argument("--m", type=int, default=3, help="candidates per agent M")
    parser.add_argument("--k", type=int, default=10, help="critic heads K")
    args = parser.parse_args()

    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    # Built here, before the fork: its Adam optimizers import torch._dynamo (seconds on 2 cores), once.
    agent = DSRLNAAgent(obs_dim=16, noise_shape=(8, 2), chunk_dim=8, cfg=DSRLConfig())
    sizes = {name: sum(p.numel() for p in params if p.requires_grad)
             for name, params in (("agent", agent.parameters()), ("q_action", agent.q_action.parameters()))}

    rows = []
    for world in args.worlds:
        with tempfile.TemporaryDirectory() as out:
            # fork: the ranks start from this process's imported torch instead of importing it again.
            mp.start_processes(_worker, args=(world, _free_port(), args, agent, out), nprocs=world, join=True,
                               start_method="fork")
            per_rank = [json.loads((Path(out) / f"rank{r}.json").read_text()) for r in range(world)]
        rows.append((world, {key: max(t[key] for t in per_rank) for key in per_rank[0]}))

    n, m, k = args.agents_per_shard, args.m, args.k
    print(f"per decision round, {n} agents per shard, M={m}, K={k}, {args.rounds} rounds "
          f"(us; slowest rank's mean; {os.cpu_count()} CPU cores)")
    print(f"{'world':>5} {'fleet N':>7} {'1-proc shard':>12} {'1-proc fleet':>12} {'distributed':>11} "
          f"{'dist/fleet':>10} {'allreduce6':>10}")
    for world, t in rows:
        print(f"{world:>5} {world * n:>7} {t['shard_local']:>12.1f} {t['fleet_single']:>12.1f} "
              f"{t['distributed']:>11.1f} {t['distributed'] / t['fleet_single']:>10.2f} {t['all_reduce']:>10.1f}")
    print(f"\naverage_gradients, {args.grad_rounds} calls (ms; slowest rank's mean)")
    print(f"{'world':>5} {'agent ' + str(sizes['agent']):>16} {'q_action ' + str(sizes['q_action']):>18}")
    for world, t in rows:
        print(f"{world:>5} {t['grads_agent'] / 1e3:>16.2f} {t['grads_q_action'] / 1e3:>18.2f}")


if __name__ == "__main__":
    main()
