"""Task registry: a task name -> a gymnasium env factory, made into a same-step-autoreset vector env.

Same-step autoreset is LeRobot's convention: when an agent's episode ends, the observation returned with it is
already the next episode's first one and the final observation sits in `info["final_obs"]`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym

from lerobot_dfx.errors import ConfigError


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


def _two_route(render_mode=None, **kwargs):
    from .two_route import TwoRouteConfig, TwoRouteEnv

    return TwoRouteEnv(TwoRouteConfig(**kwargs), render_mode=render_mode)


def _two_route_expert(rng):
    from .two_route import TwoRouteExpert

    return TwoRouteExpert(rng)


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


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}")
    return TASKS[name]


def make_env(task: str, render_mode: str | None = None, **kwargs) -> gym.Env:
    spec = get_task(task)
    return spec.make(render_mode=render_mode, **{**spec.kwargs, **kwargs})


def make_vector_env(task: str, n_envs: int, *, use_async: bool | None = None, **kwargs) -> gym.vector.VectorEnv:
    """N copies of a task as one vector env with same-step autoreset (async by default for heavy envs)."""
    if n_envs < 1:
        raise ConfigError(f"n_envs must be >= 1, got {n_envs}")
    spec = get_task(task)
    fns = [lambda: make_env(task, **kwargs) for _ in range(n_envs)]
    use_async = spec.heavy if use_async is None else use_async
    cls = gym.vector.AsyncVectorEnv if use_async and n_envs > 1 else gym.vector.SyncVectorEnv
    return cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
