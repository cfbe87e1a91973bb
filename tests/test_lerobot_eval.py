"""LeRobot's own eval entry point runs a finetuned PushT policy: the `lerobot_policy_dfx` plugin registers the
dfx_finetuned type, so `lerobot-eval --policy.path=<run folder>` needs no extra flag."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import untrained_base

LEROBOT_EVAL = Path(sys.executable).with_name("lerobot-eval")


def test_plugin_distribution_registers_the_policy_types():
    """What lerobot-eval/-train do before parsing: import each installed distribution named `lerobot_policy_*`."""
    import importlib
    import importlib.metadata

    from lerobot.configs import PreTrainedConfig

    names = [d.metadata["Name"] for d in importlib.metadata.distributions()]
    assert "lerobot_policy_dfx" in names  # the metadata name keeps its underscores (the prefix LeRobot matches)
    importlib.import_module("lerobot_policy_dfx")
    assert {"dfx_finetuned", "dfx_flow"} <= set(PreTrainedConfig.get_known_choices())


@pytest.mark.parametrize("algo", ["dsrl"])
def test_lerobot_eval_runs_a_finetuned_pusht_policy(algo, tmp_path):
    if not LEROBOT_EVAL.is_file():
        pytest.skip(f"{LEROBOT_EVAL} not installed")
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.policies.finetuned import agent_dims, make_agent, save_finetuned
    from lerobot_dfx.policies.frozen_base import FrozenBase

    base_dir = untrained_base("pusht", tmp_path / "base", stats_steps=8)
    base = FrozenBase.from_pretrained(base_dir, num_inference_steps=2)
    dims = agent_dims(base)
    agent = make_agent(algo, dims, DSRLConfig(hidden=16, layers=1, ensemble_size=2))
    folder = save_finetuned(tmp_path / "run", agent, {"base": {"path": str(base_dir)}, "algo": algo, "task": "pusht",
                                                      "num_inference_steps": 2}, dims)
    out_dir = tmp_path / "eval"
    cmd = [str(LEROBOT_EVAL), f"--policy.path={folder}", "--policy.device=cpu", "--env.type=pusht",
           "--env.observation_height=96", "--env.observation_width=96", "--env.episode_length=8",
           "--eval.n_episodes=1", "--eval.batch_size=1", "--seed=0", f"--output_dir={out_dir}"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=540, env=env, cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    info = json.loads((out_dir / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 1 and 0.0 <= overall["pc_success"] <= 100.0
