"""Task registry: a task name -> a gymnasium env factory, made into a same-step-autoreset vector env.

Same-step autoreset is LeRobot's convention: when an agent's episode ends, the observation returned with it is
already the next episode's first one and the final observation sits in `info["final_obs"]`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym

from lerobot_dfx.errors import ConfigError

from .faults import FaultTolerantEnv


@dataclass(frozen=True)
class TaskSpec:
    name: str
    make: Callable[..., gym.Env]
    fps: int
    robot_type: str
    description: str
    expert: Callable | None = None  # (rng) -> expert with reset(obs) / act(obs)
    heavy: bool = False  # heavy envs run in subprocesses (AsyncVectorEnv)
    kwargs: dict = field(default_factory=dict)
    # What "better" means on the task: 'success' (rate over episodes) or 'return' (dense-reward tasks).
    metric: str = "success"
    family: str = "builtin"  # builtin, robomimic, bimanual, locomotion, lerobot


def _two_route(render_mode=None, **kwargs):
    from .two_route import TwoRouteConfig, TwoRouteEnv

    return TwoRouteEnv(TwoRouteConfig(**kwargs), render_mode=render_mode)


def _two_route_expert(rng):
    from .two_route import TwoRouteExpert

    return TwoRouteExpert(rng)


def _robosuite(render_mode=None, **kwargs):
    from .robosuite_env import RobosuiteEnv, RobosuiteTaskConfig

    return RobosuiteEnv(RobosuiteTaskConfig(**kwargs), render_mode=render_mode)


def _locomotion(render_mode=None, **kwargs):
    from .locomotion import LocomotionEnv

    return LocomotionEnv(render_mode=render_mode, **kwargs)


def _lerobot(render_mode=None, **kwargs):
    from .lerobot_envs import make_lerobot_env

    return make_lerobot_env(render_mode=render_mode, **kwargs)


TASKS: dict[str, TaskSpec] = {
    "two_route": TaskSpec(
        name="two_route",
        make=_two_route,
        fps=20,
        robot_type="planar_point_ee",
        description="Reach the green target through the open gap in the wall.",
        expert=_two_route_expert,
    ),
}


def register_task(spec: TaskSpec) -> TaskSpec:
    """Add a task to the registry (a plugin's own env, a DexMimicGen task, a real robot env)."""
    TASKS[spec.name] = spec
    return spec


def _robosuite_expert(factory_name):
    def make(rng):
        from . import robosuite_experts

        return getattr(robosuite_experts, factory_name)(rng)

    return make


# RoboMimic tasks (robomimic's time limits). Episodes end at the first success on CPU-sized runs (the reference runs
# to the time limit; success = any successful step either way): pass terminate_on_success=False for the reference.
for _name, _env, _steps, _text, _expert in (
    ("robomimic_lift", "Lift", 300, "Lift the cube.", "lift_expert"),
    ("robomimic_can", "PickPlaceCan", 300, "Pick the can and place it in its bin.", "can_expert"),
    ("robomimic_square", "NutAssemblySquare", 400, "Fit the square nut onto the square peg.", None),
    ("robomimic_tool_hang", "ToolHang", 700, "Assemble the frame and hang the tool on it.", None),
):
    register_task(TaskSpec(_name, _robosuite, 20, "panda", _text, heavy=True, family="robomimic",
                           expert=_robosuite_expert(_expert) if _expert else None,
                           kwargs=dict(env_name=_env, max_episode_steps=_steps, terminate_on_success=True)))

# Bimanual: robosuite's two-arm tasks, the stand-in for DexMimicGen (not installable here), 14-dim actions.
for _name, _env, _steps, _text in (
    ("two_arm_lift", "TwoArmLift", 400, "Lift the pot by its two handles with both arms."),
    ("two_arm_handover", "TwoArmHandover", 400, "Hand the hammer over from one arm to the other."),
    ("two_arm_transport", "TwoArmTransport", 700, "Transport the hammer from one bin to the other with two arms."),
):
    register_task(TaskSpec(_name, _robosuite, 20, "bimanual_panda", _text, heavy=True, family="bimanual",
                           kwargs=dict(env_name=_env, robots=("Panda", "Panda"), max_episode_steps=_steps,
                                       terminate_on_success=True)))

# gymnasium locomotion (v5), dense reward, score = return.
for _name, _env in (("hopper", "Hopper-v5"), ("walker2d", "Walker2d-v5"), ("halfcheetah", "HalfCheetah-v5")):
    register_task(TaskSpec(_name, _locomotion, 125 if _name != "halfcheetah" else 20, _name,
                           f"{_env}: move forward as fast as possible.", metric="return", family="locomotion",
                           kwargs=dict(env_id=_env)))

# LeRobot's own envs through lerobot.envs.make_env. PushT at 96x96 pixels, as lerobot/diffusion_pusht was trained.
register_task(TaskSpec("pusht", _lerobot, 10, "2d_pointer", "Push the T-shaped block onto the T-shaped target.",
                       family="lerobot", kwargs=dict(env_type="pusht", obs_type="pixels_agent_pos",
                                                     observation_height=96, observation_width=96)))
register_task(TaskSpec("pusht_keypoints", _lerobot, 10, "2d_pointer",
                       "Push the T-shaped block onto the T-shaped target.", family="lerobot",
                       kwargs=dict(env_type="pusht", obs_type="environment_state_agent_pos")))


def _robot(render_mode=None, **kwargs):
    from .robot_env import make_robot_task_env

    return make_robot_task_env(render_mode=render_mode, **kwargs)


# A real robot through LeRobot's robot env (lerobot.rl.gym_manipulator); needs --env_kwargs='{"config_path": ...}'.
register_task(TaskSpec("gym_manipulator", _robot, 10, "real_robot", "A real robot under LeRobot's robot env: the task "
                       "is whatever its teleoperator / reward classifier rewards.", family="robot"))


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}")
    return TASKS[name]


