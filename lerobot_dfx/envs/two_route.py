"""TwoRoute: the built-in task, a planar end-effector that must reach a target through one of two gaps.

Why this task: DF-ExpEnse pays off when the pretrained policy is multimodal and the *choice of mode* decides
success. Here a wall splits the arena; it has a gap on the left and one on the right, and every episode one of the
two gaps is closed by a door (which one is random and is observed in `observation.environment_state`). The scripted
expert is *blind* to the door: it picks a side at random, so its demonstrations hold both routes in equal measure
and fail whenever the chosen gap is closed. A policy cloned from it goes left or right regardless of the door and
succeeds about half of the time; a policy that reads the door and picks the open route succeeds almost always.

Geometry (metres, world frame, z up): arena [-1, 1]^2; wall along y = 0 (thickness 0.1) with gaps centred at
x = -0.55 and x = +0.55 (width 0.3); the end effector (a sphere of radius 0.05 on two slide joints) starts near
(0, -0.7); the goal is near (0, 0.65). Control at 20 Hz (5 physics steps of 10 ms): the action in [-1, 1]^2 is a
target velocity scaled by `max_speed`, tracked by MuJoCo velocity actuators.

Observations (LeRobot feature names):
- `observation.state`: end-effector position and velocity (x, y, vx, vy)
- `observation.environment_state`: goal position and the two door flags (gx, gy, left_closed, right_closed)
Reward: 1.0 on the step that reaches the goal (then the episode terminates), 0 otherwise. `info["is_success"]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from lerobot.utils.constants import OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

GAP_X = 0.55
GAP_HALF_WIDTH = 0.15
WALL_HALF_THICKNESS = 0.05
EE_RADIUS = 0.05

_XML = f"""
<mujoco model="two_route">
  <option timestep="0.01" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <geom contype="1" conaffinity="1" friction="0.2 0.005 0.0001" rgba="0.55 0.55 0.6 1"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <camera name="top" pos="0 0 3.2" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1.1 1.1 0.01" rgba="0.9 0.9 0.88 1" contype="0" conaffinity="0"/>
    <geom name="bound_n" type="box" pos="0 1.05 0.05" size="1.1 0.05 0.05"/>
    <geom name="bound_s" type="box" pos="0 -1.05 0.05" size="1.1 0.05 0.05"/>
    <geom name="bound_e" type="box" pos="1.05 0 0.05" size="0.05 1.1 0.05"/>
    <geom name="bound_w" type="box" pos="-1.05 0 0.05" size="0.05 1.1 0.05"/>
    <geom name="wall_w" type="box" pos="{-(1 + GAP_X + GAP_HALF_WIDTH) / 2} 0 0.05"
          size="{(1 - GAP_X - GAP_HALF_WIDTH) / 2} {WALL_HALF_THICKNESS} 0.05"/>
    <geom name="wall_c" type="box" pos="0 0 0.05" size="{GAP_X - GAP_HALF_WIDTH} {WALL_HALF_THICKNESS} 0.05"/>
    <geom name="wall_e" type="box" pos="{(1 + GAP_X + GAP_HALF_WIDTH) / 2} 0 0.05"
          size="{(1 - GAP_X - GAP_HALF_WIDTH) / 2} {WALL_HALF_THICKNESS} 0.05"/>
    <geom name="door_left" type="box" pos="{-GAP_X} 0 0.05" size="{GAP_HALF_WIDTH} {WALL_HALF_THICKNESS} 0.05"
          rgba="0.8 0.25 0.2 1"/>
    <geom name="door_right" type="box" pos="{GAP_X} 0 0.05" size="{GAP_HALF_WIDTH} {WALL_HALF_THICKNESS} 0.05"
          rgba="0.8 0.25 0.2 1"/>
    <site name="goal" type="cylinder" pos="0 0.65 0.001" size="0.1 0.001" rgba="0.2 0.7 0.3 0.6"/>
    <body name="ee" pos="0 0 0.05">
      <joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.5"/>
      <geom name="ee" type="sphere" size="{EE_RADIUS}" mass="0.5" rgba="0.2 0.35 0.85 1"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="20" ctrlrange="-2 2"/>
    <velocity name="vy" joint="y" kv="20" ctrlrange="-2 2"/>
  </actuator>
