"""Env faults: a step that raises or returns NaN ends the episode as truncated, the env is reset, the event is
counted (collector and evaluation), and the run goes on."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_dfx.envs import TASKS, TaskSpec, register_task
from lerobot_dfx.envs.faults import EnvFaultError, FaultTolerantEnv
from lerobot_dfx.envs.two_route import TwoRouteEnv


class FlakyTwoRoute(TwoRouteEnv):
    """The built-in task with injected faults: its `fail_at`-th step of every episode raises or returns NaN."""

    def __init__(self, mode="raise", fail_at=5, fail_resets=0, render_mode=None):
        super().__init__(render_mode=render_mode)
        self.mode, self.fail_at, self.fail_resets = mode, fail_at, fail_resets

    def reset(self, **kwargs):
        if self.fail_resets > 0:
            self.fail_resets -= 1
            raise RuntimeError("reset blew up")
        return super().reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if self._steps == self.fail_at:
            if self.mode == "raise":
                raise RuntimeError("mujoco: simulation unstable (QACC)")
            obs = {k: np.full_like(v, np.nan) for k, v in obs.items()}
        return obs, reward, terminated, truncated, info


@pytest.fixture()
def flaky_task():
    spec = register_task(TaskSpec("flaky_two_route", lambda render_mode=None, **kw: FlakyTwoRoute(**kw), 20, "test",
                                  "The built-in task with injected faults."))
    yield spec.name
    TASKS.pop(spec.name)


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_a_fault_ends_the_episode_as_truncated_with_the_last_good_observation(mode):
    env = FaultTolerantEnv(FlakyTwoRoute(mode=mode, fail_at=3))
    obs, _ = env.reset(seed=0)
    for _ in range(2):
        obs, *_ = env.step(np.zeros(2, np.float32))
    faulted, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert (terminated, truncated, reward) == (False, True, 0.0)
    assert info["env_fault"] and info["is_success"] is False and info["env_fault_reason"]
    assert all(np.array_equal(faulted[k], obs[k]) for k in obs)  # finite: the last good observation
    assert env.faults == 1
    env.reset()  # and the env goes on
    assert env.step(np.zeros(2, np.float32))[4]["env_fault"] is False


def test_a_reset_that_keeps_failing_raises_a_clear_error():
    with pytest.raises(EnvFaultError, match="could not be reset after 3 tries"):
        FaultTolerantEnv(FlakyTwoRoute(fail_resets=5)).reset(seed=0)
    env = FaultTolerantEnv(FlakyTwoRoute(fail_resets=2))  # two failures, then it works
    obs, info = env.reset(seed=0)
    assert np.isfinite(obs["observation.state"]).all() and info["env_fault"] is False


def test_the_vector_env_resets_a_faulted_env_and_reports_the_final_info(flaky_task):
    from lerobot_dfx.envs import make_vector_env

    venv = make_vector_env(flaky_task, 2, use_async=False)
    venv.reset(seed=0)
    for _ in range(5):  # the flaky task's default fault is at step 5
        obs, reward, terminated, truncated, info = venv.step(np.zeros((2, 2), np.float32))
    assert truncated.all() and not terminated.any()
    assert info["final_info"]["env_fault"].all()
    assert np.isfinite(obs["observation.state"]).all()  # already the next episode's first observation
    venv.close()


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_finetune_and_eval_count_faults_and_run_to_the_end(tiny_base_dir, tmp_path, flaky_task, mode):
    import json

    from lerobot_dfx.commands.evaluate import EvalConfig, evaluate
    from lerobot_dfx.commands.finetune import FinetuneConfig, finetune

    TASKS[flaky_task] = TaskSpec(flaky_task, lambda render_mode=None, **kw: FlakyTwoRoute(mode=mode, fail_at=10),
                                 20, "test", "faults")
    cfg = FinetuneConfig(task=flaky_task, total_env_steps=96, eval_every=96, eval_episodes=2, eval_n_envs=2,
                         n_envs=2, learning_starts=4, buffer_capacity=1000, output_dir=str(tmp_path / "run"))
    cfg.base.path = str(tiny_base_dir)
    cfg.algorithm.hidden, cfg.algorithm.ensemble_size, cfg.algorithm.batch_size = 16, 2, 4
    summary = finetune(cfg, progress=False)
    assert summary["env_steps"] == 96
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    # Every episode faults at its 10th step: 48 steps per agent = 4 faulted episodes each.
    assert rows[-1]["env_faults"] == 8 and rows[-1]["train_episodes"] == 8
    assert rows[-1]["eval_env_faults"] == 2
    report = evaluate(EvalConfig(task=flaky_task, episodes=3, n_envs=2, output="",
                                 policy=type(cfg.base)(path=str(tiny_base_dir))))
    assert report["env_faults"] == 3 and report["episodes"] == 3 and report["length_mean"] == 10
