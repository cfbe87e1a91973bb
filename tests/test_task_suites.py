"""The task suites behind one gymnasium contract: RoboMimic and two-arm robosuite tasks, gymnasium locomotion and
LeRobot's own envs. Each gives LeRobot feature names, reproducible seeded resets and `info["is_success"]`, and runs
through `lerobot-dfx finetune` and `eval` (smoke runs of 48 env steps with a tiny untrained base)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_BUFFER, untrained_base

from lerobot_dfx.cli import main
from lerobot_dfx.envs import TASKS, make_env, make_vector_env
from lerobot_dfx.errors import ConfigError

ALL_TASKS = sorted(t for t in TASKS if TASKS[t].family != "robot")  # gym_manipulator needs a robot
# Smoke-tested in the default run; the rest only with `-m slow` (same code path, slower simulators).
SMOKE_FAST = {"two_route", "robomimic_lift", "two_arm_lift", "hopper", "pusht"}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("task", ALL_TASKS)
def test_every_task_speaks_lerobot_features_and_repeats_with_a_seed(task):
    env = make_env(task)
    try:
        first, info = env.reset(seed=7)
        assert "is_success" in info
        assert set(first) == set(env.observation_space.spaces)
        for key, value in first.items():
            space = env.observation_space[key]
            assert key.startswith("observation.") and value.shape == space.shape and value.dtype == np.float32, key
            assert np.isfinite(value).all()
            if ".image" in key:
                assert value.shape[0] == 3 and 0.0 <= value.min() and value.max() <= 1.0
        env.action_space.seed(0)
        action = env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(reward) and isinstance(info["is_success"], bool | np.bool_)
        again, _ = env.reset(seed=7)
        assert _same(first, again)
    finally:
        env.close()


def test_a_reset_seed_alone_decides_a_robosuite_episode():
    """Two envs made apart (as a run's env processes are) start the same episode from the same seed: robosuite draws
    the model's random parts (Lift's cube size) when the env is made, from a Generator that is seeded then."""
    envs = [make_env("robomimic_lift") for _ in range(2)]
    try:
        first, second = (env.reset(seed=10_000)[0] for env in envs)
        assert _same(first, second)
        sizes = [env._env.cube.size for env in envs]
        assert np.array_equal(*sizes), sizes
    finally:
        for env in envs:
            env.close()


def test_robomimic_success_is_any_successful_step_and_sparse():
    env = make_env("robomimic_lift", terminate_on_success=False, max_episode_steps=5)
    env.reset(seed=0)
    sim, cube = env.unwrapped._env.sim, env.unwrapped._env.cube
    joint = cube.joints[0]
    pose = sim.data.get_joint_qpos(joint).copy()
    lifted = pose.copy()
    lifted[2] += 0.2  # well above the table: robosuite's Lift success
    zero = np.zeros(7, np.float32)
    sim.data.set_joint_qpos(joint, lifted)
    sim.forward()
    _, reward, terminated, truncated, info = env.step(zero)
    assert (reward, terminated, info["is_success"]) == (1.0, False, True)  # the reference runs on
    sim.data.set_joint_qpos(joint, pose)  # put it back on the table: no longer successful ...
    sim.forward()
    for _ in range(4):
        _, reward, terminated, truncated, info = env.step(zero)
    assert reward == 0.0 and truncated and not terminated
    assert info["is_success"]  # ... but the episode succeeded
    env.close()


def test_robomimic_default_ends_episodes_at_the_first_success():
    env = make_env("robomimic_lift")
    env.reset(seed=0)
    sim, joint = env.unwrapped._env.sim, env.unwrapped._env.cube.joints[0]
    pose = sim.data.get_joint_qpos(joint).copy()
    pose[2] += 0.2
    sim.data.set_joint_qpos(joint, pose)
    sim.forward()
    _, reward, terminated, truncated, info = env.step(np.zeros(7, np.float32))
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)
    env.close()


def test_robomimic_observations_are_robomimics_low_dim_keys():
    env = make_env("robomimic_can")
    obs, _ = env.reset(seed=3)
    raw = env.unwrapped._env._get_observations(force_update=True)
    state = np.concatenate([raw["robot0_eef_pos"], raw["robot0_eef_quat"], raw["robot0_gripper_qpos"]])
    np.testing.assert_allclose(obs["observation.state"], state, rtol=1e-6)
    np.testing.assert_allclose(obs["observation.environment_state"], raw["object-state"], rtol=1e-6)
    assert obs["observation.state"].shape == (9,) and obs["observation.environment_state"].shape == (14,)  # 23 in all
    env.close()


def test_two_arm_tasks_concatenate_both_arms():
    env = make_env("two_arm_lift")
    obs, _ = env.reset(seed=0)
    assert obs["observation.state"].shape == (18,) and env.action_space.shape == (14,)
    env.close()


def test_robosuite_cameras_are_upright_float_chw():
    env = make_env("robomimic_lift", cameras=("agentview",), camera_size=32)
    obs, _ = env.reset(seed=0)
    image = obs["observation.images.agentview"]
    assert image.shape == (3, 32, 32) and image.dtype == np.float32 and 0 <= image.min() and image.max() <= 1
    # Upright: the table (bottom of the view) is nearer and brighter than the backdrop at the top.
    assert image[:, -4:].mean() != pytest.approx(image[:, :4].mean(), abs=1e-3)
    env.close()


@pytest.mark.parametrize("task,env_id", [("hopper", "Hopper-v5"), ("walker2d", "Walker2d-v5"),
                                         ("halfcheetah", "HalfCheetah-v5")])
def test_locomotion_split_is_exactly_gymnasiums_observation_with_dense_reward(task, env_id):
    from lerobot_dfx.envs.locomotion import flat_observation

    ours, theirs = make_env(task), gym.make(env_id)
    a, _ = ours.reset(seed=5)
    b, _ = theirs.reset(seed=5)
    np.testing.assert_allclose(flat_observation(a), b, rtol=1e-6)
    action = np.full(theirs.action_space.shape, 0.3, np.float32)
    oa, ra, *_ = ours.step(action)
    ob, rb, *_ = theirs.step(action)
    np.testing.assert_allclose(flat_observation(oa), ob, rtol=1e-6)
    assert ra == pytest.approx(rb) and ra != 0.0
    assert TASKS[task].metric == "return"


def test_lerobot_pusht_maps_final_observations_too():
    venv = make_vector_env("pusht_keypoints", 2, episode_length=3)
    obs, _ = venv.reset(seed=0)
    assert set(obs) == {"observation.state", "observation.environment_state"}
    for _ in range(3):
        obs, _, terminated, truncated, info = venv.step(np.full((2, 2), 256.0, np.float32))
    assert truncated.all()
    final = info["final_obs"][0]
    assert set(final) == {"observation.state", "observation.environment_state"} and final["observation.state"].shape == (2,)
    venv.close()


def test_unknown_env_kwargs_are_a_clear_error():
    with pytest.raises(ConfigError, match="does not take env kwargs"):
        make_env("robomimic_lift", max_steps=3)


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    made = {}

    def get(task):
        if task not in made:
            made[task] = untrained_base(task, tmp_path_factory.mktemp("bases") / task)
        return made[task]

    return get


# Smoke runs, as short as still runs every part: episodes of 8 steps (2 chunks; hopper's random falls end sooner),
# 48 env steps of 2 agents (a few updates after learning_starts; robosuite's in AsyncVectorEnv subprocesses),
# evals of 2 episodes in one env (in process).
SMOKE_STEPS = 48


def smoke_env_kwargs(task: str) -> str:
    if TASKS[task].family == "lerobot":
        return '{"episode_length": 8}'
    return '{"max_episode_steps": 8}' if TASKS[task].family in ("robomimic", "bimanual") else "{}"


@pytest.mark.parametrize(
    "task", [t if t in SMOKE_FAST else pytest.param(t, marks=pytest.mark.slow) for t in ALL_TASKS if t != "two_route"]
)
def test_every_task_runs_through_finetune_and_eval(task, bases, tmp_path):
    base, out, short = bases(task), tmp_path / "run", smoke_env_kwargs(task)
    assert main([
        "finetune", f"--base.path={base}", f"--task={task}", f"--output_dir={out}", f"--total_env_steps={SMOKE_STEPS}",
        f"--eval_every={SMOKE_STEPS}", "--eval_episodes=2", "--eval_n_envs=1", "--n_envs=2", "--learning_starts=4",
        "--algorithm.hidden=16", "--algorithm.layers=2", "--algorithm.ensemble_size=3", "--algorithm.batch_size=4",
        "--algorithm.noise_critic_steps=1", f"--env_kwargs={short}", f"--buffer_capacity={TINY_BUFFER}",
    ]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] >= SMOKE_STEPS and summary["updates"] > 0
    assert summary["metric"] == TASKS[task].metric
    assert main(["eval", f"--policy.path={out}", f"--task={task}", "--episodes=2", "--n_envs=1",
                 f"--env_kwargs={short}", f"--output={tmp_path / 'eval.json'}"]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["episodes"] == 2 and report["env_faults"] == 0


@pytest.mark.parametrize("preset", [p if p == "dfexpense" else pytest.param(p, marks=pytest.mark.slow) for p in
                                    ("vanilla", "maxq", "maxq_bcsr", "dfexpense", "dfexpense_isolated",
                                     "dfexpense_nobcsr", "dfexpense_mean", "dfexpense_sample")])
def test_resfit_runs_every_preset_on_a_robosuite_task(preset, bases, tmp_path):
    """ResFiT on robomimic_lift without demos; the presets other than dfexpense are slow (each is tested as ResFiT's
    collector configuration in test_finetune.py::test_every_preset_drives_the_fleet_collector)."""
    out = tmp_path / "run"
    assert main([
        "finetune", "--algorithm.type=resfit", f"--base.path={bases('robomimic_lift')}", "--task=robomimic_lift",
        f"--preset={preset}", f"--output_dir={out}", f"--total_env_steps={SMOKE_STEPS}", f"--eval_every={SMOKE_STEPS}",
        "--eval_episodes=2", "--eval_n_envs=1", "--n_envs=2", "--learning_starts=4", "--algorithm.hidden=16",
        "--algorithm.layers=2", "--algorithm.ensemble_size=3", "--algorithm.batch_size=4", "--algorithm.critic_warmup_steps=2",
        "--algorithm.offline_fraction=0", f"--env_kwargs={smoke_env_kwargs('robomimic_lift')}",
        f"--buffer_capacity={TINY_BUFFER}",
    ]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == "resfit" and summary["updates"] > 0
