"""Resume after a crash: a finetune run killed with SIGKILL continues from its last checkpoint with --resume."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.rl.buffer import NEXT_CHUNK_FIELDS
from lerobot_dfx.rl.checkpoint import load_latest_checkpoint

STEPS, EVAL_EVERY, CHECKPOINT_EVERY, CRASH_AFTER = 160, 40, 80, 120


def resumable_args(base_dir, out, steps=STEPS):
    return tiny_args(base_dir, out, steps=steps) + [f"--eval_every={EVAL_EVERY}", f"--checkpoint_every={CHECKPOINT_EVERY}",
                                                    SHORT_EPISODES]


def metrics_steps(out: Path) -> list[int]:
    path = out / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.is_file() else []
    return [json.loads(line)["env_steps"] for line in lines if line.endswith("}")]  # a row being written: not yet


def _finetune_then_hang(args: list[str]) -> None:
    """The run, stopped for good once it has written its metrics row at CRASH_AFTER env steps: past its checkpoint
    at CHECKPOINT_EVERY, before the next one, so the SIGKILL always lands at the same point of the run."""
    from lerobot_dfx.rl import metrics

    write = metrics.MetricsLog.write

    def write_then_hang(self, row):
        write(self, row)
        if row["env_steps"] == CRASH_AFTER:
            time.sleep(600)

    metrics.MetricsLog.write = write_then_hang
    sys.exit(main(args))


# The run is a forked child of this process: a whole process, killed by SIGKILL like any other, that starts from this
# one's imports and tiny base. The other threads here (tqdm's monitor, allocator and BLAS pools) hold no lock the
# child's run needs.
@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")
def test_sigkill_mid_run_then_resume_keeps_every_checkpointed_transition(tiny_base_dir, tmp_path):
    out = tmp_path / "run"
    args = resumable_args(tiny_base_dir, out)
    proc = multiprocessing.get_context("fork").Process(target=_finetune_then_hang, args=(args,), daemon=True)
    proc.start()
    try:
        deadline = time.time() + 240
        while CRASH_AFTER not in metrics_steps(out):
            assert proc.is_alive(), f"the run ended (exit {proc.exitcode}) before {CRASH_AFTER} env steps"
            assert time.time() < deadline, f"no metrics row at {CRASH_AFTER} env steps within the timeout"
            time.sleep(0.02)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.join()
    assert proc.exitcode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    step, saved = load_latest_checkpoint(out)
    assert step == CHECKPOINT_EVERY and [r["env_steps"] for r in saved["metrics_rows"]] == [0, 40, 80]
    assert metrics_steps(out) == [0, 40, 80, 120]  # the row at 120 is lost with the crash: the resumed run makes it again

    assert main([*args, "--resume=true"]) == 0

    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == step and summary["env_steps"] == STEPS
    final_step, final = load_latest_checkpoint(out)  # the run's last checkpoint, at its end
    assert final_step == STEPS
    n = saved["buffer"]["reward"].shape[0]
    for key, rows in saved["buffer"].items():  # every transition up to the checkpoint is in the buffer, in place
        if key != "ptr" and key not in NEXT_CHUNK_FIELDS:  # a' (td_bootstrap='refreshed') is remade by design
            assert torch.equal(final["buffer"][key][:n], rows), key
    assert set(NEXT_CHUNK_FIELDS) <= set(saved["buffer"])  # the default learner's kept a' is checkpointed too
    assert final["buffer"]["reward"].shape[0] > n
    # Counters continue from the checkpoint rather than restarting.
    assert final["stats"]["env_steps"] == STEPS and final["stats"]["decisions"] > saved["stats"]["decisions"]
    assert final["loop"]["updates"] > saved["loop"]["updates"] == saved["metrics_rows"][-1]["updates"]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == list(range(0, STEPS + 1, EVAL_EVERY))  # each eval once, none lost or repeated
    as_text = lambda r: json.dumps(r, sort_keys=True)  # noqa: E731 - NaN (e.g. a' age before any row) equals NaN
    assert list(map(as_text, rows[: len(saved["metrics_rows"])])) == list(map(as_text, saved["metrics_rows"]))
    assert all(f.suffix in (".json", ".safetensors") for f in (out / "checkpoints").rglob("*") if f.is_file())


def test_resume_checks_the_config_and_starts_fresh_without_a_checkpoint(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    short = ["--eval_every=24", "--checkpoint_every=24", SHORT_EPISODES]
    args = tiny_args(tiny_base_dir, out, steps=48) + short
    assert main([*args, "--resume=true"]) == 0  # nothing to resume: a fresh run
    assert json.loads((out / "summary.json").read_text())["resumed_from"] is None
    assert main([*args, "--resume=true", "--algorithm.lr=0.5"]) == 2
    assert "algorithm differ from the run" in capsys.readouterr().err
    assert main([*args, "--resume=true", "--overwrite=true"]) == 2
    assert "pass one" in capsys.readouterr().err
    # A finished run continues to a larger budget.
    assert main([*tiny_args(tiny_base_dir, out, steps=72), *short, "--resume=true"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == 48 and summary["env_steps"] == 72


@pytest.mark.parametrize("preset", ["e3b_state"])
def test_resume_restores_an_explorers_models(tiny_base_dir, tmp_path, preset):
    out = tmp_path / "run"
    extra = ["--eval_every=48", "--checkpoint_every=48", SHORT_EPISODES, "--explorer.batch_size=8",
             "--explorer.hidden=16"]
    assert main(tiny_args(tiny_base_dir, out, preset=preset, steps=48) + extra) == 0
    _, state = load_latest_checkpoint(out)
    assert state["explorer"]["memory"]["size"] > 0 and "optim" in state["explorer"]["optimizers"]
    assert main([*tiny_args(tiny_base_dir, out, preset=preset, steps=96), *extra, "--resume=true"]) == 0
    assert json.loads((out / "summary.json").read_text())["resumed_from"] == 48
