"""lerobot-dfx's tasks as LeRobot env types: the `lerobot_env_dfx` plugin registers `--env.type=two_route` (and the
RoboMimic, two-arm and locomotion tasks), and `lerobot-eval` on it gives what `lerobot-dfx eval` gives on the same
seeds (one episode per env: see docs/sharing.md for why more episodes per env differ)."""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import untrained_base

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "plugins" / "lerobot_env_dfx"
LEROBOT_EVAL = Path(sys.executable).with_name("lerobot-eval")


def plugin_env(tmp_path: Path) -> dict:
    """The env of a subprocess in which the `lerobot_env_dfx` distribution is installed: the shared test venv may
    predate it, so where it is missing a minimal dist-info (what an install writes) goes on PYTHONPATH."""
    paths = [str(ROOT)]
    try:
        importlib.metadata.distribution("lerobot_env_dfx")
    except importlib.metadata.PackageNotFoundError:
        site = tmp_path / "plugin_site"
        info = site / "lerobot_env_dfx-0.1.0.dist-info"
        info.mkdir(parents=True, exist_ok=True)
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lerobot_env_dfx\nVersion: 0.1.0\n")
        paths += [str(site), str(PLUGIN)]
    old = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths + ([old] if old else [])), "HF_HUB_OFFLINE": "1",
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def test_two_route_env_type_gives_lerobot_keys():
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    import lerobot_dfx.envs.lerobot_env_types  # noqa: F401  (what the plugin imports)

    cfg = make_env_config("two_route", episode_length=5)
    assert cfg.fps == 20
    assert {k: ft.shape for k, ft in env_to_policy_features(cfg).items()} == {
        "action": (2,), "observation.state": (4,), "observation.environment_state": (4,)}
    venv = make_env(cfg, n_envs=2)["two_route"][0]
    try:
        obs, _ = venv.reset(seed=[3, 4])
        batch = preprocess_observation(obs)
        assert {k: tuple(v.shape) for k, v in batch.items()} == {
            "observation.state": (2, 4), "observation.environment_state": (2, 4)}
        assert venv.call("_max_episode_steps") == (5, 5)
        for _ in range(5):
            _, _, terminated, truncated, info = venv.step(np.zeros((2, 2), np.float32))
        assert (terminated | truncated).all() and "is_success" in info["final_info"]
    finally:
        venv.close()


def test_env_type_maps_cameras_to_pixels():
    from lerobot.envs.factory import make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    import lerobot_dfx.envs.lerobot_env_types  # noqa: F401

    cfg = make_env_config("two_route", env_kwargs={"cameras": ["top"], "camera_size": 16}, render_mode=None)
    assert env_to_policy_features(cfg)["observation.images.top"].shape == (3, 16, 16)
    env = cfg.make_one()
    try:
        obs, _ = env.reset(seed=0)
        assert obs["pixels"]["top"].dtype == np.uint8 and obs["pixels"]["top"].shape == (16, 16, 3)
        image = preprocess_observation({"pixels": {"top": obs["pixels"]["top"][None]}})["observation.images.top"]
        assert tuple(image.shape) == (1, 3, 16, 16)
    finally:
        env.close()


@pytest.mark.parametrize("task", ["two_route", pytest.param("robomimic_lift", marks=pytest.mark.slow)])
def test_lerobot_eval_matches_lerobot_dfx_eval(task, tmp_path):
    """Same folder, same seeds (env i of one batch: seed + i in both), deterministic actor: the same episodes (on
    the built-in task, and in `slow` on a robosuite task through the same plugin)."""
    if not LEROBOT_EVAL.is_file():
        pytest.skip(f"{LEROBOT_EVAL} not installed")
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.cli import main
    from lerobot_dfx.policies.finetuned import agent_dims, make_agent, save_finetuned
    from lerobot_dfx.policies.frozen_base import FrozenBase

    base_dir = untrained_base(task, tmp_path / "base", stats_steps=16)
    base = FrozenBase.from_pretrained(base_dir, num_inference_steps=2)
    dims = agent_dims(base)
    agent = make_agent("dsrl", dims, DSRLConfig(hidden=16, layers=1, ensemble_size=2))
    folder = save_finetuned(tmp_path / "run", agent, {"base": {"path": str(base_dir)}, "algo": "dsrl",
                                                      "task": task, "num_inference_steps": 2}, dims)
    n, steps, seed = 3, 6, 7
    cmd = [str(LEROBOT_EVAL), f"--policy.path={folder}", "--policy.device=cpu", f"--env.type={task}",
           f"--env.episode_length={steps}", f"--eval.n_episodes={n}", f"--eval.batch_size={n}", f"--seed={seed}",
           f"--output_dir={tmp_path / 'eval'}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=540, env=plugin_env(tmp_path), cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    assert info["overall"]["n_episodes"] == n and len(metrics["successes"]) == n

    out = tmp_path / "dfx_eval.json"
    assert main(["eval", f"--policy.path={folder}", f"--task={task}", f"--episodes={n}", f"--n_envs={n}",
                 f"--seed={seed}", "--policy_mode=deterministic", f"--output={out}",
                 f'--env_kwargs={{"max_episode_steps": {steps}}}']) == 0
    report = json.loads(out.read_text())
    assert info["overall"]["pc_success"] == pytest.approx(100 * report["success_rate"])
    assert np.mean(metrics["sum_rewards"]) == pytest.approx(report["return_mean"])
