"""The scripted RoboMimic experts: valid actions, reproducible episodes, two modes, and demos recorded with them."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from lerobot_dfx.envs import get_task, make_env  # noqa: E402
from lerobot_dfx.envs.robosuite_experts import quat_to_mat, wrap, yaw_of  # noqa: E402


@pytest.fixture(scope="module")
def lift_env():
    env = make_env("robomimic_lift")
    yield env
    env.close()


@pytest.fixture(scope="module")
def can_env():
    env = make_env("robomimic_can")
    yield env
    env.close()


def run_episode(env, task: str, seed: int, max_steps: int | None = None):
    expert = get_task(task).expert(np.random.default_rng(seed))
    obs, _ = env.reset(seed=seed)
    expert.reset(obs)
    actions, info = [], {}
    while True:
        action = expert.act(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated or (max_steps is not None and len(actions) >= max_steps):
            break
    return np.stack(actions), bool(info.get("is_success", False)), expert


def test_quaternion_helpers():
    # robosuite's (x, y, z, w) order: a quarter turn about z maps x onto y.
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(quat_to_mat(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-9)
    assert yaw_of(q) == pytest.approx(np.pi / 2)
    assert wrap(3 * np.pi / 4, np.pi) == pytest.approx(-np.pi / 4)


@pytest.mark.parametrize("task", ["robomimic_lift", "robomimic_can"])
def test_expert_actions_have_the_env_shape_dtype_and_range(task, request):
    env = request.getfixturevalue("lift_env" if task == "robomimic_lift" else "can_env")
    actions, _, _ = run_episode(env, task, seed=0, max_steps=60)
    assert actions.shape[1:] == env.action_space.shape == (7,)
    assert actions.dtype == np.float32
    assert np.all(actions >= env.action_space.low) and np.all(actions <= env.action_space.high)
    assert np.all(np.isfinite(actions))
    assert np.unique(actions[:, 6]).tolist() in ([-1.0], [-1.0, 1.0])  # the gripper is commanded open or closed


def test_lift_expert_episode_is_reproducible_and_succeeds(lift_env):
    a1, ok1, _ = run_episode(lift_env, "robomimic_lift", seed=5)
    a2, ok2, _ = run_episode(lift_env, "robomimic_lift", seed=5)
    np.testing.assert_array_equal(a1, a2)
    assert ok1 and ok2
    a3, _, _ = run_episode(lift_env, "robomimic_lift", seed=6)
    assert a3.shape != a1.shape or not np.array_equal(a3, a1)  # another seed, another (noisy) episode


def test_lift_expert_has_two_grasp_yaws_90_degrees_apart():
    experts = [get_task("robomimic_lift").expert(np.random.default_rng(s)) for s in range(12)]
    env = make_env("robomimic_lift")
    try:
        obs, _ = env.reset(seed=0)
        offsets = {}
        for e in experts:
            e.reset(obs)
            offsets.setdefault(e.mode_yaw, []).append(e.yaw_target)
    finally:
        env.close()
    assert set(offsets) == {0, 1}
    gap = wrap(np.mean(offsets[1]) - np.mean(offsets[0]), np.pi)
    assert abs(gap) == pytest.approx(np.pi / 2, abs=0.15)


def test_record_demos_on_lift_writes_a_lerobot_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_dfx.commands.demos import DemosConfig, record_demos

    root = tmp_path / "robomimic_lift"
    summary = record_demos(
        DemosConfig(task="robomimic_lift", num_episodes=1, output_dir=str(root), repo_id="local/test_lift", seed=1),
        progress=False,
    )
    assert summary["episodes"] == 1 and summary["expert_success_rate"] == 1.0
    ds = LeRobotDataset("local/test_lift", root=root)
    assert ds.num_episodes == 1 and ds.num_frames == summary["frames"]
    assert ds.meta.features["observation.state"]["shape"] == (9,)
    assert ds.meta.features["observation.environment_state"]["shape"] == (10,)
    assert ds.meta.features["action"]["shape"] == (7,)
    item = ds[ds.num_frames - 1]
    assert bool(item["next.done"]) and bool(item["next.success"])


@pytest.mark.slow
@pytest.mark.parametrize("task", ["robomimic_lift", "robomimic_can"])
def test_expert_success_rate(task, request):
    env = request.getfixturevalue("lift_env" if task == "robomimic_lift" else "can_env")
    successes = [run_episode(env, task, seed=100 + i)[1] for i in range(10)]
    assert np.mean(successes) >= 0.8
