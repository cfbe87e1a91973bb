"""robosuite's arm control loop without its per-substep Python overhead, computing the very same numbers.

robosuite runs its controllers at every one of the 25 physics substeps of a 20 Hz step, and on a 2-core CPU that
loop is most of a RoboMimic run: a cProfile of one Lift env puts ~76% of a step in `FixedBaseRobot.control` and
only ~12% in MuJoCo's own `mj_step1`/`mj_step2`. Much of the loop is bookkeeping that gives the same answer every
substep or asks MuJoCo twice for one thing:
- `action_dim` (asserted on every substep) rebuilds the action limits from every part controller by array
  concatenation: it is fixed once the robot is built;
- the controllers look up their sites by name on every substep, and the reference update calls `mj_jacSite` four
  times (twice for the velocities, twice for the Jacobians) where one call gives both Jacobians;
- between two policy steps (24 of every 25 substeps) a robot's control only runs its part controllers and clips
  their outputs: robosuite does it through two rounds of base-pose updates, per-part name lookups, properties and
  `np.cross` (slow for 3-vectors); the lean substep (`_substep_control`, for the operational-space arm and the
  simple gripper without interpolators, the RoboMimic setup) does the same arithmetic without them. Policy steps,
  which also set goals and record proprioception, stay robosuite's own.

`speed_up(suite_env)` replaces those on the env's own robot and controller instances (not robosuite's classes),
with values equal bit for bit: the same MuJoCo calls on the same data, the same numpy operations in the same
order (`tests/test_robosuite_fast.py` steps a patched and a plain env side by side and compares every observation
exactly). robosuite rebuilds its controllers at every reset, so `RobosuiteEnv` applies it after each.
`scripts/bench_robosuite_step.py` measures it.
"""

from __future__ import annotations

import types

import mujoco
import numpy as np
from robosuite.controllers.composite.composite_controller import CompositeController
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.robots.fixed_base_robot import FixedBaseRobot
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices

_PATCHED = "_dfx_fast"  # marks a patched instance


def speed_up(suite_env) -> None:
    """Patch the robots and controllers of a robosuite env (after its construction or a reset); idempotent."""
    for robot in suite_env.robots:
        _fix_action_dim(robot)
        composite = robot.composite_controller
        if composite is not None and not getattr(composite, _PATCHED, False):
            composite.get_controller_base_pose = types.MethodType(_controller_base_pose, composite)
            setattr(composite, _PATCHED, True)
        for controller in robot.part_controllers.values():
            if getattr(controller, "ref_name", None) is not None and not getattr(controller, _PATCHED, False):
                controller._update_single_reference = types.MethodType(_update_single_reference, controller)
                setattr(controller, _PATCHED, True)
        _lean_substeps(robot)


def _fix_action_dim(robot) -> None:
    """Give the robot a class whose action_dim is the number it has now (a property of robosuite's robot class
    that recomputes the limits of every part on each read)."""
    cls = type(robot)
    if getattr(cls, _PATCHED, False):
        return
    robot.__class__ = type(cls.__name__, (cls,), {"action_dim": robot.action_dim, _PATCHED: True,
                                                   "__module__": cls.__module__})


def _controller_base_pose(self, controller_name):
    """CompositeController.get_controller_base_pose: the part's center site pose (copies, as robosuite's)."""
    controller = self.part_controllers[controller_name]
    sid = _cached_site(controller, f"{controller.naming_prefix}{controller.part_name}_center", self.sim)
    data = self.sim.data._data
    return np.array(data.site_xpos[sid]), np.array(data.site_xmat[sid].reshape([3, 3]))


def _cached_site(controller, name: str, sim) -> int:
    cache = controller.__dict__.setdefault("_dfx_site_ids", {})
    if name not in cache:
        cache[name] = sim.model.site_name2id(name)
    return cache[name]


