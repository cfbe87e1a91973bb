"""Resume after a crash: a finetune run killed with SIGKILL continues from its last checkpoint with --resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.rl.checkpoint import load_latest_checkpoint

REPO = Path(__file__).resolve().parents[1]


def resumable_args(base_dir, out, steps=800):
    return tiny_args(base_dir, out, steps=steps) + ["--eval_every=200", "--checkpoint_every=200"]


def wait_for_checkpoint(out: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    deadline = time.time() + timeout
    while not (out / "checkpoints" / "latest.json").is_file():
        assert proc.poll() is None, f"the run ended (exit {proc.returncode}) before its first checkpoint"
        assert time.time() < deadline, "no checkpoint within the timeout"
        time.sleep(0.02)


def test_sigkill_mid_run_then_resume_keeps_every_checkpointed_transition(tiny_base_dir, tmp_path):
    out = tmp_path / "run"
    args = resumable_args(tiny_base_dir, out)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "lerobot_dfx", *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for_checkpoint(out, proc)
        time.sleep(0.3)  # let it run past the checkpoint: the work after it is what the crash loses
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    step, saved = load_latest_checkpoint(out)
    assert 200 <= step < 800

    assert main([*args, "--resume=true"]) == 0

    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == step and summary["env_steps"] == 800
    final_step, final = load_latest_checkpoint(out)  # the run's last checkpoint, at its end
    assert final_step == 800
    n = saved["buffer"]["reward"].shape[0]
    for key, rows in saved["buffer"].items():  # every transition up to the checkpoint is in the buffer, in place
        if key != "ptr":
            assert torch.equal(final["buffer"][key][:n], rows), key
    assert final["buffer"]["reward"].shape[0] > n
    # Counters continue from the checkpoint rather than restarting.
    assert final["stats"]["env_steps"] == 800 and final["stats"]["decisions"] > saved["stats"]["decisions"]
    assert final["loop"]["updates"] > saved["loop"]["updates"] == saved["metrics_rows"][-1]["updates"]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == list(range(0, 801, 200))  # each eval once, none lost or repeated
    assert rows[: len(saved["metrics_rows"])] == saved["metrics_rows"]
    assert all(f.suffix in (".json", ".safetensors") for f in (out / "checkpoints").rglob("*") if f.is_file())


def test_resume_checks_the_config_and_starts_fresh_without_a_checkpoint(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    args = tiny_args(tiny_base_dir, out) + ["--checkpoint_every=80"]
    assert main([*args, "--resume=true"]) == 0  # nothing to resume: a fresh run
    assert json.loads((out / "summary.json").read_text())["resumed_from"] is None
    assert main([*args, "--resume=true", "--agent.lr=0.5"]) == 2
    assert "agent differ from the run" in capsys.readouterr().err
    assert main([*args, "--resume=true", "--overwrite=true"]) == 2
    assert "pass one" in capsys.readouterr().err
    # A finished run continues to a larger budget.
    assert main([*tiny_args(tiny_base_dir, out, steps=240), "--checkpoint_every=80", "--resume=true"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == 160 and summary["env_steps"] == 240


@pytest.mark.parametrize("preset", ["e3b_state"])
def test_resume_restores_an_explorers_models(tiny_base_dir, tmp_path, preset):
    out = tmp_path / "run"
    args = tiny_args(tiny_base_dir, out, preset=preset) + ["--checkpoint_every=80", "--explorer.batch_size=8",
                                                          "--explorer.hidden=16"]
    assert main(args) == 0
    _, state = load_latest_checkpoint(out)
    assert state["explorer"]["memory"]["size"] > 0 and "optim" in state["explorer"]["optimizers"]
    assert main([*tiny_args(tiny_base_dir, out, preset=preset, steps=240), *args[-3:], "--resume=true"]) == 0
