"""envs/robosuite_fast.py: robosuite's control loop with less bookkeeping, and the very same numbers."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from lerobot_dfx.envs import make_env  # noqa: E402
from lerobot_dfx.validation import FieldError  # noqa: E402


def run(fast: bool, actions: np.ndarray, task: str = "robomimic_lift") -> tuple[list[dict], list[np.ndarray]]:
    """Observations and applied controls of one env over `actions`, resetting where an episode ends."""
    env = make_env(task, max_episode_steps=40, fast_control=fast)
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


@pytest.mark.slow
def test_two_arms_step_the_same_episodes_bit_for_bit():
    """Two robots, each with an arm and a gripper (TwoArmLift): the lean substeps of both equal robosuite's."""
    actions = np.random.default_rng(1).uniform(-1, 1, (45, 14)).astype(np.float32)
    fast_obs, fast_ctrl = run(True, actions, "two_arm_lift")
    plain_obs, plain_ctrl = run(False, actions, "two_arm_lift")
    for a, b in zip(fast_obs, plain_obs, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert all(np.array_equal(a, b) for a, b in zip(fast_ctrl, plain_ctrl, strict=True))


def test_the_written_out_orientation_error_equals_robosuites_exactly():
    """np.cross computes each entry as a * b - c * d in float64; the scalar version makes the same operations."""
    from robosuite.utils.control_utils import orientation_error

    from lerobot_dfx.envs.robosuite_fast import _orientation_error

    rng = np.random.default_rng(0)
    for _ in range(200):
        desired, current = rng.normal(size=(2, 3, 3))
        assert np.array_equal(_orientation_error(desired, current), orientation_error(desired, current))


def test_resets_keep_the_fast_loop_on_the_new_controllers():
    env = make_env("robomimic_lift", max_episode_steps=40)
    for seed in (0, 1):
        env.reset(seed=seed)
        robot = env.unwrapped._env.robots[0]
        arm = robot.part_controllers["right"]
        assert "_update_single_reference" in arm.__dict__ and type(robot).__dict__["action_dim"] == 7
        assert "get_controller_base_pose" in robot.composite_controller.__dict__
        gripper = robot.part_controllers["right_gripper"]
        assert "run_controller" in arm.__dict__ and "run_controller" in gripper.__dict__ and "control" in robot.__dict__
    env.close()
    plain = make_env("robomimic_lift", max_episode_steps=40, fast_control=False)
    plain.reset(seed=0)
    assert "_update_single_reference" not in plain.unwrapped._env.robots[0].part_controllers["right"].__dict__
    assert "control" not in plain.unwrapped._env.robots[0].__dict__
    plain.close()


def test_an_interpolated_or_world_frame_arm_keeps_robosuites_controller():
    """The lean OSC computes goals in the base frame without interpolators; any other setup stays robosuite's."""
    from lerobot_dfx.envs.robosuite_fast import _lean_osc

    env = make_env("robomimic_lift", max_episode_steps=40, fast_control=False)
    env.reset(seed=0)
    arm = env.unwrapped._env.robots[0].part_controllers["right"]
    arm.input_ref_frame = "world"
    _lean_osc(arm)
    assert "run_controller" not in arm.__dict__
    arm.input_ref_frame = "base"
    _lean_osc(arm)
    assert "run_controller" in arm.__dict__
    env.close()


def test_fast_control_is_validated():
    with pytest.raises(FieldError, match="fast_control"):
        make_env("robomimic_lift", fast_control="yes")
