"""Env steps/s of every registered task: one env, and a fleet of 4 as `lerobot-dfx finetune` builds it.

    MUJOCO_GL=osmesa .venv/bin/python scripts/bench_envs.py [--seconds 5] [--tasks two_route hopper ...]

Random actions; auto-reset at episode ends. The fleet column counts env steps summed over the 4 agents (the unit of
our budgets). Heavy tasks (robosuite) run the fleet in subprocesses (AsyncVectorEnv), the rest in-process.
Prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "osmesa")


def single_env_rate(task: str, seconds: float) -> float:
    from lerobot_dfx.envs import make_env

    env = make_env(task)
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(5):  # warm-up
        env.step(env.action_space.sample())
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def fleet_rate(task: str, n_envs: int, seconds: float) -> tuple[float, str]:
    from lerobot_dfx.envs import make_vector_env

    venv = make_vector_env(task, n_envs)
    venv.action_space.seed(0)
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(venv.action_space.sample())
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(venv.action_space.sample())
        steps += n_envs
    rate = steps / (time.perf_counter() - t0)
    kind = type(venv).__name__
    venv.close()
    return rate, kind


def main():
    from lerobot_dfx.envs import TASKS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="timed seconds per measurement")
    parser.add_argument("--fleet", type=int, default=4)
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    print(f"| task | family | single env (steps/s) | fleet of {args.fleet} (env steps/s) | fleet / single | vector env |")
    print("|---|---|---:|---:|---:|---|")
    for task in args.tasks:
        single = single_env_rate(task, args.seconds)
        fleet, kind = fleet_rate(task, args.fleet, args.seconds)
        print(f"| {task} | {TASKS[task].family} | {single:,.0f} | {fleet:,.0f} | {fleet / single:.2f}x | {kind} |",
              flush=True)
    print(f"\n{os.cpu_count()} CPU cores; random actions; {args.seconds:g} s per measurement after 5 warm-up steps.")


if __name__ == "__main__":
    main()
