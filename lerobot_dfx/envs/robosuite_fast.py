"""robosuite's arm control loop without its per-substep Python overhead, computing the very same numbers.

robosuite runs its controllers at every one of the 25 physics substeps of a 20 Hz step, and on a 2-core CPU that
loop is most of a RoboMimic run: a cProfile of one Lift env puts ~76% of a step in `FixedBaseRobot.control` and
only ~12% in MuJoCo's own `mj_step1`/`mj_step2`. Much of the loop is bookkeeping that gives the same answer every
substep or asks MuJoCo twice for one thing:
- `action_dim` (asserted on every substep) rebuilds the action limits from every part controller by array
  concatenation: it is fixed once the robot is built;
- the controllers look up their sites by name on every substep, and the reference update calls `mj_jacSite` four
  times (twice for the velocities, twice for the Jacobians) where one call gives both Jacobians.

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
    data = self.sim.data
    return np.array(data.site_xpos[sid]), np.array(data.site_xmat[sid].reshape([3, 3]))


def _cached_site(controller, name: str, sim) -> int:
    cache = controller.__dict__.setdefault("_dfx_site_ids", {})
    if name not in cache:
        cache[name] = sim.model.site_name2id(name)
    return cache[name]


def _update_single_reference(self, name: str, index: int):
    """Controller._update_single_reference with one mj_jacSite call for both Jacobians; the velocities are the same
    products jacp @ qvel and jacr @ qvel robosuite computes (from its own separate calls, which give equal arrays)."""
    sim, data = self.sim, self.sim.data
    sid = _cached_site(self, name, sim)
    jacp, jacr = np.zeros((3, sim.model.nv)), np.zeros((3, sim.model.nv))
    mujoco.mj_jacSite(sim.model._model, data._data, jacp, jacr, sid)
    qvel = data.qvel
    ref = slice(None) if self.num_ref_sites == 1 else index
    self.ref_pos[ref] = data.site_xpos[sid]
    self.ref_ori_mat[ref] = data.site_xmat[sid].reshape([3, 3])
    self.ref_pos_vel[ref] = np.dot(jacp, qvel)
    self.ref_ori_vel[ref] = np.dot(jacr, qvel)
    self.J_pos[ref] = jacp.reshape((3, -1))[:, self.qvel_index]
    self.J_ori[ref] = jacr.reshape((3, -1))[:, self.qvel_index]
    self.J_full[ref] = np.vstack([self.J_pos[ref], self.J_ori[ref]])
