"""robosuite tasks as gymnasium envs with robomimic's low-dimensional observations and LeRobot feature names.

The RoboMimic tasks (Lift, PickPlaceCan, NutAssemblySquare, ToolHang) and robosuite's two-arm tasks (the stand-in
for DexMimicGen's bimanual tasks, which cannot be installed here) go through the same adapter:

- `observation.state`: for each robot i, robomimic's proprio keys `robot{i}_eef_pos` (3), `robot{i}_eef_quat` (4),
  `robot{i}_gripper_qpos` (2), concatenated (9 per arm);
- `observation.environment_state`: robosuite's `object-state` (robomimic's `object` key);
- optional cameras as `observation.images.<camera>`: float32 [3, H, W] in [0, 1], upright (LeRobot's layout after
  its `preprocess_observation`), rendered offscreen by MuJoCo (MUJOCO_GL=egl or osmesa);
- action: OSC_POSE deltas and the gripper per arm in [-1, 1] (robosuite's BASIC composite controller), 20 Hz;
- reward: sparse success (1.0 on a successful step); `info["is_success"]` is true once any step of the episode was
  successful (robomimic's success = any successful step). As in the DSRL reference, episodes run to the time limit
  unless `terminate_on_success` is set (cheaper on CPU; the CPU-sized configs set it).

A DexMimicGen env plugs in the same way: it is a robosuite `MujocoEnv` with the same observables and `_check_success`;
register a `TaskSpec` whose factory builds `RobosuiteEnv(RobosuiteTaskConfig(env_name=...))` after importing
`dexmimicgen` (which registers its envs with robosuite).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from lerobot_dfx.validation import one_of

PROPRIO_KEYS = ("eef_pos", "eef_quat", "gripper_qpos")


@dataclass
class RobosuiteTaskConfig:
    # robosuite environment class name (e.g. Lift, PickPlaceCan, NutAssemblySquare, ToolHang, TwoArmLift).
    env_name: str
    # One robot per arm; two-arm tasks take two.
    robots: tuple[str, ...] = ("Panda",)
    # Time limit in control steps (robomimic/DSRL: Lift 300, Can 300, Square 400, Tool Hang 700).
    max_episode_steps: int = 300
    control_freq: int = 20
    # End the episode at the first successful step (the reference runs to the time limit).
    terminate_on_success: bool = False
    # Offscreen cameras to observe (e.g. ("agentview", "robot0_eye_in_hand")); empty: low-dim only.
    cameras: tuple[str, ...] = ()
    camera_size: int = 84
    # Two-arm layout ("opposed" or "parallel"); None keeps robosuite's default.
    env_configuration: str | None = None
    # Extra keyword arguments for robosuite.make.
    env_kwargs: dict = field(default_factory=dict)
    # robosuite's control loop without its per-substep bookkeeping (envs/robosuite_fast.py: the same numbers, bit
    # for bit, in less time); False runs robosuite's own code.
    fast_control: bool = True

    def __post_init__(self):
        one_of(self, "terminate_on_success", (True, False))
        one_of(self, "fast_control", (True, False))


def _errors_when_quiet(record: logging.LogRecord) -> bool:
    from lerobot_dfx.cli import console_is_quiet

    return record.levelno >= logging.ERROR or not console_is_quiet()


def quiet_robosuite_logs() -> None:
    """robosuite logs its import-time warnings (no private macro file, no robosuite_models, no mink IK), the
    controller config's INFO line and a warning per robot part it lacks through its 'robosuite_logs' logger: under a
    lerobot-dfx command without --verbose only its errors pass. A filter, not a level: robosuite sets the logger's
    level when it is imported, and the filter asks at each record, so library use is left as it is."""
    logger = logging.getLogger("robosuite_logs")
    if _errors_when_quiet not in logger.filters:
        logger.addFilter(_errors_when_quiet)


def _import_robosuite():
    """robosuite, imported with its logger quieted (it warns while it is imported) and, under a quiet command, without
    the SyntaxWarning Python gives when it first compiles robosuite's logo string (an invalid escape)."""
    from lerobot_dfx.cli import console_is_quiet

    quiet_robosuite_logs()
    with warnings.catch_warnings():
        if console_is_quiet():
            warnings.filterwarnings("ignore", category=SyntaxWarning, module=r".*robosuite")
        import robosuite
    return robosuite


MODEL_SEED = 0  # robosuite's Generator while it builds the model (see _suite_make)


