"""gymnasium MuJoCo locomotion (Hopper, Walker2d, HalfCheetah v5) with LeRobot feature names.

LeRobot's diffusion policy refuses a state-only config (it wants an image or `observation.environment_state`
besides `observation.state`), so the flat gymnasium observation is split at its natural seam: joint positions
(gymnasium's qpos part, the root x excluded as usual) are `observation.state` and velocities (the qvel part) are
`observation.environment_state`. Concatenated they are exactly gymnasium's observation.

Reward is gymnasium's dense reward and the score is the episode return; `info["is_success"]` is always false
(there is no success here). Falling (unhealthy) terminates, the 1000-step limit truncates.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

# gymnasium v5 observation layouts: the first n entries are positions, the rest velocities.
POSITION_DIMS = {"Hopper-v5": 5, "Walker2d-v5": 8, "HalfCheetah-v5": 8}


class LocomotionEnv(gym.Wrapper):
    def __init__(self, env_id: str, render_mode: str | None = None, **kwargs):
        if env_id not in POSITION_DIMS:
            raise ValueError(f"unknown locomotion env {env_id!r}; supported: {', '.join(POSITION_DIMS)}")
        super().__init__(gym.make(env_id, render_mode=render_mode, **kwargs))
        self.n_pos = POSITION_DIMS[env_id]
        dim = self.env.observation_space.shape[0]
        self.observation_space = spaces.Dict(
            {
                OBS_STATE: spaces.Box(-np.inf, np.inf, shape=(self.n_pos,), dtype=np.float32),
                OBS_ENV_STATE: spaces.Box(-np.inf, np.inf, shape=(dim - self.n_pos,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(
            self.env.action_space.low.astype(np.float32), self.env.action_space.high.astype(np.float32), dtype=np.float32
        )

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        flat = np.asarray(flat, dtype=np.float32)
        return {OBS_STATE: flat[: self.n_pos], OBS_ENV_STATE: flat[self.n_pos :]}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self.split(obs), {**info, "is_success": False}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.split(obs), float(reward), terminated, truncated, {**info, "is_success": False}


def flat_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The gymnasium observation back from the split one (for experts trained on the flat env)."""
    return np.concatenate([obs[OBS_STATE], obs[OBS_ENV_STATE]], axis=-1)
