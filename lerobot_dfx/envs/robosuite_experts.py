"""Scripted, noisy, multimodal experts for the RoboMimic tasks (Lift, PickPlaceCan), observation-only.

Each expert is a small phase machine (approach above the object, descend, close, lift, [carry to the bin, lower,
release, retreat]) with proportional control on the OSC_POSE position delta and on the gripper's orientation (kept
pointing down, yaw driven to a per-episode grasp yaw). They read only the env's observation:

- `observation.state`: robot0_eef_pos (0:3), robot0_eef_quat (3:7, robosuite's x, y, z, w order), gripper qpos (7:9);
- `observation.environment_state`: robosuite's `object-state`. Lift: cube_pos (0:3), cube_quat (3:7),
  gripper_to_cube_pos (7:10). PickPlaceCan (single-object mode): Can_to_robot0_eef_pos (0:3),
  Can_to_robot0_eef_quat (3:7), Can_pos (7:10), Can_quat (10:14) -- the observables' registration order in
  `PickPlace._setup_observables` (measured: the first observation of an episode holds zeros in the relative part,
  so only Can_pos is used).

Noise and modes (so that behaviour cloning has a multimodal distribution to learn):
- Gaussian noise on every action (position, rotation) and jittered waypoints (hover height, grasp depth, lift height,
  place position, the number of steps the gripper is closed before lifting);
- Lift: two grasp yaws 90 degrees apart (the cube is square, so both are face-aligned grasps), drawn per episode;
- Can: two grasp yaws 90 degrees apart (the can is round; the yaw is a pure style mode) and two carry routes to the
  bin (a high arc through a waypoint on the robot's side or on the far side of the table), drawn per episode.

Constants of the task geometry (robosuite 1.5.2, `robosuite/environments/manipulation/`):
- lift.py: table top at z = table_offset[2] = 0.8; success when the cube is 0.04 above it (`_check_success`).
- pick_place.py: bin2_pos = (0.1, 0.28, 0.8), bin_size = table_full_size of the bins arena = (0.39, 0.49, 0.82);
  the Can is object 3 (Milk, Bread, Cereal, Can), whose target quadrant (`not_in_bin` with bin_id 3) is
  x in (0.1, 0.295), y in (0.28, 0.525), z in (0.8, 0.9), centred at `target_bin_placements[3]` = (0.1975, 0.4025);
  success also needs the end effector more than ~0.042 m from the can (r_reach < 0.6), hence the retreat phase.
- models/assets/objects/can.xml: the can's bottom is 0.06 below its body origin and its top 0.04 above.
"""

from __future__ import annotations

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

# PickPlaceCan target quadrant centre (see the module docstring for where it comes from).
CAN_BIN_CENTER = np.array([0.1975, 0.4025])
CAN_BIN_FLOOR_Z = 0.8
LIFT_TABLE_Z = 0.8

# Measured on this controller: action 1.0 moves the end effector ~1 cm per step (20 Hz) and turns it ~5 deg/step.
POS_GAIN = 12.0  # action per metre of position error
ROT_GAIN = 2.0  # action per radian of orientation error


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a robosuite quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / max(np.linalg.norm(q), 1e-9)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of(q: np.ndarray) -> float:
    """Yaw (about world z) of a frame's x axis."""
    m = quat_to_mat(q)
    return float(np.arctan2(m[1, 0], m[0, 0]))