def accepted_env_kwargs(spec: TaskSpec) -> list[str]:
    """The env kwargs a task takes, where its factory is a known config dataclass (else empty: unknown)."""
    import dataclasses

    try:
        if spec.make is _two_route:
            from .two_route import TwoRouteConfig as config_cls
        elif spec.make is _robosuite:
            from .robosuite_env import RobosuiteTaskConfig as config_cls
        else:
            return []
    except ImportError:
        return []
    return [f.name for f in dataclasses.fields(config_cls)] + ["render_mode"]


def make_env(task: str, render_mode: str | None = None, **kwargs) -> gym.Env:
    spec = get_task(task)
    try:
        return spec.make(render_mode=render_mode, **{**spec.kwargs, **kwargs})
    except TypeError as err:
        if "unexpected keyword" not in str(err):
            raise
        accepted = accepted_env_kwargs(spec)
        unknown = sorted(set(kwargs) - set(accepted)) if accepted else sorted(kwargs)
        takes = f"it takes {', '.join(accepted)}; " if accepted else ""
        raise ConfigError(
            f"task {task!r} does not take env kwargs {unknown} ({err}); {takes}its defaults are {spec.kwargs}"
        ) from err
    except ValueError as err:
        if not kwargs:  # not the user's kwargs: a bug, keep the traceback
            raise
        raise ConfigError(f"task {task!r} rejected --env_kwargs {kwargs}: {err}") from err


def make_vector_env(task: str, n_envs: int, *, use_async: bool | None = None, render_frames: bool = False,
                    **kwargs) -> gym.vector.VectorEnv:
    """N copies of a task as one vector env with same-step autoreset (async by default for heavy envs).
    render_frames: each env renders (render_mode='rgb_array') into info['frame'] for `rl.videos`."""
    if n_envs < 1:
        raise ConfigError(f"n_envs must be >= 1, got {n_envs}")
    spec = get_task(task)
    if render_frames:
        from lerobot_dfx.rl.videos import RenderFrames

        fns = [lambda: RenderFrames(FaultTolerantEnv(make_env(task, **{**kwargs, "render_mode": "rgb_array"})))
               for _ in range(n_envs)]
    else:
        fns = [lambda: FaultTolerantEnv(make_env(task, **kwargs)) for _ in range(n_envs)]
    use_async = spec.heavy if use_async is None else use_async
    cls = gym.vector.AsyncVectorEnv if use_async and n_envs > 1 else gym.vector.SyncVectorEnv
    return cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def env_feature_shapes(venv) -> tuple[dict[str, tuple[int, ...]], tuple[int, ...]]:
    """The per-agent observation shapes {key: shape} and the action shape of a vector env."""
    obs_space = venv.single_observation_space
    obs_shapes = {k: tuple(s.shape) for k, s in obs_space.spaces.items()}
    return obs_shapes, tuple(venv.single_action_space.shape)
