"""Benchmark of an evaluation on subprocess envs (RoboMimic Lift): the envs left to decide on their own against the
envs deciding together (lerobot_dfx.rl.rollout, `decide_together`), side by side in one process, in turn.

    .venv/bin/python scripts/bench_eval_together.py [--base docs/results/lift_compare/base] [--task robomimic_lift] \
        [--episodes 100] [--n-envs 10] [--steps 8] [--mode deterministic]

The policy is the untrained DSRL-NA actor (its prior) with the Lift CPU config's actor, as at a finetune's step 0,
where success is lowest and episodes longest: the costliest evaluation of a run. Each side runs the same episodes
(env seeds 10000 + i on the same 10 envs); in the deterministic mode both sides must give the same episodes, which
the script checks. Prints each side's seconds, base calls, rows per call and success, then
`evaluation speedup: <x>x`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import make_base  # noqa: E402

from lerobot_dfx.agents.config import make_agent  # noqa: E402
from lerobot_dfx.agents.dsrl import DSRLConfig  # noqa: E402
from lerobot_dfx.allocator import keep_freed_memory  # noqa: E402
from lerobot_dfx.envs import make_vector_env  # noqa: E402
from lerobot_dfx.policies.finetuned import FinetunedPolicy, agent_dims  # noqa: E402
from lerobot_dfx.rl.rollout import run_episodes, summarize  # noqa: E402

LIFT_ACTOR = dict(hidden=128, layers=3, action_magnitude=1.5, init_temperature=0.01)  # configs/dsrl/lift_cpu.yaml


class CountingPolicy:
    """The policy, with the rows of each of its calls counted."""

    def __init__(self, policy):
        self.policy, self.n_obs_steps, self.rows, self.seconds = policy, policy.n_obs_steps, [], 0.0

    def act(self, observation):
        self.rows.append(next(iter(observation.values())).shape[0])
        t = time.perf_counter()
        chunks = self.policy.act(observation)
        self.seconds += time.perf_counter() - t
        return chunks


def one_side(base, agent, venv, args, together: bool) -> tuple[float, CountingPolicy, list]:
    policy = CountingPolicy(FinetunedPolicy(base, agent, seed=0, mode=args.mode))
    t = time.perf_counter()
    results = run_episodes(policy, venv, args.episodes, seed=10_000, obs_keys=tuple(base.observation_keys),
                           decide_together=together)
    return time.perf_counter() - t, policy, results


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--task", default="robomimic_lift")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--n-envs", type=int, default=10, help="eval envs (the Lift CPU config's eval_n_envs)")
    parser.add_argument("--steps", type=int, default=8, help="DDIM steps (the Lift CPU config's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the Lift CPU config's)")
    parser.add_argument("--mode", default="stochastic", choices=["deterministic", "stochastic"])
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    agent = make_agent(DSRLConfig(**LIFT_ACTOR), agent_dims(base))
    venv = make_vector_env(args.task, args.n_envs)
    print(f"base: {source}; task {args.task}; DDIM {base.num_inference_steps}; {args.episodes} episodes on "
          f"{args.n_envs} envs, {args.mode}; torch threads {torch.get_num_threads()}")
    run_episodes(FinetunedPolicy(base, agent, mode=args.mode), venv, args.n_envs, seed=0,
                 obs_keys=tuple(base.observation_keys))  # warm-up: the envs' first steps and the base's trace
    sides = {}
    for name, together in (("on their own", False), ("together", True)):
        seconds, policy, results = one_side(base, agent, venv, args, together)
        sides[name] = (seconds, results)
        ev = summarize(results)
        print(f"{name:>12}: {seconds:7.1f} s ({policy.seconds:.1f} s in the policy), {len(policy.rows)} base calls of "
              f"{sum(policy.rows) / len(policy.rows):.1f} rows on average, success {ev['success_rate']:.2f}, mean length {ev['length_mean']:.0f} steps")
    venv.close()
    if args.mode == "deterministic":
        same = [sorted(r, key=lambda e: e.env_index) for _, r in sides.values()]
        print(f"the same episodes on both sides: {same[0] == same[1]}")
    print(f"evaluation speedup: {sides['on their own'][0] / sides['together'][0]:.2f}x")


if __name__ == "__main__":
    main()