def _suite_make(cfg: RobosuiteTaskConfig, render: bool = False):
    robosuite = _import_robosuite()
    from robosuite.controllers import load_composite_controller_config

    kwargs = dict(
        robots=list(cfg.robots) if len(cfg.robots) > 1 else cfg.robots[0],
        controller_configs=load_composite_controller_config(controller="BASIC"),  # OSC_POSE arms + grippers
        has_renderer=False,
        has_offscreen_renderer=bool(cfg.cameras) or render,
        use_camera_obs=bool(cfg.cameras),
        reward_shaping=False,
        control_freq=cfg.control_freq,
        horizon=cfg.max_episode_steps,
        ignore_done=True,  # the time limit is ours (truncated, not terminal)
        hard_reset=False,  # rebuilding the MuJoCo model at every reset costs ~0.5 s: the model is built once
        # ... so its random parts (e.g. Lift's cube size, drawn in [0.020, 0.022]) are drawn once, when the env is made,
        # from robosuite's own Generator: seeded here, every process builds the same model and a reset seed alone
        # decides an episode (the same evaluation episodes for every run of a seed). Unseeded, each env process had
        # its own cube. Override with --env_kwargs='{"seed": <int>}'.
        seed=MODEL_SEED,
    )
    if cfg.cameras:
        kwargs.update(camera_names=list(cfg.cameras), camera_heights=cfg.camera_size, camera_widths=cfg.camera_size)
    if cfg.env_configuration is not None:
        kwargs["env_configuration"] = cfg.env_configuration
    kwargs.update(cfg.env_kwargs)
    return robosuite.make(cfg.env_name, **kwargs)


class RobosuiteEnv(gym.Env):
    """One robosuite task behind the gymnasium API (see the module docstring for the mapping)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, config: RobosuiteTaskConfig, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self._env = _suite_make(config, render=render_mode == "rgb_array")
        self.n_arms = len(config.robots)
        self._reset_suite()
        raw = self._env._get_observations(force_update=True)
        obs = self._observation(raw)
        self.observation_space = spaces.Dict(
            {
                k: spaces.Box(0.0, 1.0, shape=v.shape, dtype=np.float32)
                if k.startswith("observation.images.")
                else spaces.Box(-np.inf, np.inf, shape=v.shape, dtype=np.float32)
                for k, v in obs.items()
            }
        )
        low, high = self._env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self._steps, self._succeeded, self._last_raw = 0, False, raw

    def _reset_suite(self) -> None:
        """robosuite's reset, which rebuilds the controllers; then the fast control loop on the new ones."""
        self._env.reset()
        if self.config.fast_control:
            from lerobot_dfx.envs.robosuite_fast import speed_up

            speed_up(self._env)

    def _observation(self, raw: dict) -> dict[str, np.ndarray]:
        proprio = [raw[f"robot{i}_{key}"] for i in range(self.n_arms) for key in PROPRIO_KEYS]
        obs = {
            OBS_STATE: np.concatenate(proprio).astype(np.float32),
            OBS_ENV_STATE: np.asarray(raw["object-state"], dtype=np.float32),
        }
        for cam in self.config.cameras:
            image = raw[f"{cam}_image"][::-1]  # MuJoCo renders bottom-up
            obs[f"observation.images.{cam}"] = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32) / 255.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # The placement samplers hold robosuite's own Generator: reseed it in place so they see it.
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self._reset_suite()
        # robosuite's reset observations leave object sensors that read the observation cache at zero (its cache
        # is cleared during reset); a second, forced read gives the true state.
        raw = self._env._get_observations(force_update=True)
        self._steps, self._succeeded, self._last_raw = 0, False, raw
        return self._observation(raw), {"is_success": False}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"{self.config.env_name} expects an action of shape {self.action_space.shape}, got {action.shape}")
        raw, _, _, _ = self._env.step(np.clip(action, self.action_space.low, self.action_space.high))
        self._last_raw = raw
        self._steps += 1
        success = bool(self._env._check_success())
        self._succeeded |= success
        terminated = success and self.config.terminate_on_success
        truncated = not terminated and self._steps >= self.config.max_episode_steps
        return self._observation(raw), float(success), terminated, truncated, {"is_success": self._succeeded}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        cam = self.config.cameras[0] if self.config.cameras else "agentview"
        frame = self._env.sim.render(camera_name=cam, height=256, width=256)
        return frame[::-1].copy()

    def close(self):
        self._env.close()
