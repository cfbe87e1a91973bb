"""Step some envs of a gymnasium vector env and hold the others, with same-step autoreset.

A fleet kept in step (`FinetuneConfig.fleet_in_step`, see `lerobot_dfx.rl.collector`) lets an agent whose episode
ended mid-chunk wait until the others' chunks end, as the DSRL reference's chunk-level vector env does. Gymnasium's
vector envs step every env at once, so this steps the active ones through the vector env's own parts: the envs of a
`SyncVectorEnv`, the worker pipes of an `AsyncVectorEnv` (whose workers do the same-step autoreset and write the
observation to shared memory, where a held env's slot keeps its value). A held env returns its current observation,
reward 0, neither terminated nor truncated, and no info entry. With every env active it is `venv.step`.

These parts are gymnasium internals (not its public API): `check_internals` checks that the vector env still has
each one with the shape relied on, at first use (`can_step_some`, `step_some`), and the worker's reply to "step" is
checked as it comes, so a gymnasium that changed them fails here, loudly, naming what changed, instead of a fleet
silently stepping wrong. They were read unchanged in gymnasium 1.1.1 to 1.3.0 and run on 1.4.0 (pyproject.toml's
range); tests/test_step_some.py runs the checks on the installed gymnasium.

    SyncVectorEnv   .envs[i].step / .reset, ._env_obs (per-env observations), ._observations (the batch),
                    ._rewards / ._terminations / ._truncations / ._autoreset_envs [N], ._add_info, .copy
    AsyncVectorEnv  .parent_pipes[i]: send(("step", action)) -> recv() ((obs, reward, terminated, truncated, info),
                    success), the worker doing the same-step autoreset and (shared_memory) writing obs to its slot,
                    obs None; .observations, ._assert_is_running(), ._raise_if_errors(successes), ._add_info, .copy
"""

from __future__ import annotations

import functools
import inspect
from copy import deepcopy

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import concatenate, iterate

from lerobot_dfx.errors import DfxError

CHECKED = "gymnasium>=1.1.1,<1.5"  # the versions whose internals below were read (pyproject.toml's range)
# name -> the parameters (after self) step_some calls it with, positionally
METHODS = {
    gym.vector.SyncVectorEnv: {"_add_info": ("vector_infos", "env_info", "env_num")},
    gym.vector.AsyncVectorEnv: {"_add_info": ("vector_infos", "env_info", "env_num"), "_assert_is_running": (),
                                "_raise_if_errors": ("successes",)},
}
# attributes read or written, and those that must be per-env sequences of length num_envs
ATTRIBUTES = {
    gym.vector.SyncVectorEnv: ("envs", "_env_obs", "_observations", "_rewards", "_terminations", "_truncations",
                               "_autoreset_envs", "copy", "single_observation_space"),
    gym.vector.AsyncVectorEnv: ("parent_pipes", "shared_memory", "observations", "observation_space",
                                "single_observation_space", "copy"),
}
PER_ENV = {
    gym.vector.SyncVectorEnv: ("envs", "_env_obs", "_rewards", "_terminations", "_truncations", "_autoreset_envs"),
    gym.vector.AsyncVectorEnv: ("parent_pipes",),
}


class GymnasiumInternalsError(DfxError):
    """The installed gymnasium changed a vector-env internal step_some relies on."""


def _fail(what: str) -> GymnasiumInternalsError:
    return GymnasiumInternalsError(f"gymnasium {gym.__version__}: {what}; lerobot-dfx's step_some (the fleet kept in "
                                   f"step) was written against {CHECKED} (pip install '{CHECKED}')")


def _base_class(venv) -> type:
    return gym.vector.SyncVectorEnv if isinstance(venv, gym.vector.SyncVectorEnv) else gym.vector.AsyncVectorEnv


@functools.cache
def _check_methods(cls: type, base: type) -> None:
    """The methods step_some calls exist on cls with the parameters it passes (per class, once)."""
    for name, params in METHODS[base].items():
        method = getattr(cls, name, None)
        if not callable(method):
            raise _fail(f"{cls.__name__}.{name} is gone")
        got = tuple(inspect.signature(method).parameters)[1:]
        if got != params:
            raise _fail(f"{cls.__name__}.{name} takes {got}, step_some passes {params}")


