"""Step some envs of a gymnasium vector env and hold the others, with same-step autoreset.

A fleet kept in step (`FinetuneConfig.fleet_in_step`, see `lerobot_dfx.rl.collector`) lets an agent whose episode
ended mid-chunk wait until the others' chunks end, as the DSRL reference's chunk-level vector env does. Gymnasium's
vector envs step every env at once, so this steps the active ones through the vector env's own parts: the envs of a
`SyncVectorEnv`, the worker pipes of an `AsyncVectorEnv` (whose workers do the same-step autoreset and write the
observation to shared memory, where a held env's slot keeps its value). A held env returns its current observation,
reward 0, neither terminated nor truncated, and no info entry. With every env active it is `venv.step`.
"""

from __future__ import annotations

from copy import deepcopy

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import concatenate, iterate


def can_step_some(venv) -> bool:
    """Whether `step_some` can hold envs of this vector env (gymnasium's own, with same-step autoreset)."""
    return (isinstance(venv, (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv))
            and venv.autoreset_mode == AutoresetMode.SAME_STEP)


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
            obs_i, reward[i], terminated[i], truncated[i], env_info = result
            infos = venv._add_info(infos, env_info, i)
            if per_env is not None:
                per_env[i] = obs_i
    venv._raise_if_errors(successes)  # it counts the failures as num_envs - successes: held envs count as fine
    if per_env is not None:
        venv.observations = concatenate(venv.single_observation_space, per_env, venv.observations)
    return venv.observations, infos
