"""run_episodes: each env runs its fixed quota of episodes, and envs past their quota plan no chunks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lerobot_dfx.envs import make_env, make_vector_env
from lerobot_dfx.envs.two_route import GAP_X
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


def counted_venv(n: int, max_episode_steps: int = 12) -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: CountSteps(make_env("two_route", max_episode_steps=max_episode_steps))
                                     for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def test_envs_past_their_quota_are_held_and_the_episodes_are_those_of_stepping_them():
    keys = ("observation.state", "observation.environment_state")
    held, stepped = counted_venv(4), counted_venv(4)
    ours = run_episodes(RecordingPolicy(), held, 6, seed=3, obs_keys=keys, decide_together=False)
    # A vector wrapper cannot hold its envs: every env is stepped to the end, past its quota with zero actions.
    theirs = run_episodes(RecordingPolicy(), gym.vector.VectorWrapper(stepped), 6, seed=3, obs_keys=keys)
    assert ours == theirs
    counts = [env.steps for env in held.envs]
    assert sum(counts) == sum(r.length for r in ours)  # no step beyond the counted episodes
    assert all(env.steps == max(counts) for env in stepped.envs) and sum(counts) < 4 * max(counts)


class ThroughTheOpenGap:
    """A deterministic chunk policy: 4 steps at a waypoint read from the last observation, below the open gap, then
    through it, then the goal (episodes end at the goal at different steps). Records each call's batch."""

    n_obs_steps = 2

    def __init__(self):
        self.batch_sizes: list[int] = []

    def act(self, observation):
        position = observation["observation.state"][:, -1, :2].numpy()
        goal, left_closed = (observation["observation.environment_state"][:, -1, i].numpy() for i in ((0, 1), 2))
        self.batch_sizes.append(len(position))
        gap_x = np.where(left_closed > 0.5, GAP_X, -GAP_X)
        below = position[:, 1] < 0.1
        aligned = np.abs(position[:, 0] - gap_x) < 0.05
        target = np.where((below & ~aligned)[:, None], np.stack([gap_x, np.full_like(gap_x, -0.2)], 1),
                          np.where(below[:, None], np.stack([gap_x, np.full_like(gap_x, 0.2)], 1), goal))
        step = np.clip(6.0 * (target - position), -1.0, 1.0).astype(np.float32)
        return np.repeat(step[:, None], 4, axis=1)


def test_envs_deciding_together_run_the_same_episodes_in_fewer_base_calls():
    keys = ("observation.state", "observation.environment_state")
    alone_venv, together_venv = counted_venv(4, max_episode_steps=60), counted_venv(4, max_episode_steps=60)
    alone, together = ThroughTheOpenGap(), ThroughTheOpenGap()
    theirs = run_episodes(alone, alone_venv, 24, seed=5, obs_keys=keys, decide_together=False)
    ours = run_episodes(together, together_venv, 24, seed=5, obs_keys=keys)
    assert len({r.length for r in ours}) > 1  # episodes end at different steps: envs left alone drift apart
    def per_env(results):  # each env's episodes in their order (a stable sort keeps it)
        return sorted(results, key=lambda r: r.env_index)

    assert per_env(ours) == per_env(theirs)  # the same episodes, env by env
    assert sum(together.batch_sizes) == sum(alone.batch_sizes)  # the same chunks, planned in fewer calls
    assert len(together.batch_sizes) < 0.7 * len(alone.batch_sizes)
    assert sum(env.steps for env in together_venv.envs) == sum(r.length for r in ours)  # waiting envs are not stepped


def test_a_waiting_env_waits_only_for_the_others_decision_step():
    from lerobot_dfx.rl.rollout import waiting_to_decide

    running = np.array([True, True, True])
    lengths = np.array([0, 7, 3])
    # Env 0's episode has just begun and env 1 is mid-chunk: env 0 waits.
    assert waiting_to_decide([0], [[], [1, 2], [1]], lengths, running) == [0]
    # Env 1's chunk is used up at this step: env 0 plans with it.
    assert waiting_to_decide([0, 1], [[], [], [1]], lengths, running) == []
    # No env is mid-chunk (all episodes just began, or the others are past their quota): it plans at once.
    assert waiting_to_decide([0], [[], [], []], lengths, running) == []
    assert waiting_to_decide([0], [[], [9], [9]], lengths, np.array([True, False, False])) == []
