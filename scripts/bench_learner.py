"""Benchmark of the DSRL-NA learner: gradient steps per second of the earlier update path and of the new ones,
side by side in one process, decision round by decision round, interleaved (so load on a shared machine hits all
paths alike).

One decision round of the fleet = what the trainer does after N agents decided: `gradient_steps` updates (the
paths below all take the same widths, ensemble, batch, gradient_steps and noise_critic_steps from DSRLConfig):

- per_step (the reference): the earlier update (update_path='per_step') on the base as LeRobot's modules run it
  (fast_sampling off) and on PyTorch's own tanh kernel (fast tanh off, agents/networks.py), at its own default
  of 2 distillation steps inside every gradient step (or the --config's):
  Q^A TD, the distillation steps with fresh pairs through the base, actor, temperature (3 x 128 chunks through
  the base per gradient step).
- default: DSRLConfig's defaults with the fast tanh, on the fast-sampling base (policies/fast_sampling.py): the
  reference's schedule (gradient steps, then the distillation once per round on fresh batches), no base call in an
  update: td_bootstrap='refreshed' (a' kept per replay row, refresh_rows of them remade in the collection's base
  call, agents/bootstrap.py) and distill_source='collected' (the distillation on each row's decision's M candidates
  (w, pi_dp(s, w)), which that call computes anyway). The round pays that call's marginal cost, measured in the
  round: time(the call with the refreshed rows (and any pairs made), the refresher's own work included) -
  time(base over the N x M candidates alone), charged as one collection call per round (a fleet whose agents
  decide at different env steps makes more).
- exact: the paper's sampling, distill_source='base' (fresh pairs through the base at every distillation step) and
  td_bootstrap='action_critic' (a' through the base in every gradient step).
- noise_critic (approximation): 4 stored pairs per row plus td_bootstrap='noise_critic' (no base call in a step).
- refreshed (approximation): 4 stored N(0, I) pairs per row (made in the collection's call) plus the kept a'.
- refreshed_fresh: the kept a' with the distillation's fresh pairs through the base.

    .venv/bin/python scripts/bench_learner.py [--base outputs/bases/two_route] [--rounds 40] [--threads 1]
        [--device cuda] [--config configs/dsrl/lift.yaml]   # the paper-sized Lift learner on a GPU

All paths run in one process with the CLI's allocator setting (lerobot_dfx/allocator.py, on unless
LEROBOT_DFX_MALLOC=0): it speeds up both sides, so the ratio measures the code alone.

Prints one `updates/s` line per path and, last, `learner speedup: <x>x` (the default over per_step).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import algorithm_config, base_arguments, make_base  # noqa: E402

from lerobot_dfx.agents.bootstrap import NextChunkRefresher  # noqa: E402
from lerobot_dfx.agents.distillation import collection_call, distillation_pairs  # noqa: E402
from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent  # noqa: E402
from lerobot_dfx.agents.networks import set_fast_layers  # noqa: E402
from lerobot_dfx.allocator import keep_freed_memory  # noqa: E402
from lerobot_dfx.exploration.config import DFExpEnseConfig  # noqa: E402
from lerobot_dfx.policies.finetuned import agent_dims  # noqa: E402
from lerobot_dfx.policies.frozen_base import check_device  # noqa: E402
from lerobot_dfx.rl.buffer import ReplayBuffer  # noqa: E402

EARLIER_NOISE_CRITIC_STEPS = 2  # the CPU default of the update path that per_step keeps (before issue 13)
PATHS = {  # name: (DSRLConfig overrides, the base's fast sampling and the agent's fast tanh)
    "per_step": (dict(update_path="per_step", distill_source="base", td_bootstrap="action_critic"), False),
    "default": (dict(), True),
    "exact": (dict(distill_source="base", td_bootstrap="action_critic"), True),
    "noise_critic": (dict(distill_source="stored", pairs_per_row=4, td_bootstrap="noise_critic"), True),
    "refreshed": (dict(distill_source="stored", pairs_per_row=4, td_bootstrap="refreshed"), True),
    "refreshed_fresh": (dict(distill_source="base", td_bootstrap="refreshed"), True),
}


def filled_buffer(pairs: int, base, dims, rows: int, terminal_fraction: float, generator) -> ReplayBuffer:
    """A replay buffer of synthetic rows (random features, chunks in [-1, 1], sparse rewards), with `pairs`
    distillation pairs per row (paths that draw fresh pairs ignore them)."""
    noise_dim = dims["noise_shape"][0] * dims["noise_shape"][1]
    buffer = ReplayBuffer(rows, dims["obs_dim"], noise_dim, dims["chunk_dim"], distill_pairs=pairs,
                          device=base.device, next_chunks=True)
    for start in range(0, rows, 256):
        n = min(256, rows - start)
        obs = torch.randn(n, dims["obs_dim"], generator=generator).to(base.device)  # the base's pairs need it there
        terminal = torch.rand(n, generator=generator) < terminal_fraction
        buffer.add(obs=obs, noise=torch.randn(n, noise_dim, generator=generator),
                   chunk=torch.rand(n, dims["chunk_dim"], generator=generator) * 2 - 1,
                   reward=(torch.rand(n, generator=generator) < 0.1).float(),
                   next_obs=torch.randn(n, dims["obs_dim"], generator=generator), terminal=terminal,
                   truncated=torch.zeros(n, dtype=torch.bool), executed=torch.full((n,), 4),
                   nsteps=torch.ones(n, dtype=torch.long),
                   **distillation_pairs(base, obs, base.noise_shape, generator, pairs=max(1, pairs)))
    made = torch.arange(rows, device=base.device)  # every row with an a' (td_bootstrap='refreshed'; others ignore it)
    buffer.set_next_chunks(made, torch.rand(rows, dims["chunk_dim"], generator=generator).to(base.device) * 2 - 1, 0)
    return buffer


def make_round(name: str, agent, base, buffer, n_envs: int, m: int, generator, sync):
    """One decision round of path `name` as a function of no arguments returning the seconds it cost."""
    sample = lambda: buffer.sample(agent.cfg.batch_size, generator)  # noqa: E731
    s = torch.randn(n_envs, buffer.data["obs"].shape[1], generator=generator).to(buffer.device)
    noises = torch.randn(n_envs, m, *base.noise_shape, generator=generator).to(buffer.device)
    rows = torch.arange(n_envs, device=buffer.device)

    refresher = NextChunkRefresher(agent, buffer, agent.refresh_rows, generator) if agent.refresh_rows else None

    def collection_cost() -> float:
        """The marginal seconds of this round's N new rows' pairs and the refreshed rows' a' in the collection's
        base call (with the refresher's own work)."""
        t = time.perf_counter()
        base.sample_conditioned(s, noises)  # the collection's call without them
        sync()
        without = time.perf_counter() - t
        t = time.perf_counter()
        collection_call(base, s, noises, rows, agent.pairs_per_row, generator, refresher)  # ... and with them
        sync()
        return time.perf_counter() - t - without

    def one_round() -> float:
        extra = collection_cost() if agent.pairs_per_row or refresher is not None else 0.0
        t = time.perf_counter()
        agent.train_round(sample, base, generator)
        sync()
        return time.perf_counter() - t + extra

    return one_round


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    base_arguments(parser)
    parser.add_argument("--n-envs", type=int, default=4, help="fleet size N: new replay rows per decision round")
    parser.add_argument("--rounds", type=int, default=40, help="timed decision rounds per path")
    parser.add_argument("--terminal-fraction", type=float, default=0.0,
                        help="share of terminal replay rows (their TD target needs no base call); 0 = worst case")
    parser.add_argument("--device", default="cpu", help="torch device of the base, the agents and the buffer")
    parser.add_argument("--reference-noise-critic-steps", type=int, default=None,
                        help="the per_step reference's distillation steps inside every gradient step (default: "
                             "the --config's noise_critic_steps, else 2, the CPU default before issue 13)")
    parser.add_argument("--config", default=None,
                        help="a YAML file whose `algorithm:` section overrides DSRLConfig (e.g. configs/dsrl/lift.yaml)")
    args = parser.parse_args()
    allocator = "glibc thresholds raised" if keep_freed_memory() else "allocator defaults"
    torch.set_num_threads(args.threads)
    check_device(args.device)
    bases = {fast: make_base(args.base, args.steps, fast_sampling=fast) for fast in (False, True)}
    for base, _ in bases.values():
        base.policy.to(args.device)
    base, source = bases[True]
    dims = agent_dims(base)
    cfg = algorithm_config(args.config, DSRLConfig, "dsrl")
    agents = {}
    reference_steps = args.reference_noise_critic_steps
    if reference_steps is None:
        reference_steps = cfg.noise_critic_steps if args.config else EARLIER_NOISE_CRITIC_STEPS
    for name, (overrides, _) in PATHS.items():
        if name == "per_step":
            overrides = {**overrides, "noise_critic_steps": reference_steps}
        torch.manual_seed(0)
        agents[name] = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"],
                                   dataclasses.replace(cfg, **overrides), device=base.device)
        set_fast_layers(agents[name], PATHS[name][1])
    g = torch.Generator().manual_seed(0)
    m = DFExpEnseConfig().spec().m  # candidates per agent of the default exploration
    pairs = max(a.row_pairs(m) for a in agents.values())
    buffer = filled_buffer(pairs, base, dims, 4096, args.terminal_fraction, g)
    sync = torch.cuda.synchronize if base.device.type == "cuda" else (lambda: None)  # time the GPU's work, not its queue
    rounds = {n: make_round(n, a, bases[PATHS[n][1]][0], buffer, args.n_envs, m, g, sync) for n, a in agents.items()}
    default = agents["default"].cfg
    print(f"base: {source}; DDIM {base.num_inference_steps}; agent hidden {cfg.hidden} x {cfg.layers}, "
          f"K={cfg.ensemble_size}; batch {cfg.batch_size}; gradient_steps {cfg.gradient_steps} per round, "
          f"noise_critic_steps {cfg.noise_critic_steps} per round (per_step: {reference_steps} per gradient step); default distill_source {default.distill_source!r}, td_bootstrap "
          f"{default.td_bootstrap!r} ({pairs} pairs per row where stored); fleet {args.n_envs} x {m} candidates; terminal rows {args.terminal_fraction:.0%}; "
          f"torch threads {torch.get_num_threads()}; {allocator}" + (f"; device {base.device}" if base.device.type != "cpu" else "")
          + (f"; algorithm from {args.config}" if args.config else ""))
    for fn in rounds.values():  # warm-up (and the fast base's trace)
        fn()
    spent = dict.fromkeys(rounds, 0.0)
    for _ in range(args.rounds):  # interleaved: one round of each path in turn
        for name, fn in rounds.items():
            spent[name] += fn()
    rate = {n: cfg.gradient_steps * args.rounds / t for n, t in spent.items()}
    notes = {"per_step": "the earlier update: distillation in every step, fresh pairs, LeRobot's U-Net modules, "
                         "PyTorch's tanh",
             "default": f"the default: reference schedule, distill_source {default.distill_source!r}, td_bootstrap "
                        f"{default.td_bootstrap!r}, fast sampling",
             "exact": "paper-exact sampling: reference schedule, fresh pairs through the base, fast sampling",
             "noise_critic": "approximation, not a default: stored pairs, TD bootstrap through Q^W, no base in a step",
             "refreshed": f"approximation: stored pairs, a' kept per row, {cfg.refresh_rows} remade per collection call",
             "refreshed_fresh": "the same a' kept per row, fresh pairs through the base"}
    for name in rounds:
        print(f"{name:>12}: {rate[name]:7.2f} updates/s  ({spent[name] / args.rounds * 1e3:6.1f} ms/round; "
              f"{notes[name]})")
    print(f"fresh-pairs (paper-exact sampling) speedup: {rate['exact'] / rate['per_step']:.2f}x; "
          f"noise_critic (approximation) speedup: {rate['noise_critic'] / rate['per_step']:.2f}x; "
          f"refreshed (approximation) speedup: {rate['refreshed'] / rate['per_step']:.2f}x; "
          f"refreshed with fresh pairs: {rate['refreshed_fresh'] / rate['per_step']:.2f}x")
    print(f"learner speedup: {rate['default'] / rate['per_step']:.2f}x")

if __name__ == "__main__":
    main()
