"""robosuite env steps/s with robosuite's own control loop and with lerobot-dfx's fast one (envs/robosuite_fast.py).

    .venv/bin/python scripts/bench_robosuite_step.py [--tasks robomimic_lift robomimic_can] [--rounds 8] [--steps 100]

Both envs of a task live in this one process and step in turn, round by round, the same random actions from the
same reset seeds (their episodes are equal bit for bit, which this script checks too), so load on the machine hits
both sides alike. Prints each task's median steps/s per side and, last, the median ratio over every task's rounds:
`robosuite step speedup: <x>x`.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "osmesa")


def timed_steps(env, actions: np.ndarray, seed: int) -> tuple[float, list[np.ndarray]]:
    """Seconds to step `actions` from reset(seed) (resets where an episode ends), and the states seen."""
    env.reset(seed=seed)
    states = []
    t0 = time.perf_counter()
    for action in actions:
        obs, _, terminated, truncated, _ = env.step(action)
        states.append(obs["observation.state"])
        if terminated or truncated:
            env.reset(seed=seed + len(states))
    return time.perf_counter() - t0, states


def bench_task(task: str, rounds: int, steps: int) -> list[float]:
    from lerobot_dfx.envs import make_env

    envs = {"robosuite's": make_env(task, fast_control=False), "fast": make_env(task, fast_control=True)}
    dim = envs["fast"].action_space.shape[0]
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for r in range(rounds):
        actions = np.random.default_rng(r).uniform(-1, 1, (steps, dim)).astype(np.float32)
        seen = {}
        for name, env in envs.items():
            seconds, seen[name] = timed_steps(env, actions, seed=100 + r)
            rates[name].append(steps / seconds)
        same = all(np.array_equal(a, b) for a, b in zip(*seen.values(), strict=True))
        if not same:
            raise SystemExit(f"{task}: the fast control loop stepped other states than robosuite's (round {r})")
    for env in envs.values():
        env.close()
    plain, fast = (statistics.median(rates[n]) for n in envs)
    print(f"{task}: robosuite's control loop {plain:6.1f} steps/s, fast {fast:6.1f} steps/s ({fast / plain:.2f}x); "
          f"{rounds} rounds of {steps} steps, the same states")
    return [f / p for f, p in zip(rates["fast"], rates["robosuite's"], strict=True)]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["robomimic_lift"])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    ratios = [x for task in args.tasks for x in bench_task(task, args.rounds, args.steps)]
    print(f"robosuite step speedup: {statistics.median(ratios):.2f}x")


if __name__ == "__main__":
    main()
