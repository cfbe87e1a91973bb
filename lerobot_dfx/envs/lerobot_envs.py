"""LeRobot's own envs (`lerobot.envs`: pusht, aloha, ...) with the observation keys LeRobot policies read.

The envs are created by `lerobot.envs.make_env` from a LeRobot `EnvConfig` (so a policy trained with lerobot-train
on that env sees the same thing), then re-vectorized per env behind two wrappers: `LeRobotObservation` applies
LeRobot's `preprocess_observation` (pixels -> `observation.image[s.*]` float [3, H, W] in [0, 1], agent_pos ->
`observation.state`, environment_state -> `observation.environment_state`), and the fault wrapper. Doing it per
env keeps the final observation of an episode (same-step autoreset's `info["final_obs"]`) in the same format.

The env's own processors (`EnvConfig.get_env_processors()`) are identities for pusht and aloha; suites whose
processors do more (libero) need them applied and are not wired here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class LeRobotObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        sample = self.observation(env.observation_space.sample())
        self.observation_space = spaces.Dict(
            {
                k: spaces.Box(0.0, 1.0, shape=v.shape, dtype=np.float32) if ".image" in k
                else spaces.Box(-np.inf, np.inf, shape=v.shape, dtype=np.float32)
                for k, v in sample.items()
            }
        )

    def observation(self, observation):
        from lerobot.envs.utils import preprocess_observation

        raw = {k: (v if isinstance(v, dict) else np.asarray(v)) for k, v in observation.items()}
        mapped = preprocess_observation(raw)
        return {k: v[0].numpy().astype(np.float32) for k, v in mapped.items()}


def make_lerobot_env(env_type: str, render_mode: str | None = None, suite: str | None = None, task_id: int = 0,
                     **env_kwargs) -> gym.Env:
    """One env made by `lerobot.envs.make_env(<env_type config>, n_envs=1)`, with LeRobot's observation keys."""
    from lerobot.envs.factory import make_env, make_env_config

    cfg = make_env_config(env_type, **env_kwargs)
    suites = make_env(cfg, n_envs=1, use_async_envs=False)
    venv = suites[suite or next(iter(suites))][task_id]
    if not isinstance(venv, gym.vector.SyncVectorEnv):
        raise TypeError(f"expected lerobot.envs.make_env to return a SyncVectorEnv, got {type(venv).__name__}")
    return LeRobotObservation(venv.envs[0])