</mujoco>
"""

_DOOR_AWAY_Z = -5.0  # an open door is parked below the floor, out of reach of the end effector


@dataclass
class TwoRouteConfig:
    max_episode_steps: int = 70
    max_speed: float = 0.8  # m/s at action magnitude 1
    frame_skip: int = 5
    door_prob: float = 1.0  # probability that one of the two gaps is closed in an episode
    goal_radius: float = 0.1
    # Camera observations as `observation.images.<camera>` (float32 [3, H, W] in [0, 1], LeRobot's layout); the
    # task has one camera, "top". Off by default: the built-in base is state-only.
    cameras: tuple[str, ...] = ()
    camera_size: int = 64

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        if any(cam != "top" for cam in self.cameras):
            raise ValueError(f"TwoRoute has one camera, 'top'; got cameras={list(self.cameras)}")


class TwoRouteEnv(gym.Env):
    """The built-in task. See the module docstring for the layout, observations and reward."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    task_description = "Reach the green target through the open gap in the wall."

    def __init__(self, config: TwoRouteConfig | None = None, render_mode: str | None = None):
        self.config = config or TwoRouteConfig()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.model = mujoco.MjModel.from_xml_string(_XML)
        self.data = mujoco.MjData(self.model)
        # Shadow maps cost ~400 ms per frame in software rendering (OSMesa) and 0.3 ms without: no shadows.
        self.model.vis.quality.shadowsize = 0
        self._door_ids = (
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "door_left"),
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "door_right"),
        )
        self._goal_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
        self._renderer = None
        self._camera_renderer = None
        size = self.config.camera_size
        self.observation_space = spaces.Dict(
            {
                OBS_STATE: spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32),
                OBS_ENV_STATE: spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32),
                **{f"{OBS_IMAGES}.{cam}": spaces.Box(0.0, 1.0, shape=(3, size, size), dtype=np.float32)
                   for cam in self.config.cameras},
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.goal = np.zeros(2)
        self.doors_closed = np.zeros(2)
        self._steps = 0

    # ---- gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = [rng.uniform(-0.1, 0.1), rng.uniform(-0.75, -0.65)]
        self.goal = np.array([rng.uniform(-0.15, 0.15), rng.uniform(0.6, 0.7)])
        self.doors_closed = np.zeros(2)
        if rng.random() < self.config.door_prob:
            self.doors_closed[rng.integers(2)] = 1.0
        if options and "doors_closed" in options:  # lets tests and demos pin the layout
            self.doors_closed = np.asarray(options["doors_closed"], dtype=float)
        for door_id, closed, side in zip(self._door_ids, self.doors_closed, (-1, 1), strict=True):
            self.model.geom_pos[door_id] = [side * GAP_X, 0.0, 0.05 if closed else _DOOR_AWAY_Z]
        self.model.site_pos[self._goal_site, :2] = self.goal
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        return self._observation(), {"is_success": False}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"TwoRoute expects a finite action of shape (2,), got {action!r}")
        self.data.ctrl[:] = action * self.config.max_speed
        mujoco.mj_step(self.model, self.data, nstep=self.config.frame_skip)
        self._steps += 1
        success = bool(np.linalg.norm(self.data.qpos[:2] - self.goal) < self.config.goal_radius)
        truncated = (not success) and self._steps >= self.config.max_episode_steps
        return self._observation(), float(success), success, truncated, {"is_success": success}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=128, width=128)
        self._renderer.update_scene(self.data, camera="top")
        return self._renderer.render()

    def close(self):
        for renderer in (self._renderer, self._camera_renderer):
            if renderer is not None:
                renderer.close()
        self._renderer = self._camera_renderer = None

    # ---- helpers -------------------------------------------------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        state = np.concatenate([self.data.qpos[:2], self.data.qvel[:2]]).astype(np.float32)
        env_state = np.concatenate([self.goal, self.doors_closed]).astype(np.float32)
        obs = {OBS_STATE: state, OBS_ENV_STATE: env_state}
        if self.config.cameras:
            if self._camera_renderer is None:
                size = self.config.camera_size
                self._camera_renderer = mujoco.Renderer(self.model, height=size, width=size)
            self._camera_renderer.update_scene(self.data, camera="top")
            obs[f"{OBS_IMAGES}.top"] = self._camera_renderer.render().transpose(2, 0, 1).astype(np.float32) / 255.0
        return obs


class TwoRouteExpert:
    """Scripted expert: picks the left or the right gap at random (blind to the doors) and follows waypoints.

    Multimodal by construction (two routes in equal measure); its success rate is about 1 - door_prob / 2.
    Gaussian action noise and waypoint jitter make demonstrations diverse.
    """

    def __init__(self, rng: np.random.Generator, action_noise: float = 0.1, gain: float = 6.0):
        self.rng = rng
        self.action_noise = action_noise
        self.gain = gain
        self.waypoints: list[np.ndarray] = []
        self.side = 0

    def reset(self, observation: dict[str, np.ndarray]) -> None:
        goal = observation[OBS_ENV_STATE][:2]
        self.side = int(self.rng.choice([-1, 1]))
        jitter = self.rng.uniform(-0.05, 0.05, size=2)
        x_gap = self.side * GAP_X + jitter[0]
        self.waypoints = [np.array([x_gap, -0.2 + jitter[1]]), np.array([x_gap, 0.2 + jitter[1]]), goal.copy()]

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        position = observation[OBS_STATE][:2]
        while len(self.waypoints) > 1 and np.linalg.norm(self.waypoints[0] - position) < 0.08:
            self.waypoints.pop(0)
        command = self.gain * (self.waypoints[0] - position)
        command = command / max(1.0, np.linalg.norm(command))
        command = command + self.action_noise * self.rng.standard_normal(2)
        return np.clip(command, -1.0, 1.0).astype(np.float32)
