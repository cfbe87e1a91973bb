"""Benchmark of a finetune's evaluation: both policy modes over the same episodes, on the former 10 eval envs and on
the default's one env per episode (FinetuneConfig.eval_envs, eval_n_envs=0), side by side in one process, the two
layouts in turn, round by round.

    .venv/bin/python scripts/bench_eval.py [--base outputs/bases/two_route] [--episodes 100] [--rounds 3]

The policy is the untrained DSRL-NA actor (its prior: the base fed noise with N(0, I)'s variance), both modes, as
the main job's first evaluation runs it. With 10 envs each env runs a tenth of the episodes back to back; their
episodes end at different steps, so the envs ask for chunks at different steps and nearly every env step makes
a small base call. With one env per episode every episode starts at once and the envs decide together. Prints the
seconds per evaluation (both modes) and the success rates of each layout, then `evaluation speedup: <x>x`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import base_arguments, make_base  # noqa: E402

from lerobot_dfx.agents.config import make_agent  # noqa: E402
from lerobot_dfx.agents.dsrl import DSRLConfig  # noqa: E402
from lerobot_dfx.allocator import keep_freed_memory  # noqa: E402
from lerobot_dfx.commands.finetune import FinetuneConfig  # noqa: E402
from lerobot_dfx.config_types import POLICY_MODES  # noqa: E402
from lerobot_dfx.envs import make_vector_env  # noqa: E402
from lerobot_dfx.policies.finetuned import FinetunedPolicy, agent_dims  # noqa: E402
from lerobot_dfx.rl.trainer import evaluate_policy  # noqa: E402

FORMER_EVAL_ENVS = 10  # FinetuneConfig's eval_n_envs before the one-env-per-episode default


def evaluate_both_modes(base, agent, venv, episodes: int) -> tuple[float, list[float]]:
    """Seconds for one evaluation of every mode (the finetune's eval seed) and each mode's success rate."""
    t, rates = time.perf_counter(), []
    for mode in POLICY_MODES:
        policy = FinetunedPolicy(base, agent, seed=0, mode=mode)
        rates.append(evaluate_policy(policy, venv, episodes, seed=10_000)["success_rate"])
    return time.perf_counter() - t, rates


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    base_arguments(parser)
    parser.add_argument("--episodes", type=int, default=100, help="episodes per mode (the finetune default)")
    parser.add_argument("--rounds", type=int, default=3, help="timed evaluations per layout")
    args = parser.parse_args()
    keep_freed_memory()  # as the CLI does (lerobot_dfx/allocator.py)
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    agent = make_agent(DSRLConfig(), agent_dims(base))  # untrained: the prior actor
    default_envs = FinetuneConfig(eval_episodes=args.episodes).eval_envs()
    layouts = {"former": FORMER_EVAL_ENVS, "default": default_envs}
    venvs = {name: make_vector_env("two_route", n) for name, n in layouts.items()}
    print(f"base: {source}; DDIM {base.num_inference_steps}; {args.episodes} episodes per mode, modes "
          f"{', '.join(POLICY_MODES)}; torch threads {torch.get_num_threads()}")
    for venv in venvs.values():  # warm-up (and the fast base's trace)
        evaluate_both_modes(base, agent, venv, min(args.episodes, 20))
    spent, rates = dict.fromkeys(layouts, 0.0), {name: [] for name in layouts}
    for _ in range(args.rounds):
        for name, venv in venvs.items():
            seconds, rate = evaluate_both_modes(base, agent, venv, args.episodes)
            spent[name] += seconds
            rates[name].append(rate)
    for name, n in layouts.items():
        print(f"{name:>8}: {n:3d} eval envs, {spent[name] / args.rounds:6.2f} s per evaluation of both modes; "
              f"success (stochastic, deterministic) per round {rates[name]}")
    print(f"evaluation speedup: {spent['former'] / spent['default']:.2f}x")


if __name__ == "__main__":
    main()