def _update_single_reference(self, name: str, index: int):
    """Controller._update_single_reference with one mj_jacSite call for both Jacobians; the velocities are the same
    products jacp @ qvel and jacr @ qvel robosuite computes (from its own separate calls, which give equal arrays)."""
    data = self.sim.data._data
    sid = _cached_site(self, name, self.sim)
    jacp, jacr = _site_jacobians(self.sim, sid)
    ref = slice(None) if self.num_ref_sites == 1 else index
    self.ref_pos[ref] = data.site_xpos[sid]
    self.ref_ori_mat[ref] = data.site_xmat[sid].reshape([3, 3])
    self.ref_pos_vel[ref] = np.dot(jacp, data.qvel)
    self.ref_ori_vel[ref] = np.dot(jacr, data.qvel)
    self.J_pos[ref] = jacp.reshape((3, -1))[:, self.qvel_index]
    self.J_ori[ref] = jacr.reshape((3, -1))[:, self.qvel_index]
    self.J_full[ref] = np.vstack([self.J_pos[ref], self.J_ori[ref]])


def _lean_substeps(robot) -> None:
    """Give each part controller of a kind the lean code computes exactly as robosuite does (the OSC arm, the
    simple gripper) a lean run_controller, and a fixed-base robot with a plain composite controller the lean
    between-policy-steps control. Called after every reset: robosuite keeps the robot but builds new controllers."""
    composite = robot.composite_controller
    for controller in composite.part_controllers.values() if composite is not None else ():
        if type(controller) is OperationalSpaceController:
            _lean_osc(controller)
        elif type(controller) is SimpleGripController:
            _lean_gripper(controller)
    plain = (composite is not None and type(composite).run_controller is CompositeController.run_controller
             and type(composite).update_state is CompositeController.update_state)
    if isinstance(robot, FixedBaseRobot) and plain and "control" not in robot.__dict__:
        ctrlrange, index = robot.sim.model.actuator_ctrlrange, robot._ref_actuators_indexes_dict
        robot._dfx_ranges = {name: (ctrlrange[i, 0], ctrlrange[i, 1], i) for name, i in index.items()}
        robot.control = types.MethodType(_substep_control, robot)


def _substep_control(self, action, policy_step=False):
    """FixedBaseRobot.control: on a policy step robosuite's own; between them its arithmetic without the layers
    (the arms' origins, each enabled part's run_controller, clipped to its actuators' ranges)."""
    if policy_step:
        return type(self).control(self, action, policy_step=True)
    composite = self.composite_controller
    for arm in self.arms:
        composite.part_controllers[arm].update_origin(*composite.get_controller_base_pose(arm))
    ctrl = self.sim.data._data.ctrl
    for name, controller in composite.part_controllers.items():
        if self._enabled_parts.get(name, False):
            low, high, index = self._dfx_ranges[name]
            ctrl[index] = np.clip(controller.run_controller(), low, high)


def _lean_osc(controller) -> None:
    """Patch an OSC arm whose goals are in its base frame and not interpolated (others keep robosuite's)."""
    if (controller.interpolator_pos is not None or controller.interpolator_ori is not None
            or controller.input_ref_frame != "base" or controller.num_ref_sites != 1):
        return
    center = f"{controller.naming_prefix}{controller.part_name}_center"
    controller._dfx_center = controller.sim.model.site_name2id(center)
    controller.run_controller = types.MethodType(_osc_run_controller, controller)


def _osc_run_controller(self):
    """OperationalSpaceController.run_controller for goals in the base frame without interpolators: the same numpy
    operations on the same inputs, in the same order."""
    if self.new_update:
        _osc_update(self)
    desired_world_pos = self.origin_pos + np.dot(self.origin_ori, self.goal_pos)
    ori_error = _orientation_error(np.dot(self.origin_ori, self.goal_ori), self.ref_ori_mat)
    position_error = desired_world_pos - self.ref_pos
    base_pos_vel, base_ori_vel = _site_velocities(self.sim, self._dfx_center)
    vel_pos_error = -(self.ref_pos_vel - base_pos_vel)
    desired_force = np.multiply(position_error, self.kp[0:3]) + np.multiply(vel_pos_error, self.kd[0:3])
    vel_ori_error = -(self.ref_ori_vel - base_ori_vel)
    desired_torque = np.multiply(ori_error, self.kp[3:6]) + np.multiply(vel_ori_error, self.kd[3:6])
    lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
        self.mass_matrix, self.J_full, self.J_pos, self.J_ori)
    if self.uncoupling:
        decoupled_wrench = np.concatenate([np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)])
    else:
        decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
    self.torques = np.dot(self.J_full.T, decoupled_wrench) + self.sim.data._data.qfrc_bias[self.qvel_index]
    self.torques += nullspace_torques(self.mass_matrix, nullspace_matrix, self.initial_joint, self.joint_pos,
                                      self.joint_vel)
    self.new_update = True
    return self.torques


