"""The untrained noise actor (its prior init) against the base fed N(0, I), on the same eval episodes, over several
noise seeds: what a finetune's step-0 stochastic evaluation should read.

    .venv/bin/python scripts/eval_step0_actor.py [--base outputs/bases/two_route] [--task two_route] \
        [--episodes 100] [--n-envs 100] [--seeds 6]

Both policies run the finetune's evaluation (100 episodes, one env per episode, env seed 10000 + the run's seed 0)
with noise seeds 0..S-1: the spread over noise seeds is what one evaluation's draw can read. Prints one line per
policy with the success rate per seed and their mean.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import base_arguments, make_base  # noqa: E402

from lerobot_dfx.agents.config import make_agent  # noqa: E402
from lerobot_dfx.agents.dsrl import DSRLConfig  # noqa: E402
from lerobot_dfx.envs import make_vector_env  # noqa: E402
from lerobot_dfx.policies.finetuned import FinetunedPolicy, agent_dims  # noqa: E402
from lerobot_dfx.rl.rollout import BasePolicy, run_episodes, summarize  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    base_arguments(parser)
    parser.add_argument("--task", default="two_route")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--n-envs", type=int, default=100, help="eval envs (a finetune's default: one per episode)")
    parser.add_argument("--seeds", type=int, default=6, help="noise seeds per policy")
    parser.add_argument("--env-seed", type=int, default=10_000, help="the finetune's eval seed: 10000 + its seed")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    agent = make_agent(DSRLConfig(), agent_dims(base))  # untrained: the prior actor
    venv = make_vector_env(args.task, args.n_envs)
    policies = {"untrained actor (stochastic)": lambda seed: FinetunedPolicy(base, agent, seed=seed),
                "base fed N(0, I)": lambda seed: BasePolicy(base, seed=seed)}
    print(f"base: {source}; task {args.task}; {args.episodes} episodes on {args.n_envs} envs, env seed {args.env_seed}")
    for name, make in policies.items():
        rates = [summarize(run_episodes(make(seed), venv, args.episodes, seed=args.env_seed,
                                        obs_keys=tuple(base.observation_keys)))["success_rate"]
                 for seed in range(args.seeds)]
        print(f"{name:>30}: {' '.join(f'{r:.2f}' for r in rates)}  mean {sum(rates) / len(rates):.3f}")


if __name__ == "__main__":
    main()
