"""envs/robosuite_fast.py: robosuite's control loop with less bookkeeping, and the very same numbers."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from lerobot_dfx.envs import make_env  # noqa: E402
from lerobot_dfx.validation import FieldError  # noqa: E402


def run(fast: bool, actions: np.ndarray) -> tuple[list[dict], list[np.ndarray]]:
    """Observations and applied controls of one env over `actions`, resetting where an episode ends."""
    env = make_env("robomimic_lift", max_episode_steps=40, fast_control=fast)
    obs, _ = env.reset(seed=3)
    seen, ctrls = [obs], []
    for action in actions:
        obs, _, terminated, truncated, _ = env.step(action)
        seen.append(obs)
        ctrls.append(env.unwrapped._env.sim.data.ctrl.copy())
        if terminated or truncated:
            obs, _ = env.reset(seed=len(seen))
            seen.append(obs)
    env.close()
    return seen, ctrls


def test_the_fast_control_loop_steps_the_same_episodes_bit_for_bit():
    """Through two resets (which rebuild robosuite's controllers): every observation and every applied control
    equal exactly, not within a tolerance, so runs with it are the runs without it."""
    actions = np.random.default_rng(0).uniform(-1, 1, (100, 7)).astype(np.float32)
    fast_obs, fast_ctrl = run(True, actions)
    plain_obs, plain_ctrl = run(False, actions)
    assert len(fast_obs) == len(plain_obs) == 100 + 1 + 2
    for a, b in zip(fast_obs, plain_obs, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert all(np.array_equal(a, b) for a, b in zip(fast_ctrl, plain_ctrl, strict=True))
    assert not np.array_equal(fast_ctrl[0], fast_ctrl[50])  # the arm moved: the comparison saw real control


def test_resets_keep_the_fast_loop_on_the_new_controllers():
    env = make_env("robomimic_lift", max_episode_steps=40)
    for seed in (0, 1):
        env.reset(seed=seed)
        robot = env.unwrapped._env.robots[0]
        arm = robot.part_controllers["right"]
        assert "_update_single_reference" in arm.__dict__ and type(robot).__dict__["action_dim"] == 7
        assert "get_controller_base_pose" in robot.composite_controller.__dict__
    env.close()
    plain = make_env("robomimic_lift", max_episode_steps=40, fast_control=False)
    plain.reset(seed=0)
    assert "_update_single_reference" not in plain.unwrapped._env.robots[0].part_controllers["right"].__dict__
    plain.close()


def test_fast_control_is_validated():
    with pytest.raises(FieldError, match="fast_control"):
        make_env("robomimic_lift", fast_control="yes")
