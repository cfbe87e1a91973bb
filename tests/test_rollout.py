"""run_episodes: each env runs its fixed quota of episodes, and envs past their quota plan no chunks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lerobot_dfx.envs import make_env, make_vector_env
from lerobot_dfx.rl.rollout import episode_quota, run_episodes


class RecordingPolicy:
    """Random chunks of 4 actions; records how many envs each call plans for."""

    n_obs_steps = 1

    def __init__(self):
        self.batch_sizes: list[int] = []
        self.rng = np.random.default_rng(0)

    def act(self, observation):
        batch = next(iter(observation.values())).shape[0]
        self.batch_sizes.append(batch)
        return self.rng.uniform(-1, 1, size=(batch, 4, 2)).astype(np.float32)


def test_envs_past_their_quota_plan_no_chunks():
    venv = make_vector_env("two_route", 5)
    policy = RecordingPolicy()
    results = run_episodes(policy, venv, 3, seed=0, obs_keys=("observation.state", "observation.environment_state"))
    assert list(episode_quota(3, 5)) == [1, 1, 1, 0, 0]
    assert sorted(r.env_index for r in results) == [0, 1, 2]
    assert policy.batch_sizes[0] == 3  # envs 3 and 4 have no episode to run
    assert max(policy.batch_sizes) == 3
    venv.close()


class CountSteps(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return super().step(action)


def counted_venv(n: int) -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: CountSteps(make_env("two_route", max_episode_steps=12)) for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def test_envs_past_their_quota_are_held_and_the_episodes_are_those_of_stepping_them():
    keys = ("observation.state", "observation.environment_state")
    held, stepped = counted_venv(4), counted_venv(4)
    ours = run_episodes(RecordingPolicy(), held, 6, seed=3, obs_keys=keys)
    # A vector wrapper cannot hold its envs: every env is stepped to the end, past its quota with zero actions.
    theirs = run_episodes(RecordingPolicy(), gym.vector.VectorWrapper(stepped), 6, seed=3, obs_keys=keys)
    assert ours == theirs
    counts = [env.steps for env in held.envs]
    assert sum(counts) == sum(r.length for r in ours)  # no step beyond the counted episodes
    assert all(env.steps == max(counts) for env in stepped.envs) and sum(counts) < 4 * max(counts)
