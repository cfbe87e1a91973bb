"""Running chunked policies on a vector env: every agent plans a chunk when its previous one is used up or its
episode ended (the rest of a chunk is dropped at an episode end), and agents that need a chunk at the same step
are planned in one batched call.

Evaluation gives each env a fixed quota of episodes decided up front, so short (often successful) episodes do
not get over-counted by envs that finish early. An env past its quota is stepped with zero actions (a vector env
steps all its envs) and plans no chunks: the base calls cover the episodes still running only.

The envs decide together (`decide_together`, where the vector env can hold envs): an env whose episode has just
begun waits, held, for the step at which the other envs' chunks end, and plans with them. Episodes end at different
steps, so envs left to themselves drift into every phase of the chunk and nearly every env step makes its own
small base call, which at a few rows costs about what a call for all of them does (the base is latency-bound
there). Waiting costs an env at most chunk - 1 held steps per episode and changes no episode: a held env is not
stepped, and its chunk is planned from its own history either way (a deterministic policy gives the same episodes;
a stochastic one draws its noise in other batches). docs/benchmarks.md has the measured speedup.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from lerobot_dfx.devices import randn
from lerobot_dfx.envs.step_some import can_step_some, step_some
from lerobot_dfx.policies.frozen_base import FrozenBase, ObservationHistory
from lerobot_dfx.timing import charge
from lerobot_dfx.utils import wilson_interval


class ChunkPolicy(Protocol):
    """Maps an observation history {key: [B, n_obs, D]} to env-space action chunks [B, chunk, A]."""

    n_obs_steps: int

    def act(self, observation: dict[str, torch.Tensor]) -> np.ndarray: ...


class BasePolicy:
    """The frozen base fed N(0, I) noise: the pretrained policy as-is (what BC-SR samples from)."""

    def __init__(self, base: FrozenBase, seed: int = 0):
        self.base = base
        self.n_obs_steps = base.n_obs_steps
        self.generator = torch.Generator().manual_seed(seed)

    def initial_noise(self, batch: int) -> Tensor:
        """The base's initial noise for `batch` observations: N(0, I) [batch, H, A] (a subclass may draw another)."""
        return randn((batch, *self.base.noise_shape), self.generator, self.base.device)

    def act(self, observation):
        noise = self.initial_noise(next(iter(observation.values())).shape[0])
        return self.base.to_env_action(self.base.sample(observation, noise)).cpu().numpy()


def final_info_value(info: dict, key: str, index: int, default=False):
    """A value of an env's last step before same-step autoreset (gymnasium puts it in info['final_info'])."""
    final = info.get("final_info", {})
    if key in final and final.get(f"_{key}", np.ones(1, bool))[index]:
        return final[key][index]
    if key in info:
        return info[key][index]
    return default


def episode_quota(num_episodes: int, n_envs: int) -> np.ndarray:
    """Each env's fixed share of the episodes, decided up front."""
    return np.array([num_episodes // n_envs + (i < num_episodes % n_envs) for i in range(n_envs)])


@dataclass
class EpisodeResult:
    env_index: int
    success: bool
    episode_return: float
    length: int
    env_fault: bool = False  # the episode was ended by an env fault (envs/faults.py), not by the task


def waiting_to_decide(need: list[int], queues: list[list], lengths: np.ndarray, running: np.ndarray) -> list[int]:
    """The envs of `need` that wait for the others' next decision: all of them when only episodes that have just
    begun need a chunk while some running env is still mid-chunk, else none (they plan now, with the others)."""
    due = [i for i in need if lengths[i] > 0]  # a chunk used up mid-episode: the fleet's decision step
    mid_chunk = any(queues[i] for i in np.flatnonzero(running))
    return list(need) if need and not due and mid_chunk else []


def run_episodes(policy: ChunkPolicy, venv, num_episodes: int, seed: int, obs_keys: tuple[str, ...],
                 progress: str | None = None, decide_together: bool = True) -> list[EpisodeResult]:
    """num_episodes episodes of the policy on the vector env, each env running a fixed share of them (envs that
    finish early do not bias the rate). progress: a label for a progress bar of the episodes (None: no bar).
    decide_together: envs whose episode has just begun wait for the others' decision step (module docstring);
    ignored where the vector env cannot hold envs."""
    from tqdm import tqdm

    bar = tqdm(total=num_episodes, desc=progress, unit="ep", leave=False, disable=progress is None, mininterval=1.0)
    n = venv.num_envs
    quota = episode_quota(num_episodes, n)
    finished = np.zeros(n, dtype=int)
    obs, _ = venv.reset(seed=seed)
    history = ObservationHistory(policy.n_obs_steps, keys=obs_keys)
    history.reset(obs)
    queues: list[list[np.ndarray]] = [[] for _ in range(n)]
    returns, lengths = np.zeros(n), np.zeros(n, dtype=int)
    results: list[EpisodeResult] = []
    idle = np.zeros(venv.single_action_space.shape, dtype=np.float32)  # what an env past its quota is stepped with
    can_hold = can_step_some(venv)
    together = decide_together and can_hold
    while (finished < quota).any():
        running = finished < quota
        need = [i for i in range(n) if not queues[i] and running[i]]  # no chunks for envs past quota
        waiting = np.zeros(n, dtype=bool)
        if together:
            waiting[waiting_to_decide(need, queues, lengths, running)] = True
            need = [i for i in need if not waiting[i]]
        if need:
            hist = history.get()
            chunks = policy.act({k: v[need] for k, v in hist.items()})
            for j, i in enumerate(need):
                queues[i] = list(chunks[j])
        actions = np.stack([queues[i].pop(0) if queues[i] else idle for i in range(n)]).astype(np.float32)
        active = running & ~waiting
        # Envs past their quota are held, not stepped, where the vector env can hold them (a wrapped one, e.g. the
        # video recorder, steps them with `idle`): their episodes are never counted either way.
        with charge("env"):
            obs, reward, terminated, truncated, info = (step_some(venv, actions, active) if can_hold
                                                        else venv.step(actions))
        returns += reward
        lengths[active] += 1
        ended = terminated | truncated
        for i in np.flatnonzero(ended):
            if finished[i] < quota[i]:
                success = bool(final_info_value(info, "is_success", i, default=terminated[i]))
                fault = bool(final_info_value(info, "env_fault", i, default=False))
                results.append(EpisodeResult(int(i), success, float(returns[i]), int(lengths[i]), fault))
                finished[i] += 1
                bar.update(1)
            returns[i], lengths[i], queues[i] = 0.0, 0, []
        history.push(obs, episode_start=ended | waiting)  # a waiting env's history stays its first observation
    bar.close()
    return results


def summarize(results: list[EpisodeResult]) -> dict:
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, len(results))
    returns = np.array([r.episode_return for r in results])
    return {
        "episodes": len(results),
        "success_rate": k / max(1, len(results)),
        "success_ci95": [lo, hi],
        "return_mean": float(returns.mean()) if len(results) else 0.0,
        "return_std": float(returns.std()) if len(results) else 0.0,
        "length_mean": float(np.mean([r.length for r in results])) if results else 0.0,
        "env_faults": sum(r.env_fault for r in results),
    }
