"""Holding envs of a vector env (the fleet kept in step): a held env does not move, an active one steps exactly as
it would alone, with gymnasium's same-step autoreset (final_obs / final_info at an episode end)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lerobot_dfx.envs import make_env
from lerobot_dfx.envs.step_some import can_step_some, step_some

LIMITS = (3, 4, 5)  # short episodes: autoresets happen while other envs are held
SAME_STEP = gym.vector.AutoresetMode.SAME_STEP


def vector(limits, cls=gym.vector.SyncVectorEnv):
    return cls([lambda t=t: make_env("two_route", max_episode_steps=t) for t in limits], autoreset_mode=SAME_STEP)


@pytest.mark.parametrize("cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_held_envs_wait_and_active_envs_step_as_alone(cls):
    venv, alone = vector(LIMITS, cls), [vector((t,)) for t in LIMITS]
    rng, ends = np.random.default_rng(0), 0
    try:
        obs, _ = venv.reset(seed=10)
        for i, one in enumerate(alone):
            single, _ = one.reset(seed=10 + i)
            assert all(np.array_equal(obs[k][i], single[k][0]) for k in obs)
        for _ in range(30):
            active = rng.random(len(LIMITS)) < 0.6
            actions = rng.uniform(-1, 1, (len(LIMITS), *venv.single_action_space.shape)).astype(np.float32)
            before = {k: v.copy() for k, v in obs.items()}
            obs, reward, terminated, truncated, info = step_some(venv, actions, active)
            for i, one in enumerate(alone):
                if not active[i]:  # held: its observation as it was, nothing happened
                    assert all(np.array_equal(obs[k][i], before[k][i]) for k in obs)
                    assert reward[i] == 0 and not terminated[i] and not truncated[i]
                    continue
                o, r, te, tr, inf = one.step(actions[i:i + 1])
                assert all(np.array_equal(obs[k][i], o[k][0]) for k in obs)
                assert (reward[i], terminated[i], truncated[i]) == (r[0], te[0], tr[0])
                if te[0] or tr[0]:
                    ends += 1
                    assert all(np.array_equal(info["final_obs"][i][k], inf["final_obs"][0][k]) for k in obs)
        assert ends >= 5, "too few episode ends while envs were held: the test would prove little"
    finally:
        venv.close()
        for one in alone:
            one.close()


def test_every_env_active_is_a_plain_step():
    a, b = vector(LIMITS), vector(LIMITS)
    a.reset(seed=3), b.reset(seed=3)
    actions = np.full((3, *a.single_action_space.shape), 0.5, np.float32)
    for _ in range(6):
        x, y = step_some(a, actions, np.ones(3, bool)), b.step(actions)
        assert all(np.array_equal(x[0][k], y[0][k]) for k in x[0]) and np.array_equal(x[1], y[1])


def test_only_same_step_gymnasium_vector_envs_can_hold():
    assert can_step_some(vector(LIMITS))
    next_step = gym.vector.SyncVectorEnv([lambda: make_env("two_route")])
    assert not can_step_some(next_step)
    with pytest.raises(TypeError, match="cannot hold envs"):
        step_some(next_step, np.zeros((1, 2), np.float32), np.zeros(1, bool))