def check_internals(venv) -> None:
    """GymnasiumInternalsError unless `venv` (a SyncVectorEnv or AsyncVectorEnv) has the internals step_some uses,
    with the shapes it relies on (see the module docstring)."""
    base = _base_class(venv)
    _check_methods(type(venv), base)
    missing = [a for a in ATTRIBUTES[base] if not hasattr(venv, a)]
    if missing:
        raise _fail(f"{type(venv).__name__} has no {', '.join(missing)}")
    for name in PER_ENV[base]:
        if len(getattr(venv, name)) != venv.num_envs:
            raise _fail(f"{type(venv).__name__}.{name} is no longer one entry per env")


def can_step_some(venv) -> bool:
    """Whether `step_some` can hold envs of this vector env (gymnasium's own, with same-step autoreset); for one
    that is, GymnasiumInternalsError if the installed gymnasium changed the internals step_some uses."""
    if not (isinstance(venv, (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv))
            and venv.autoreset_mode == AutoresetMode.SAME_STEP):
        return False
    check_internals(venv)  # a changed gymnasium fails where holding is planned, not mid-run
    return True


def step_some(venv, actions: np.ndarray, active: np.ndarray):
    """`venv.step(actions)` for the envs where `active` [N] is True; the others are held (not stepped)."""
    if active.all():
        return venv.step(actions)
    if not can_step_some(venv):
        raise TypeError(f"cannot hold envs of a {type(venv).__name__}: a gymnasium SyncVectorEnv or AsyncVectorEnv "
                        "with same-step autoreset is needed")
    idx = np.flatnonzero(active)
    reward, terminated, truncated = np.zeros(venv.num_envs), np.zeros(venv.num_envs, bool), np.zeros(venv.num_envs, bool)
    if isinstance(venv, gym.vector.SyncVectorEnv):
        obs, infos = _sync_step(venv, actions, idx, reward, terminated, truncated)
    else:
        obs, infos = _async_step(venv, actions, idx, reward, terminated, truncated)
    return (deepcopy(obs) if venv.copy else obs), reward, terminated, truncated, infos


def _sync_step(venv: gym.vector.SyncVectorEnv, actions, idx, reward, terminated, truncated):
    """SyncVectorEnv.step's same-step branch, for the envs in idx."""
    infos = {}
    for i in idx:
        venv._env_obs[i], reward[i], terminated[i], truncated[i], env_info = venv.envs[i].step(actions[i])
        if terminated[i] or truncated[i]:
            infos = venv._add_info(infos, {"final_obs": venv._env_obs[i], "final_info": env_info}, i)
            venv._env_obs[i], env_info = venv.envs[i].reset()
        infos = venv._add_info(infos, env_info, i)
    venv._observations = concatenate(venv.single_observation_space, venv._env_obs, venv._observations)
    venv._rewards, venv._terminations, venv._truncations = reward.copy(), terminated.copy(), truncated.copy()
    venv._autoreset_envs = terminated | truncated
    return venv._observations, infos


def _async_step(venv: gym.vector.AsyncVectorEnv, actions, idx, reward, terminated, truncated):
    """AsyncVectorEnv.step_async + step_wait, for the workers in idx (the others' pipes stay idle)."""
    venv._assert_is_running()
    for i in idx:
        venv.parent_pipes[i].send(("step", actions[i]))
    infos, successes = {}, [True] * venv.num_envs
    per_env = None if venv.shared_memory else list(iterate(venv.observation_space, venv.observations))
    for i in idx:
        result, successes[i] = venv.parent_pipes[i].recv()
        if successes[i]:
            if not (isinstance(result, tuple) and len(result) == 5):
                got = f"{len(result)} values" if isinstance(result, tuple) else type(result).__name__
                raise _fail(f"the AsyncVectorEnv worker answered 'step' with {got}, not (obs, reward, terminated, "
                            "truncated, info)")
            obs_i, reward[i], terminated[i], truncated[i], env_info = result
            infos = venv._add_info(infos, env_info, i)
            if per_env is not None:
                per_env[i] = obs_i
    venv._raise_if_errors(successes)  # it counts the failures as num_envs - successes: held envs count as fine
    if per_env is not None:
        venv.observations = concatenate(venv.single_observation_space, per_env, venv.observations)
    return venv.observations, infos