def wrap(angle: float, period: float = 2 * np.pi) -> float:
    """Angle wrapped into [-period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


class _PickExpert:
    """Shared machinery: a phase machine over position targets, orientation control, noise."""

    def __init__(self, rng: np.random.Generator, pos_noise: float = 0.06, rot_noise: float = 0.03):
        self.rng = rng
        self.pos_noise = pos_noise
        self.rot_noise = rot_noise
        self.phase = "approach"
        self.t_phase = 0
        self.yaw_target = 0.0

    # ---- helpers --------------------------------------------------------------------------------------------
    @staticmethod
    def _eef(obs) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(obs[OBS_STATE], dtype=np.float64)
        return s[0:3], s[3:7]

    def _goto(self, phase: str):
        self.phase, self.t_phase = phase, 0

    def _rotation(self, eef_quat: np.ndarray) -> np.ndarray:
        """Axis-angle action (world frame) that keeps the gripper pointing down and turns it to yaw_target."""
        m = quat_to_mat(eef_quat)
        z_axis = m[:, 2]  # the gripper's approach axis; down is (0, 0, -1)
        tilt = np.cross(z_axis, np.array([0.0, 0.0, -1.0]))
        yaw_err = wrap(self.yaw_target - yaw_of(eef_quat), np.pi)  # the parallel gripper is symmetric under 180 deg
        rot = ROT_GAIN * np.array([tilt[0], tilt[1], yaw_err])
        rot[2] = np.clip(rot[2], -0.6, 0.6)
        return rot

    def _yaw_error(self, eef_quat) -> float:
        return abs(wrap(self.yaw_target - yaw_of(eef_quat), np.pi))

    def _action(self, eef_pos, eef_quat, target, gripper: float, speed: float = 1.0) -> np.ndarray:
        pos = np.clip(POS_GAIN * (target - eef_pos), -speed, speed) + self.rng.normal(0.0, self.pos_noise, 3)
        rot = self._rotation(eef_quat) + self.rng.normal(0.0, self.rot_noise, 3)
        action = np.concatenate([pos, rot, [gripper]])
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _choose_yaw(self, eef_quat, object_yaw: float, symmetry: float):
        """Grasp yaw: the object-aligned yaw nearest the current one (mode 0) or that one plus 90 deg (mode 1)."""
        current = yaw_of(eef_quat)
        base = object_yaw + round((current - object_yaw) / symmetry) * symmetry if symmetry > 0 else current
        self.mode_yaw = int(self.rng.integers(2))
        self.yaw_target = wrap(base + self.mode_yaw * np.pi / 2 + self.rng.normal(0.0, 0.05))


class LiftExpert(_PickExpert):
    """Lift: hover above the cube, descend, close, lift. Two grasp yaws 90 degrees apart."""

    def reset(self, obs):
        rng = self.rng
        eef_pos, eef_quat = self._eef(obs)
        env_state = np.asarray(obs[OBS_ENV_STATE], dtype=np.float64)
        self._choose_yaw(eef_quat, yaw_of(env_state[3:7]), np.pi / 2)
        self.hover = rng.uniform(0.06, 0.10)
        self.grasp_dz = rng.uniform(-0.008, 0.002)
        self.xy_jitter = rng.normal(0.0, 0.003, 2)
        self.close_steps = int(rng.integers(6, 11))
        self.lift_z = LIFT_TABLE_Z + rng.uniform(0.12, 0.18)
        self._goto("approach")

    def act(self, obs) -> np.ndarray:
        eef_pos, eef_quat = self._eef(obs)
        cube = np.asarray(obs[OBS_ENV_STATE], dtype=np.float64)[0:3]
        grasp = cube + np.array([*self.xy_jitter, self.grasp_dz])
        self.t_phase += 1
        if self.phase == "approach":
            target = grasp + np.array([0.0, 0.0, self.hover])
            if (np.linalg.norm(target - eef_pos) < 0.02 and self._yaw_error(eef_quat) < 0.12) or self.t_phase > 80:
                self._goto("descend")
            return self._action(eef_pos, eef_quat, target, -1.0)
        if self.phase == "descend":
            if np.linalg.norm(grasp - eef_pos) < 0.008 or self.t_phase > 40:
                self._goto("close")
            return self._action(eef_pos, eef_quat, grasp, -1.0, speed=0.6)
        if self.phase == "close":
            if self.t_phase >= self.close_steps:
                self._goto("lift")
                self.lift_xy = eef_pos[:2].copy()
            return self._action(eef_pos, eef_quat, grasp, 1.0, speed=0.3)
        # lift (the env terminates at success; keep lifting and holding otherwise)
        target = np.array([*self.lift_xy, self.lift_z])
        return self._action(eef_pos, eef_quat, target, 1.0, speed=0.8)


class CanExpert(_PickExpert):
    """PickPlaceCan: grasp the can, carry it over the target bin by one of two routes, lower, release, retreat."""

    CAN_POS = slice(7, 10)

    def reset(self, obs):
        rng = self.rng
        eef_pos, eef_quat = self._eef(obs)
        self._choose_yaw(eef_quat, 0.0, 0.0)  # round can: yaw is a pure style mode (current or current + 90 deg)
        self.hover = rng.uniform(0.07, 0.11)
        self.grasp_dz = rng.uniform(0.012, 0.025)  # lower and the fingertips touch the bin floor
        self.xy_jitter = rng.normal(0.0, 0.003, 2)
        self.close_steps = int(rng.integers(6, 11))
        self.carry_z = rng.uniform(1.0, 1.05)
        self.route = int(rng.integers(2))  # 0: via the robot's side of the table, 1: via the far side
        self.via_x = (-0.08 if self.route == 0 else 0.22) + rng.normal(0.0, 0.02)
        self.via_y = 0.02 + rng.normal(0.0, 0.02)
        # Aim at the near half of the quadrant: its far corner is at the edge of the arm's reach at carry height.
        self.place_xy = CAN_BIN_CENTER - np.array([0.03, 0.035]) + rng.uniform(-0.025, 0.025, 2)
        self.place_z = CAN_BIN_FLOOR_Z + rng.uniform(0.10, 0.13)  # eef height when opening (can bottom ~5 cm up)
        self._goto("approach")

    def act(self, obs) -> np.ndarray:
        eef_pos, eef_quat = self._eef(obs)
        can = np.asarray(obs[OBS_ENV_STATE], dtype=np.float64)[self.CAN_POS]
        grasp = can + np.array([*self.xy_jitter, self.grasp_dz])
        self.t_phase += 1
        if self.phase in ("approach", "descend", "close", "lift"):
            return self._pick(eef_pos, eef_quat, grasp)
        return self._place(eef_pos, eef_quat)

    def _pick(self, eef_pos, eef_quat, grasp) -> np.ndarray:
        """approach -> descend -> close -> lift, above and around the can's grasp point."""
        if self.phase == "approach":
            target = grasp + np.array([0.0, 0.0, self.hover])
            if (np.linalg.norm(target - eef_pos) < 0.02 and self._yaw_error(eef_quat) < 0.15) or self.t_phase > 80:
                self._goto("descend")
            return self._action(eef_pos, eef_quat, target, -1.0)
        if self.phase == "descend":
            if (eef_pos[2] < grasp[2] + 0.008 and np.linalg.norm(grasp[:2] - eef_pos[:2]) < 0.01) or self.t_phase > 40:
                self._goto("close")
            return self._action(eef_pos, eef_quat, grasp, -1.0, speed=0.6)
        if self.phase == "close":
            if self.t_phase >= self.close_steps:
                self._goto("lift")
            return self._action(eef_pos, eef_quat, grasp, 1.0, speed=0.3)
        target = np.array([eef_pos[0], eef_pos[1], self.carry_z])  # lift
        if eef_pos[2] > self.carry_z - 0.03 or self.t_phase > 40:
            self._goto("via")
        return self._action(eef_pos, eef_quat, target, 1.0)

    def _place(self, eef_pos, eef_quat) -> np.ndarray:
        """via -> carry -> lower -> release -> retreat, over the target bin."""
        if self.phase == "via":
            target = np.array([self.via_x, self.via_y, self.carry_z])  # between the two bins (y = -0.25, 0.28)
            if np.linalg.norm(target[:2] - eef_pos[:2]) < 0.04 or self.t_phase > 50:
                self._goto("carry")
            return self._action(eef_pos, eef_quat, target, 1.0)
        if self.phase == "carry":
            target = np.array([*self.place_xy, self.carry_z - 0.03])
            if np.linalg.norm(target[:2] - eef_pos[:2]) < 0.025 or self.t_phase > 60:
                self._goto("lower")
            return self._action(eef_pos, eef_quat, target, 1.0)
        if self.phase == "lower":
            target = np.array([*self.place_xy, self.place_z])
            if eef_pos[2] < self.place_z + 0.01 or self.t_phase > 40:
                self._goto("release")
            return self._action(eef_pos, eef_quat, target, 1.0, speed=0.6)
        if self.phase == "release":
            target = np.array([*self.place_xy, self.place_z])
            if self.t_phase >= 6:
                self._goto("retreat")
            return self._action(eef_pos, eef_quat, target, -1.0, speed=0.3)
        target = np.array([*self.place_xy, self.carry_z])
        return self._action(eef_pos, eef_quat, target, -1.0)


def lift_expert(rng: np.random.Generator) -> LiftExpert:
    return LiftExpert(rng)


def can_expert(rng: np.random.Generator) -> CanExpert:
    return CanExpert(rng)