def _osc_update(self) -> None:
    """Controller.update (not forced) on MuJoCo's own data, without robosuite's per-field property wrappers: the
    reference site's state and Jacobians, the joints, and the arm's block of the mass matrix."""
    if not self.lite_physics:
        self.sim.forward()
    self._update_single_reference(self.ref_name, 0)
    model, data = self.sim.model._model, self.sim.data._data
    self.joint_pos = np.array(data.qpos[self.qpos_index])
    self.joint_vel = np.array(data.qvel[self.qvel_index])
    mass_matrix = np.ndarray(shape=(model.nv, model.nv), dtype=np.float64, order="C")
    mujoco.mj_fullM(model, mass_matrix, data.qM)
    mass_matrix = np.reshape(mass_matrix, (len(data.qvel), len(data.qvel)))
    self.mass_matrix = mass_matrix[self.qvel_index, :][:, self.qvel_index]
    self.new_update = False


def _site_jacobians(sim, sid: int) -> tuple[np.ndarray, np.ndarray]:
    """A site's position and rotation Jacobians (3 x nv each) from one mj_jacSite call."""
    jacp, jacr = np.zeros((3, sim.model.nv)), np.zeros((3, sim.model.nv))
    mujoco.mj_jacSite(sim.model._model, sim.data._data, jacp, jacr, sid)
    return jacp, jacr


def _site_velocities(sim, sid: int) -> tuple[np.ndarray, np.ndarray]:
    """A site's linear and angular velocity, jacp @ qvel and jacr @ qvel (robosuite's get_site_xvelp / xvelr)."""
    jacp, jacr = _site_jacobians(sim, sid)
    qvel = sim.data._data.qvel
    return np.dot(jacp, qvel), np.dot(jacr, qvel)


def _orientation_error(desired: np.ndarray, current: np.ndarray) -> np.ndarray:
    """robosuite's control_utils.orientation_error, 0.5 * sum_i cross(current[:, i], desired[:, i]), with the cross
    products written out: np.cross computes each entry as a * b - c * d in float64 too, so the values are equal."""
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = current.tolist()
    (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = desired.tolist()
    return np.array([
        0.5 * (((c10 * d20 - c20 * d10) + (c11 * d21 - c21 * d11)) + (c12 * d22 - c22 * d12)),
        0.5 * (((c20 * d00 - c00 * d20) + (c21 * d01 - c01 * d21)) + (c22 * d02 - c02 * d22)),
        0.5 * (((c00 * d10 - c10 * d00) + (c01 * d11 - c11 * d01)) + (c02 * d12 - c12 * d02)),
    ])


def _lean_gripper(controller) -> None:
    """Patch a simple gripper without an interpolator: its actuator scaling computed once (fixed per controller)."""
    if controller.interpolator is not None:
        return
    ctrl_range = np.stack([controller.actuator_min, controller.actuator_max], axis=-1)
    controller._dfx_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
    controller._dfx_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
    controller.run_controller = types.MethodType(_gripper_run_controller, controller)


def _gripper_run_controller(self):
    """SimpleGripController.run_controller without an interpolator, with its cached scaling."""
    if self.goal_qvel is None:
        self.set_goal(np.zeros(self.control_dim))
    self.update()
    desired_qvel = np.array(self.goal_qvel)
    self.vels = self._dfx_bias + self._dfx_weight * desired_qvel if self.use_action_scaling else desired_qvel
    self.new_update = True
    return self.vels
