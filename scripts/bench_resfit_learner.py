"""Benchmark of the ResFiT learner: a fleet round's updates with the base chunks drawn in every update
(base_chunks='fresh') and stored per replay row (base_chunks='stored'), side by side in one process, round by round,
interleaved (so load on a shared machine hits both alike).

One decision round of the fleet = N new replay rows and then `gradient_steps` updates (the config's; Lift's CPU
config: 16 updates of 256 rows, half of them demo rows). 'fresh' sends the batch's s' and s through the base in
every update (2 x 256 chunks). 'stored' reads a_base(s) and a_base(s') from the rows; it pays instead their
marginal cost in the collection's base call of the round: the N new rows' a_base(s) and N rows' a_base(s'),
measured as time(the fleet's call with them, the refresher's own work included) - time(the call over the N x M
candidates alone).

    .venv/bin/python scripts/bench_resfit_learner.py [--base docs/results/lift_compare/base --steps 8]
        [--config configs/resfit/lift_cpu.yaml] [--rounds 6]

Prints one `s/round` line per side and, last, `resfit learner speedup: <x>x` (stored over fresh).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import algorithm_config, make_base  # noqa: E402

from lerobot_dfx.agents.bootstrap import NextChunkRefresher  # noqa: E402
from lerobot_dfx.agents.distillation import collection_call  # noqa: E402
from lerobot_dfx.agents.resfit import ResFiTAgent, ResFiTConfig  # noqa: E402
from lerobot_dfx.policies.finetuned import agent_dims  # noqa: E402
from lerobot_dfx.rl.buffer import ReplayBuffer  # noqa: E402
from lerobot_dfx.rl.offline import with_base_chunks  # noqa: E402
from lerobot_dfx.rl.trainer import sample_batch  # noqa: E402


def synthetic_rows(n: int, dims: dict, generator) -> dict[str, torch.Tensor]:
    """n replay rows of random features, chunks in [-1, 1] and sparse rewards."""
    noise_dim = dims["noise_shape"][0] * dims["noise_shape"][1]
    return {"obs": torch.randn(n, dims["obs_dim"], generator=generator),
            "noise": torch.zeros(n, noise_dim), "chunk": torch.rand(n, dims["chunk_dim"], generator=generator) * 2 - 1,
            "reward": (torch.rand(n, generator=generator) < 0.1).float(),
            "next_obs": torch.randn(n, dims["obs_dim"], generator=generator),
            "terminal": torch.zeros(n, dtype=torch.bool), "truncated": torch.zeros(n, dtype=torch.bool),
            "executed": torch.full((n,), 4), "nsteps": torch.ones(n, dtype=torch.long)}


def filled(rows: int, dims: dict, base, stored: bool, generator) -> ReplayBuffer:
    """A buffer of `rows` synthetic rows laid out as the trainer lays it out for `stored`, every row complete."""
    noise_dim = dims["noise_shape"][0] * dims["noise_shape"][1]
    buffer = ReplayBuffer(rows + 10_000, dims["obs_dim"], noise_dim, dims["chunk_dim"], distill_pairs=int(stored),
                          next_chunks=stored)
    made = synthetic_rows(rows, dims, generator)
    if stored:
        made = with_base_chunks(made, base, generator)
    buffer.add(**made)
    if stored:
        buffer.set_next_chunks(torch.arange(rows), made["next_chunk"], made=0)
    return buffer


def make_round(cfg: ResFiTConfig, dims: dict, base, n_envs: int, m: int, generator):
    """One decision round of one side as a function of no arguments returning the seconds it cost."""
    stored = cfg.base_chunks == "stored"
    agent = ResFiTAgent(dims["obs_dim"], dims["noise_shape"], dims["chunk_dim"], cfg)
    online, offline = (filled(2000, dims, base, stored, generator) for _ in range(2))
    refresher = NextChunkRefresher(agent, online, agent.refresh_rows, generator) if stored else None
    s = torch.randn(n_envs, dims["obs_dim"], generator=generator)
    noises = torch.randn(n_envs, m, *base.noise_shape, generator=generator)
    deciding = torch.arange(n_envs)

    def collection_cost() -> float:
        """The marginal seconds of the round's new rows' a_base(s) and the last round's rows' a_base(s') in the
        collection's base call; the new rows then enter the buffer (their a_base(s') comes in the next round)."""
        t = time.perf_counter()
        base.sample_conditioned(s, noises)
        without = time.perf_counter() - t
        t = time.perf_counter()
        _, pairs = collection_call(base, s, noises, deciding, agent.pairs_per_row, generator, refresher)
        cost = time.perf_counter() - t - without
        online.add(**synthetic_rows(n_envs, dims, generator), **pairs)
        return cost

    def one_round() -> float:
        extra = collection_cost() if stored else 0.0
        t = time.perf_counter()
        for _ in range(cfg.gradient_steps):
            agent.update(sample_batch(online, offline, cfg, generator), base, generator)
        return time.perf_counter() - t + extra

    return one_round


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--steps", type=int, default=8, help="DDIM steps (the Lift configs' 8)")
    parser.add_argument("--config", default="configs/resfit/lift_cpu.yaml")
    parser.add_argument("--n-envs", type=int, default=4, help="fleet size N: new replay rows per decision round")
    parser.add_argument("--candidates", type=int, default=3, help="M candidates per agent (DF-ExpEnse's default)")
    parser.add_argument("--rounds", type=int, default=6, help="timed decision rounds per side")
    args = parser.parse_args()
    torch.set_num_threads(1)
    base, source = make_base(args.base, args.steps)
    dims = agent_dims(base)
    cfg = algorithm_config(args.config, ResFiTConfig, "resfit")
    generator = torch.Generator().manual_seed(0)
    sides = {name: make_round(dataclasses.replace(cfg, base_chunks=name), dims, base, args.n_envs, args.candidates,
                              generator) for name in ("fresh", "stored")}
    times = {name: [] for name in sides}
    for name, one_round in sides.items():  # warm-up: traces and allocator
        one_round()
    for _ in range(args.rounds):
        for name, one_round in sides.items():
            times[name].append(one_round())
    print(f"base: {source}; DDIM {args.steps}; {cfg.gradient_steps} updates of {cfg.batch_size} rows per round "
          f"(offline fraction {cfg.offline_fraction}), N = {args.n_envs}, M = {args.candidates}; torch threads 1")
    median = {name: sorted(t)[len(t) // 2] for name, t in times.items()}
    for name, t in median.items():
        print(f"{name:>7}: {t:8.3f} s/round (median of {args.rounds})")
    print(f"resfit learner speedup: {median['fresh'] / median['stored']:.2f}x")


if __name__ == "__main__":
    main()
