"""Benchmark of DSRL-NA + DF-ExpEnse, measured side by side in one run:

1. per-decision collection compute of `dfexpense` (M=3, p=1, K=10: N x M candidates through the base in one call,
   scored by the ensemble in one call) over `vanilla` (one actor sample per agent), fleet of N agents;
2. gradient steps per second of the batched K-head critic ensemble over the same networks evaluated head by head
   in a Python loop (the critic's TD step alone, and the whole agent update including the frozen base).

    .venv/bin/python scripts/bench_dsrl.py [--base outputs/bases/two_route] [--n-envs 4] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import make_base, time_it  # noqa: E402

from lerobot_dfx.agents.dsrl import (
    DSRLConfig,  # noqa: E402
    DSRLNAAgent,  # noqa: E402
)
from lerobot_dfx.allocator import keep_freed_memory  # noqa: E402
from lerobot_dfx.envs import make_env, make_vector_env  # noqa: E402
from lerobot_dfx.exploration.config import make_exploration  # noqa: E402
from lerobot_dfx.policies.finetuned import agent_dims  # noqa: E402
from lerobot_dfx.rl.collector import FleetCollector  # noqa: E402


class LoopEnsemble(nn.Module):
    """The same K heads as separate nn.Sequential modules, evaluated one after the other."""

    def __init__(self, ensemble):
        super().__init__()
        self.heads = nn.ModuleList([ensemble.head(k) for k in range(ensemble.k)])

    def forward(self, x, heads=None):  # heads: the ensemble's signature (the TD target computes its pair alone)
        chosen = self.heads if heads is None else [self.heads[int(k)] for k in heads]
        return torch.cat([h(x) for h in chosen], dim=-1)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="outputs/bases/two_route")
    parser.add_argument("--steps", type=int, default=4, help="DDIM steps (the finetune default is 4)")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (finetune's default is 1)")
    args = parser.parse_args()
    keep_freed_memory()  # as the CLI does (lerobot_dfx/allocator.py); LEROBOT_DFX_MALLOC=0 leaves glibc's defaults
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    cfg = DSRLConfig()
    dims = agent_dims(base)
    agent = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)
    print(f"base: {source}; DDIM {base.num_inference_steps}; agent hidden {cfg.hidden} x {cfg.layers}, K={cfg.ensemble_size}; "
          f"batch {cfg.batch_size}; torch threads {torch.get_num_threads()}")

    # 1. collection compute per decision of the whole fleet
    per_decision = {}
    for preset in ("vanilla", "dfexpense"):
        venv = make_vector_env("two_route", args.n_envs)
        collector = FleetCollector(venv, base, agent, make_exploration(preset), seed=0)
        collector.reset()
        everyone = np.arange(args.n_envs)
        per_decision[preset] = time_it(lambda: collector.decide(everyone), args.repeats)
        venv.close()
    ratio = per_decision["dfexpense"] / per_decision["vanilla"]
    print(f"per-decision collection compute, fleet of {args.n_envs}: vanilla {per_decision['vanilla'] * 1e3:.1f} ms, "
          f"dfexpense {per_decision['dfexpense'] * 1e3:.1f} ms -> ratio {ratio:.2f}x (aim <= 1.25x)")

    # 1b. the cost of fleet normalization over all N x M candidates when episodes end mid-chunk (time limits of
    # 5-8 steps): out of step, every agent scores its candidates whenever any decides ('fleet') vs only the deciding
    # agents ('agent', isolated); in step (finetune's default), the ended agents wait and the fleet decides
    # together, over the same env steps (the env steps count the fleet's slots, held ones included).
    rates = {}
    for name, preset, in_step in (("dfexpense_isolated", "dfexpense_isolated", False),
                                  ("dfexpense", "dfexpense", False), ("dfexpense in step", "dfexpense", True)):
        limits = [5 + (i % 4) for i in range(args.n_envs)]
        venv = gym.vector.SyncVectorEnv([lambda t=t: make_env("two_route", max_episode_steps=t) for t in limits],
                                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        collector = FleetCollector(venv, base, agent, make_exploration(preset), seed=0, in_step=in_step)
        collector.reset()
        steps = 20 * args.repeats
        rates[name] = args.n_envs / time_it(collector.step, steps)
        stats = collector.stats.snapshot()
        print(f"  {name}: {rates[name]:.0f} env steps/s, mean normalization set {stats['norm_set_mean']:.1f} "
              f"candidates, {stats['decisions'] / stats['env_steps']:.2f} decisions per env step, "
              f"held {stats['held_fraction']:.0%}")
        venv.close()
    print(f"collection env steps/s with out-of-step agents, fleet-wide N x M scoring vs deciding agents only: "
          f"{rates['dfexpense'] / rates['dfexpense_isolated']:.2f}x; in step vs fleet-wide out of step: "
          f"{rates['dfexpense in step'] / rates['dfexpense']:.2f}x")

    # 2. gradient steps: batched ensemble vs a Python loop over the same heads
    b = cfg.batch_size
    x = torch.randn(b, dims["obs_dim"] + dims["chunk_dim"])
    y = torch.randn(b, 1)
    loop = LoopEnsemble(agent.q_action)
    rates = {}
    for name, net in (("batched", agent.q_action), ("loop", loop)):
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)

        def critic_step(net=net, opt=opt):
            loss = (net(x) - y).pow(2).mean(0).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        rates[name] = 1.0 / time_it(critic_step, args.repeats * 3)
    print(f"critic gradient steps/s (K={cfg.ensemble_size}, batch {b}): batched {rates['batched']:.0f}, "
          f"head-by-head loop {rates['loop']:.0f} -> {rates['batched'] / rates['loop']:.2f}x (aim >= 3x)")

    batch = {"obs": torch.randn(b, dims["obs_dim"]), "chunk": torch.randn(b, dims["chunk_dim"]),
             "reward": torch.zeros(b), "next_obs": torch.randn(b, dims["obs_dim"]),
             "terminal": torch.zeros(b, dtype=torch.bool)}
    full = {}
    for name in ("batched", "loop"):
        a = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)
        if name == "loop":
            a.q_action_target = LoopEnsemble(a.q_action_target).requires_grad_(False)
            a.q_action, a.q_noise = LoopEnsemble(a.q_action), LoopEnsemble(a.q_noise)
            a.q_action_optim = torch.optim.Adam(a.q_action.parameters(), lr=cfg.lr)
            a.q_noise_optim = torch.optim.Adam(a.q_noise.parameters(), lr=cfg.lr)
        full[name] = 1.0 / time_it(lambda a=a: a.update(batch, base), max(3, args.repeats // 5))
    print(f"full agent updates/s incl. the frozen base's sampling: batched {full['batched']:.2f}, "
          f"loop {full['loop']:.2f} -> {full['batched'] / full['loop']:.2f}x")


if __name__ == "__main__":
    main()
