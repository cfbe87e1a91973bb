"""LeRobot's trainer makes lerobot-dfx bases: `lerobot-train --policy.type=diffusion` (and `dfx_flow`, the flow type
the `lerobot_policy_dfx` plugin registers), run as LeRobot's own console script on a dataset that `lerobot-dfx demos`
recorded, writes a checkpoint that `lerobot-dfx finetune --base.path=<checkpoint>/pretrained_model` takes as it is
(docs/lerobot_roundtrip.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SHORT_EPISODES, tiny_args

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
POLICY_TYPES = ("diffusion", "dfx_flow")
# Shorter than LeRobot 0.6.1's defaults (horizon 64, 32 actions per chunk), which are longer than TwoRoute's episodes.
HORIZON, N_ACTION_STEPS = 16, 8


def train_command(policy_type: str, dataset: Path, out: Path) -> list[str]:
    """Two gradient steps of a tiny U-Net, offline, on CPU, saving the checkpoint at the end."""
    return [
        str(LEROBOT_TRAIN), f"--policy.type={policy_type}", "--dataset.repo_id=local/test", f"--dataset.root={dataset}",
        f"--output_dir={out}", "--steps=2", "--save_freq=2", "--log_freq=1", "--batch_size=8", "--num_workers=0",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--policy.down_dims=[16,32]",
        "--policy.diffusion_step_embed_dim=16", "--policy.n_groups=8", f"--policy.horizon={HORIZON}",
        f"--policy.n_action_steps={N_ACTION_STEPS}",
    ]


@pytest.fixture(scope="module")
def trainings(request, tmp_path_factory):
    """One lerobot-train process per policy type, started together: each spends most of its time importing LeRobot
    on one core, so on two cores the pair takes about the wall time of one. Yields {type: (output dir, process)}."""
    if not LEROBOT_TRAIN.is_file():
        pytest.skip(f"{LEROBOT_TRAIN} not installed")
    # lerobot-train refuses to start without accelerate (LeRobot's `training` extra), which lerobot-dfx does not pin.
    pytest.importorskip("accelerate", reason="lerobot-train needs accelerate (pip install 'lerobot[training]')")
    demo_dataset = request.getfixturevalue("demo_dataset")  # after the skips: recording demos takes seconds
    root = tmp_path_factory.mktemp("lerobot_train")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    runs = {}
    for policy_type in POLICY_TYPES:
        out = root / policy_type
        with open(root / f"{policy_type}.log", "w") as log:  # the child keeps its own copy of the descriptor
            proc = subprocess.Popen(train_command(policy_type, demo_dataset, out), stdout=log,
                                    stderr=subprocess.STDOUT, env=env, cwd=root)
        runs[policy_type] = (out, proc)
    yield runs
    for _, proc in runs.values():
        if proc.poll() is None:  # a test failed before waiting for it
            proc.kill()
            proc.wait()


def trained_checkpoint(trainings, policy_type: str) -> Path:
    out, proc = trainings[policy_type]
    proc.wait(timeout=540)
    log = (out.parent / f"{policy_type}.log").read_text()
    assert proc.returncode == 0, log[-4000:]
    # lerobot-train's layout: checkpoints/<step>/pretrained_model, with checkpoints/last pointing at the newest.
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    assert checkpoint.resolve().parent.name == "000002"
    return checkpoint


@pytest.mark.parametrize("policy_type", POLICY_TYPES)
def test_lerobot_train_checkpoint_is_a_finetune_base(trainings, policy_type, tmp_path):
    from lerobot_dfx.cli import main

    checkpoint = trained_checkpoint(trainings, policy_type)
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["type"] == policy_type
    # dfx_flow's processors come from LeRobot's naming-convention lookup of make_dfx_flow_pre_post_processors in
    # lerobot_dfx.policies.flow.processor_flow (it raises when the function is missing): they are the default
    # pipeline, normalizer and unnormalizer included, with the dataset's statistics.
    assert (checkpoint / "policy_preprocessor_step_3_normalizer_processor.safetensors").is_file()
    assert (checkpoint / "policy_postprocessor_step_0_unnormalizer_processor.safetensors").is_file()

    run = tmp_path / "run"
    args = tiny_args(checkpoint, run, steps=64) + ["--eval_every=32", "--learning_starts=4", SHORT_EPISODES]
    assert main(args) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] == 64 and summary["updates"] >= 1
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3  # header, evals at 0, 32 and 64 env steps
    finetuned = json.loads((run / "config.json").read_text())
    assert finetuned["type"] == "dfx_finetuned" and finetuned["base_type"] == policy_type
    # The trainer's chunking carries over: the actor's noise is the base's horizon, the executed chunk its actions.
    assert finetuned["noise_shape"] == [HORIZON, 2] and finetuned["n_action_steps"] == N_ACTION_STEPS
    assert json.loads((run / "base" / "config.json").read_text())["type"] == policy_type
    assert (run / "model.safetensors").is_file()
