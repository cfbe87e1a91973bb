"""lerobot-dfx's tasks as LeRobot env types (`--env.type=two_route` in `lerobot-eval`).

LeRobot's CLIs import every installed distribution named `lerobot_env_*` before parsing their arguments; the
`lerobot_env_dfx` plugin (plugins/lerobot_env_dfx) imports this module, which registers one `EnvConfig` subclass per
task of lerobot-dfx's registry (`two_route`, the RoboMimic, two-arm and locomotion tasks; not `pusht*`, which are
LeRobot's own `pusht`, nor the real-robot `gym_manipulator`).

Each env is the very env of `lerobot-dfx eval` (`lerobot_dfx.envs.make_env` + the env-fault wrapper), behind a wrapper
that gives the raw keys LeRobot's `preprocess_observation` maps back to the policy's keys:
`observation.state` -> `agent_pos`, `observation.environment_state` -> `environment_state`,
`observation.images.<cam>` (float32 CHW in [0, 1]) -> `pixels[<cam>]` (uint8 HWC), any other `observation.<k>` -> `k`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from . import TASKS, get_task, make_env
from .faults import FaultTolerantEnv

# Families whose tasks become LeRobot env types (the `lerobot` family already is one; `robot` needs a robot).
EXPORTED_FAMILIES = ("builtin", "robomimic", "bimanual", "locomotion")
_IMAGE_PREFIX = f"{OBS_IMAGES}."
_OBS_PREFIX = "observation."


def raw_key(key: str) -> str:
    """The raw env key LeRobot's `preprocess_observation` turns into the lerobot-dfx observation key `key`."""
    if key == OBS_STATE:
        return "agent_pos"
    if key == OBS_ENV_STATE:
        return "environment_state"
    if key.startswith(_IMAGE_PREFIX):
        return f"pixels/{key[len(_IMAGE_PREFIX):]}"
    if key.startswith(_OBS_PREFIX):
        return key[len(_OBS_PREFIX):]
    raise ValueError(f"observation key {key!r} is not a LeRobot observation key (observation.*)")


class LeRobotRawKeys(gym.ObservationWrapper):
    """A lerobot-dfx env with LeRobot's raw observation keys (see the module docstring); `_max_episode_steps` and
    `task_description` are what `lerobot-eval`'s rollout reads with `env.call`."""

    def __init__(self, env: gym.Env, max_episode_steps: int, task_description: str):
        super().__init__(env)
        self._max_episode_steps = int(max_episode_steps)
        self.task_description = task_description
        self.task = task_description
        state, pixels = {}, {}
        for key, space in env.observation_space.spaces.items():
            if key.startswith(_IMAGE_PREFIX):
                c, h, w = space.shape
                pixels[key[len(_IMAGE_PREFIX):]] = spaces.Box(0, 255, shape=(h, w, c), dtype=np.uint8)
            else:
                state[raw_key(key)] = space
        if pixels:
            state["pixels"] = spaces.Dict(pixels)
        self.observation_space = spaces.Dict(state)

    def observation(self, observation: dict[str, np.ndarray]) -> dict:
        out, pixels = {}, {}
        for key, value in observation.items():
            if key.startswith(_IMAGE_PREFIX):
                hwc = np.moveaxis(np.asarray(value), 0, -1)
                pixels[key[len(_IMAGE_PREFIX):]] = np.clip(np.rint(hwc * 255.0), 0, 255).astype(np.uint8)
            else:
                out[raw_key(key)] = value
        if pixels:
            out["pixels"] = pixels
        return out


def task_features(task: str, **env_kwargs) -> tuple[dict[str, PolicyFeature], dict[str, str]]:
    """(features, features_map) of a task, read from one env's spaces: raw keys -> shapes, raw keys -> policy keys."""
    env = make_env(task, **env_kwargs)
    try:
        features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=tuple(env.action_space.shape))}
        features_map = {ACTION: ACTION}
        for key, space in env.observation_space.spaces.items():
            if key.startswith(_IMAGE_PREFIX):
                c, h, w = space.shape
                feature = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, c))  # LeRobot's env layout: HWC
            else:
                feature = PolicyFeature(type=FeatureType.ENV if key == OBS_ENV_STATE else FeatureType.STATE,
                                        shape=tuple(space.shape))
            features[raw_key(key)] = feature
            features_map[raw_key(key)] = key
        return features, features_map
    finally:
        env.close()


@dataclass
class DfxEnvConfig(EnvConfig):
    """A lerobot-dfx task as a LeRobot env: `--env.type=<task>`, the same env as `lerobot-dfx eval --task=<task>`.

    episode_length: the task's time limit (`max_episode_steps`), None: the task's own. env_kwargs: the task's other
    env kwargs, as lerobot-dfx's `--env_kwargs` (JSON). render_mode: "rgb_array" (lerobot-eval's videos) or None.
    """

    episode_length: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    render_mode: str | None = "rgb_array"

    def __post_init__(self):
        spec = get_task(self.type)
        self.task = self.type
        self.fps = spec.fps
        if not self.features:
            self.features, self.features_map = task_features(self.type, **self.task_kwargs)

    @property
    def task_kwargs(self) -> dict:
        kwargs = dict(self.env_kwargs)
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs

    @property
    def gym_kwargs(self) -> dict:
        return {"render_mode": self.render_mode, **self.task_kwargs}

    def make_one(self) -> gym.Env:
        """One env of the vector env: lerobot-dfx's env, its env-fault wrapper, LeRobot's raw keys."""
        spec = get_task(self.type)
        env = make_env(self.type, **self.gym_kwargs)
        steps = getattr(getattr(env, "config", None), "max_episode_steps", None)
        steps = steps or self.task_kwargs.get("max_episode_steps") or spec.kwargs.get("max_episode_steps")
        steps = steps or getattr(env, "_max_episode_steps", None) or getattr(env.spec, "max_episode_steps", None)
        if not steps:
            raise ValueError(f"task {self.type!r}: no time limit found; pass --env.episode_length")
        return LeRobotRawKeys(FaultTolerantEnv(env), steps, spec.description)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        from lerobot.envs.utils import freeze_after_episode_end

        # As `lerobot-dfx eval`: subprocesses only for heavy tasks (robosuite); two_route steps faster in-process than
        # lerobot-eval's default (async) would start its workers.
        use_async = use_async_envs and get_task(self.type).heavy and n_envs > 1
        cls = gym.vector.AsyncVectorEnv if use_async else gym.vector.SyncVectorEnv
        extra = {"context": "forkserver"} if cls is gym.vector.AsyncVectorEnv else {}
        fns = [freeze_after_episode_end(self.make_one) for _ in range(n_envs)]
        return {self.type: {0: cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, **extra)}}


def register_env_types() -> list[str]:
    """Register an `EnvConfig` subclass per exported task (idempotent); returns the names registered now."""
    known = EnvConfig.get_known_choices()
    registered = []
    for name, spec in TASKS.items():
        if spec.family not in EXPORTED_FAMILIES or name in known:
            continue
        cls = dataclass(type(f"DfxEnv_{name}", (DfxEnvConfig,), {"__module__": __name__, "__doc__": spec.description}))
        EnvConfig.register_subclass(name)(cls)
        globals()[cls.__name__] = cls  # picklable by name (AsyncVectorEnv workers get the bound make_one)
        registered.append(name)
    return registered


register_env_types()
