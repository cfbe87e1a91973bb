"""run_episodes: each env runs its fixed quota of episodes, and envs past their quota plan no chunks."""

from __future__ import annotations

import numpy as np

from lerobot_dfx.envs import make_vector_env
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
