"""The built-in task: layout, sparse reward, the multimodal blind expert, seeding, vector env."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_dfx.envs import make_env, make_vector_env
from lerobot_dfx.envs.two_route import TwoRouteEnv, TwoRouteExpert
from lerobot_dfx.errors import ConfigError


def run_expert(env, expert, seed):
    obs, _ = env.reset(seed=seed)
    expert.reset(obs)
    ret, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(expert.act(obs))
        ret, steps = ret + r, steps + 1
        if term or trunc:
            return info["is_success"], ret, steps, term, trunc


def test_expert_uses_both_routes_and_succeeds_only_through_the_open_gap():
    env, expert = TwoRouteEnv(), TwoRouteExpert(np.random.default_rng(0))
    outcomes = []
    for seed in range(40):
        success, ret, steps, term, trunc = run_expert(env, expert, seed)
        open_side = -1 if env.doors_closed[1] else 1
        outcomes.append((expert.side, open_side, success))
        assert ret == float(success) and term == success and trunc == (not success)
    sides = [s for s, _, _ in outcomes]
    assert sides.count(-1) >= 10 and sides.count(1) >= 10  # multimodal
    for side, open_side, success in outcomes:
        if side != open_side:
            assert not success  # the closed door really blocks the route
    through_open = [success for side, open_side, success in outcomes if side == open_side]
    assert np.mean(through_open) > 0.9


def test_both_doors_open_lets_either_route_succeed():
    env, expert = TwoRouteEnv(), TwoRouteExpert(np.random.default_rng(1))
    for seed in range(6):
        obs, _ = env.reset(seed=seed, options={"doors_closed": [0, 0]})
        expert.reset(obs)
        for _ in range(70):
            obs, r, term, trunc, info = env.step(expert.act(obs))
            if term or trunc:
                break
        assert term


def test_same_seed_repeats_the_episode():
    def trajectory(seed):
        env = make_env("two_route")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(9)
        out = [obs["observation.state"]]
        for _ in range(20):
            obs, *_ = env.step(rng.uniform(-1, 1, 2))
            out.append(obs["observation.state"])
        return np.stack(out), obs["observation.environment_state"]

    a, b, c = trajectory(4), trajectory(4), trajectory(5)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1]) or not np.array_equal(a[0], c[0])


def test_observation_features_and_bad_actions():
    env = make_env("two_route")
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation.state", "observation.environment_state"}
    assert obs["observation.state"].shape == (4,) and obs["observation.environment_state"].shape == (4,)
    assert obs["observation.environment_state"][2:].sum() == 1.0
    with pytest.raises(ValueError, match="finite action of shape"):
        env.step(np.array([np.nan, 0.0]))


def test_vector_env_same_step_autoreset_gives_final_obs():
    venv = make_vector_env("two_route", 3, max_episode_steps=4)
    venv.reset(seed=0)
    for _ in range(4):
        obs, r, term, trunc, info = venv.step(np.zeros((3, 2), np.float32))
    assert trunc.all() and info["_final_obs"].all()
    assert info["final_obs"][0]["observation.state"].shape == (4,)
    venv.close()


def test_unknown_task_and_bad_fleet_size():
    with pytest.raises(ConfigError, match="unknown task 'nope'.*two_route"):
        make_env("nope")
    with pytest.raises(ConfigError, match="n_envs must be >= 1"):
        make_vector_env("two_route", 0)


def test_camera_frames_for_viewing():
    env = TwoRouteEnv(render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as err:  # no OpenGL context on this machine (MUJOCO_GL unset or unsupported)
        pytest.skip(f"offscreen rendering unavailable: {err}")
    assert frame.shape == (128, 128, 3) and frame.std() > 0
    env.close()
