"""Holding envs of a vector env (the fleet kept in step): a held env does not move, an active one steps exactly as
it would alone, with gymnasium's same-step autoreset (final_obs / final_info at an episode end)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lerobot_dfx.envs import make_env
from lerobot_dfx.envs.step_some import CHECKED, GymnasiumInternalsError, can_step_some, check_internals, step_some

LIMITS = (3, 4, 5)  # short episodes: autoresets happen while other envs are held
SAME_STEP = gym.vector.AutoresetMode.SAME_STEP


def vector(limits, cls=gym.vector.SyncVectorEnv):
    return cls([lambda t=t: make_env("two_route", max_episode_steps=t) for t in limits], autoreset_mode=SAME_STEP)


@pytest.mark.parametrize("cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_held_envs_wait_and_active_envs_step_as_alone(cls):
    venv, alone = vector(LIMITS, cls), [vector((t,)) for t in LIMITS]
    rng, ends = np.random.default_rng(0), 0
    try:
        obs, _ = venv.reset(seed=10)
        for i, one in enumerate(alone):
            single, _ = one.reset(seed=10 + i)
            assert all(np.array_equal(obs[k][i], single[k][0]) for k in obs)
        for _ in range(30):
            active = rng.random(len(LIMITS)) < 0.6
            actions = rng.uniform(-1, 1, (len(LIMITS), *venv.single_action_space.shape)).astype(np.float32)
            before = {k: v.copy() for k, v in obs.items()}
            obs, reward, terminated, truncated, info = step_some(venv, actions, active)
            for i, one in enumerate(alone):
                if not active[i]:  # held: its observation as it was, nothing happened
                    assert all(np.array_equal(obs[k][i], before[k][i]) for k in obs)
                    assert reward[i] == 0 and not terminated[i] and not truncated[i]
                    continue
                o, r, te, tr, inf = one.step(actions[i:i + 1])
                assert all(np.array_equal(obs[k][i], o[k][0]) for k in obs)
                assert (reward[i], terminated[i], truncated[i]) == (r[0], te[0], tr[0])
                if te[0] or tr[0]:
                    ends += 1
                    assert all(np.array_equal(info["final_obs"][i][k], inf["final_obs"][0][k]) for k in obs)
        assert ends >= 5, "too few episode ends while envs were held: the test would prove little"
    finally:
        venv.close()
        for one in alone:
            one.close()


def test_every_env_active_is_a_plain_step():
    a, b = vector(LIMITS), vector(LIMITS)
    a.reset(seed=3), b.reset(seed=3)
    actions = np.full((3, *a.single_action_space.shape), 0.5, np.float32)
    for _ in range(6):
        x, y = step_some(a, actions, np.ones(3, bool)), b.step(actions)
        assert all(np.array_equal(x[0][k], y[0][k]) for k in x[0]) and np.array_equal(x[1], y[1])


def test_only_same_step_gymnasium_vector_envs_can_hold():
    assert can_step_some(vector(LIMITS))
    next_step = gym.vector.SyncVectorEnv([lambda: make_env("two_route")])
    assert not can_step_some(next_step)
    with pytest.raises(TypeError, match="cannot hold envs"):
        step_some(next_step, np.zeros((1, 2), np.float32), np.zeros(1, bool))


# ---- the gymnasium internals step_some relies on (lerobot_dfx.envs.step_some's module docstring) ----------------

def test_pyproject_pins_gymnasium_to_the_range_whose_internals_were_checked():
    """The range in pyproject.toml is the one step_some's internals were read against, and it holds the installed
    gymnasium: moving the bound means checking the internals again (and updating CHECKED)."""
    import tomllib
    from pathlib import Path

    from packaging.requirements import Requirement

    deps = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["dependencies"]
    pinned = next(Requirement(d) for d in deps if Requirement(d).name == "gymnasium")
    assert pinned.specifier == Requirement(CHECKED).specifier
    assert gym.__version__ in pinned.specifier


@pytest.mark.parametrize("cls,kwargs", [(gym.vector.SyncVectorEnv, {}), (gym.vector.AsyncVectorEnv, {}),
                                        (gym.vector.AsyncVectorEnv, {"shared_memory": False})],
                         ids=["sync", "async", "async-no-shared-memory"])
def test_the_installed_gymnasium_has_the_internals_step_some_uses(cls, kwargs):
    venv = cls([lambda: make_env("two_route")] * 2, autoreset_mode=SAME_STEP, **kwargs)
    try:
        check_internals(venv)
        assert can_step_some(venv)
        if cls is gym.vector.SyncVectorEnv:  # per-env observations, per-env arrays it writes
            assert isinstance(venv._env_obs, list)
            for name in ("_rewards", "_terminations", "_truncations", "_autoreset_envs"):
                assert getattr(venv, name).shape == (2,), name
    finally:
        venv.close()


@pytest.mark.parametrize("shared_memory", [True, False])
def test_the_async_worker_answers_step_on_its_own_pipe_with_same_step_autoreset(shared_memory):
    """("step", action) to one worker's pipe: only that worker answers, ((obs, reward, terminated, truncated,
    info), True), obs None where it wrote its shared-memory slot, final_obs / final_info at an episode end."""
    venv = gym.vector.AsyncVectorEnv([lambda: make_env("two_route", max_episode_steps=2)] * 2,
                                     autoreset_mode=SAME_STEP, shared_memory=shared_memory)
    try:
        venv.reset(seed=0)
        action = np.zeros(venv.single_action_space.shape, np.float32)
        for step in range(2):
            venv.parent_pipes[0].send(("step", action))
            result, success = venv.parent_pipes[0].recv()
            assert success and isinstance(result, tuple) and len(result) == 5
            obs, reward, terminated, truncated, info = result
            assert (obs is None) == shared_memory
            assert not venv.parent_pipes[1].poll(0.2), "a held worker answered"
            if step == 1:  # the time limit: the worker reset in the same step
                assert truncated and {"final_obs", "final_info"} <= set(info)
    finally:
        venv.close()


def _same(x, y) -> bool:
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, np.ndarray) and x.dtype == object:
        return x.shape == y.shape and all(_same(a, b) for a, b in zip(x.ravel(), y.ravel(), strict=True))
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    return np.array_equal(x, y)


def test_the_replayed_sync_step_is_sync_vector_envs_own():
    """step_some's SyncVectorEnv path with every env in it gives what SyncVectorEnv.step gives and leaves the same
    state, across episode ends: a gymnasium whose step changed its same-step branch fails here."""
    from lerobot_dfx.envs.step_some import _sync_step

    own, replayed = vector(LIMITS), vector(LIMITS)
    own.reset(seed=5), replayed.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(8):
        actions = rng.uniform(-1, 1, (len(LIMITS), *own.single_action_space.shape)).astype(np.float32)
        expected = own.step(actions)
        n = len(LIMITS)
        reward, terminated, truncated = np.zeros(n), np.zeros(n, bool), np.zeros(n, bool)
        obs, info = _sync_step(replayed, actions, np.arange(n), reward, terminated, truncated)
        assert _same((obs, reward, terminated, truncated, info), expected)
        for name in ("_env_obs", "_observations", "_rewards", "_terminations", "_truncations", "_autoreset_envs"):
            assert _same(getattr(replayed, name), getattr(own, name)), name


def test_a_sync_vector_env_without_an_internal_is_a_loud_error():
    venv = vector(LIMITS)
    del venv._env_obs
    with pytest.raises(GymnasiumInternalsError, match=r"SyncVectorEnv has no _env_obs.*written against gymnasium"):
        step_some(venv, np.zeros((3, 2), np.float32), np.array([True, False, True]))

    class Resigned(gym.vector.SyncVectorEnv):
        def _add_info(self, infos, info, index, mask=None):  # a parameter more
            return infos

    with pytest.raises(GymnasiumInternalsError, match=r"Resigned._add_info takes \('infos', 'info', 'index', 'mask'\)"):
        can_step_some(Resigned([lambda: make_env("two_route")], autoreset_mode=SAME_STEP))


class _OldReplies:
    """A worker pipe whose 'step' replies are gym's old 4 values (obs, reward, done, info)."""

    def __init__(self, pipe):
        self.pipe = pipe

    def __getattr__(self, name):
        return getattr(self.pipe, name)

    def send(self, message):
        result, success = message
        if success and isinstance(result, tuple) and len(result) == 5:
            result = (result[0], result[1], result[2] or result[3], result[4])
        self.pipe.send((result, success))


def _old_reply_worker(index, env_fn, pipe, *rest):
    from gymnasium.vector.async_vector_env import _async_worker

    _async_worker(index, env_fn, _OldReplies(pipe), *rest)


def test_an_async_worker_answering_step_otherwise_is_a_loud_error():
    venv = gym.vector.AsyncVectorEnv([lambda: make_env("two_route")] * 2, autoreset_mode=SAME_STEP,
                                     worker=_old_reply_worker)
    try:
        venv.reset(seed=0)
        with pytest.raises(GymnasiumInternalsError, match=r"worker answered 'step' with 4 values"):
            step_some(venv, np.zeros((2, 2), np.float32), np.array([True, False]))
    finally:
        venv.close(terminate=True)
