"""Real robots: LeRobot's robot env (`lerobot.rl.gym_manipulator`) as a lerobot-dfx task, one robot per process.

The fleet collector sees envs only through the gymnasium API, so a real robot is an adapter, not a rewrite:
LeRobot's `make_robot_env` connects the robot (and the teleoperator that gives rewards, success and
interventions), `make_processors` builds its env and action processor pipelines, and `ProcessedRobotEnv` runs
every reset and step through them (LeRobot's own `reset_and_build_transition` / `step_env_and_process_transition`)
and returns plain observations with LeRobot feature names:

    observation.state           float32 [D]          (joint positions, or whatever the env processor makes)
    observation.images.<cam>    float32 [3, H, W]    in [0, 1]
    reward, terminated (the processors' done: success, failure or a human ending the episode), truncated (time
    limit), info["is_success"] (the teleoperator's success event, else reward > 0)

A fleet of N robots is N processes under torchrun (`--n_envs=1` each, see docs/distributed.md): fleet
normalization spans them through the all-reduce. `--task=gym_manipulator --env_kwargs='{"config_path":
"robot_env.json"}'` where the file is LeRobot's `HILSerlRobotEnvConfig` (the `env` part of a gym_manipulator
config: robot, teleop, processor).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

IMAGES = "observation.images."


def _numpy(value) -> np.ndarray:
    array = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    return array[0] if array.ndim and array.shape[0] == 1 else array  # the processors add a batch dimension


class ProcessedRobotEnv(gym.Env):
    """A gymnasium env over LeRobot's env + its processor pipelines (see the module docstring)."""

    def __init__(self, env: gym.Env, env_processor, action_processor):
        self.env, self.env_processor, self.action_processor = env, env_processor, action_processor
        self.action_space = env.action_space
        observation = {}
        for key, space in env.observation_space.spaces.items():
            if key.startswith(IMAGES):  # raw HWC uint8 -> the processors' CHW float in [0, 1]
                h, w, c = space.shape
                observation[key] = spaces.Box(0.0, 1.0, (c, h, w), np.float32)
            else:
                observation[key] = spaces.Box(-np.inf, np.inf, space.shape, np.float32)
        self.observation_space = spaces.Dict(observation)
        self._transition: dict | None = None

    def _observation(self) -> dict[str, np.ndarray]:
        from lerobot.processor import TransitionKey

        obs = self._transition[TransitionKey.OBSERVATION]
        return {k: _numpy(obs[k]).astype(np.float32) for k in self.observation_space.spaces}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from lerobot.rl.gym_manipulator import reset_and_build_transition

        super().reset(seed=seed)
        self._transition = reset_and_build_transition(self.env, self.env_processor, self.action_processor)
        return self._observation(), {"is_success": False}

    def step(self, action):
        from lerobot.processor import TransitionKey
        from lerobot.rl.gym_manipulator import step_env_and_process_transition
        from lerobot.teleoperators.utils import TeleopEvents

        self._transition = step_env_and_process_transition(
            self.env, self._transition, torch.as_tensor(np.asarray(action), dtype=torch.float32),
            self.env_processor, self.action_processor)
        t = self._transition
        reward = float(_numpy(t[TransitionKey.REWARD]))
        info: dict[str, Any] = {str(k.value if isinstance(k, TeleopEvents) else k): v
                                for k, v in t[TransitionKey.INFO].items()}
        info["is_success"] = bool(info.get(TeleopEvents.SUCCESS.value, reward > 0))
        terminated, truncated = bool(_numpy(t[TransitionKey.DONE])), bool(_numpy(t[TransitionKey.TRUNCATED]))
        return self._observation(), reward, terminated, truncated and not terminated, info

    def close(self):
        self.env.close()


def make_robot_task_env(config_path: str, device: str = "cpu", render_mode: str | None = None) -> ProcessedRobotEnv:
    """Connect the robot and teleoperator of a LeRobot `HILSerlRobotEnvConfig` file and wrap them."""
    import draccus
    from lerobot.envs import HILSerlRobotEnvConfig
    from lerobot.rl.gym_manipulator import make_processors, make_robot_env

    cfg = draccus.parse(HILSerlRobotEnvConfig, config_path=config_path, args=[])
    env, teleop = make_robot_env(cfg)
    env_processor, action_processor = make_processors(env, teleop, cfg, device)
    return ProcessedRobotEnv(env, env_processor, action_processor)
