"""The real-robot adapter: LeRobot's robot-env processors (the real pipeline steps) around an env that speaks
`lerobot.rl.gym_manipulator.RobotEnv`'s raw format. No robot is attached here, so a small simulated arm stands
in for the hardware; everything from the raw observation on is LeRobot's code and ours."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from lerobot_dfx.envs import TASKS
from lerobot_dfx.envs.robot_env import ProcessedRobotEnv


class SimulatedArm(gym.Env):
    """RobotEnv's contract: spaces under LeRobot names, raw observations as {'agent_pos', 'pixels': {cam: HWC}};
    the joints move by the action; the reward comes from the processors/teleop (0 here)."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "observation.images.front": spaces.Box(0, 255, (8, 6, 3), np.uint8),
            "observation.state": spaces.Box(0, 10, (3,), np.float32)})
        self.action_space = spaces.Box(-1, 1, (3,), np.float32)
        self.q = np.zeros(3)

    def _obs(self):
        image = np.full((8, 6, 3), int(20 * self.q.sum()) % 256, np.uint8)
        return {"agent_pos": self.q.astype(np.float32), "pixels": {"front": image}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.q = np.zeros(3)
        return self._obs(), {}

    def step(self, action):
        self.q = self.q + 0.1 * np.asarray(action)
        return self._obs(), 0.0, False, False, {}


def lerobot_pipelines(max_episode_steps=5):
    from lerobot.processor import (
        AddBatchDimensionProcessorStep,
        DataProcessorPipeline,
        Numpy2TorchActionProcessorStep,
        TimeLimitProcessorStep,
        Torch2NumpyActionProcessorStep,
        VanillaObservationProcessorStep,
    )
    from lerobot.processor.converters import identity_transition

    env_steps = [Numpy2TorchActionProcessorStep(), VanillaObservationProcessorStep(),
                 TimeLimitProcessorStep(max_episode_steps=max_episode_steps), AddBatchDimensionProcessorStep()]
    pipe = lambda steps: DataProcessorPipeline(steps=steps, to_transition=identity_transition,  # noqa: E731
                                               to_output=identity_transition)
    return pipe(env_steps), pipe([Torch2NumpyActionProcessorStep()])


def test_processed_robot_env_speaks_lerobot_features_and_ends_at_the_time_limit():
    env = ProcessedRobotEnv(SimulatedArm(), *lerobot_pipelines(max_episode_steps=5))
    assert env.observation_space["observation.images.front"].shape == (3, 8, 6)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation.state", "observation.images.front"} and info["is_success"] is False
    assert obs["observation.images.front"].shape == (3, 8, 6) and obs["observation.images.front"].dtype == np.float32
    for step in range(5):
        obs, reward, terminated, truncated, info = env.step(np.ones(3, np.float32))
        assert obs["observation.state"].shape == (3,) and reward == 0.0 and not info["is_success"]
    np.testing.assert_allclose(obs["observation.state"], [0.5, 0.5, 0.5], rtol=1e-6)
    assert truncated and not terminated  # the time-limit processor ended the episode
    assert 0.0 <= obs["observation.images.front"].min() <= obs["observation.images.front"].max() <= 1.0


def test_robot_task_runs_in_a_vector_env_and_needs_a_config():
    env = gym.vector.SyncVectorEnv([lambda: ProcessedRobotEnv(SimulatedArm(), *lerobot_pipelines())] * 2,
                                   autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    obs, _ = env.reset(seed=0)
    assert obs["observation.state"].shape == (2, 3)
    env.close()
    assert TASKS["gym_manipulator"].family == "robot"
    from lerobot_dfx.envs import make_env

    with pytest.raises(Exception, match="config_path"):
        make_env("gym_manipulator")
