"""Env faults do not stop a run: an env whose step raises (e.g. MuJoCo instability) or returns a non-finite
observation or reward ends its episode as *truncated* (not terminal: the fault says nothing about the task's value),
its last good observation is the final one, and the vector env's autoreset starts a new episode. The event is
flagged in the step's info (`env_fault`, with the reason) so collectors and evaluators count it.

A reset that keeps failing is not recoverable: after `max_reset_tries` it raises `EnvFaultError`.
"""

from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np

from lerobot_dfx.errors import DfxError

log = logging.getLogger(__name__)


class EnvFaultError(DfxError):
    """An env could not be reset after a fault."""


def _finite(value) -> bool:
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    array = np.asarray(value)
    return not np.issubdtype(array.dtype, np.floating) or bool(np.isfinite(array).all())


class FaultTolerantEnv(gym.Wrapper):
    def __init__(self, env: gym.Env, max_reset_tries: int = 3):
        super().__init__(env)
        self.max_reset_tries = max_reset_tries
        self._last_obs = None
        self.faults = 0

    def reset(self, **kwargs):
        for attempt in range(1, self.max_reset_tries + 1):
            try:
                obs, info = self.env.reset(**kwargs)
            except Exception as err:  # noqa: BLE001 - any env error is a fault
                log.warning("env reset raised %s: %s (attempt %d/%d)", type(err).__name__, err, attempt,
                            self.max_reset_tries)
                continue
            if _finite(obs):
                self._last_obs = obs
                return obs, {**info, "env_fault": False}
            log.warning("env reset returned a non-finite observation (attempt %d/%d)", attempt, self.max_reset_tries)
        raise EnvFaultError(f"the env could not be reset after {self.max_reset_tries} tries (see the warnings above)")

    def step(self, action):
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except Exception as err:  # noqa: BLE001
            return self._fault(f"step raised {type(err).__name__}: {err}")
        if not (_finite(obs) and np.isfinite(reward)):
            return self._fault("step returned a non-finite observation or reward")
        self._last_obs = obs
        return obs, reward, terminated, truncated, {**info, "env_fault": False}

    def _fault(self, reason: str):
        self.faults += 1
        log.warning("env fault, episode ends as truncated: %s", reason)
        return self._last_obs, 0.0, False, True, {"is_success": False, "env_fault": True, "env_fault_reason": reason}
