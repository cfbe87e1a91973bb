"""`torchrun ... -m lerobot_dfx finetune`: a 2-shard gloo fleet on localhost runs to the end; a shard that dies
stops the run with a clear message; torchrun's restarts resume every shard from its last checkpoint."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import SHORT_EPISODES, tiny_args

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(args: list[str], max_restarts: int = 0, stop_rank: int | None = None) -> subprocess.Popen:
    """`torchrun --nproc-per-node=2 -m lerobot_dfx <args>`; stop_rank: that shard stops after its first checkpoint
    (in the first attempt only, see torchrun_worker.py) until it is killed."""
    # c10d rendezvous: each restart is a new rendezvous round (the static one keeps a dead shard's address).
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2", "--rdzv-backend=c10d",
           f"--rdzv-endpoint=127.0.0.1:{free_port()}", f"--max-restarts={max_restarts}", "--monitor-interval=0.5",
           "-m", "lerobot_dfx" if stop_rank is None else "torchrun_worker", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": f"{REPO}{os.pathsep}{REPO / 'tests'}",
           "DFX_TEST_STOP_RANK": "" if stop_rank is None else str(stop_rank)}
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(launcher: subprocess.Popen, timeout: float) -> str:
    """torchrun's output once it ends; a launcher still running at the timeout is killed with its workers."""
    try:
        return launcher.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        for rank in (0, 1):
            if (pid := shard_pid(launcher, rank)) is not None:
                os.kill(pid, signal.SIGKILL)
        launcher.kill()
        raise


def shard_pid(launcher: subprocess.Popen, rank: int) -> int | None:
    """The pid of the worker process torchrun started for `rank` (read from its environment)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(next(line.split()[1] for line in status.splitlines() if line.startswith("PPid:")))
        if ppid == launcher.pid and f"RANK={rank}".encode() in environ:  # the worker itself, not its children
            return int(entry.name)
    return None


def kill_shard_after_checkpoint(launcher, out: Path, rank: int, timeout: float = 240.0) -> None:
    """SIGKILL shard `rank` once every shard has written a checkpoint."""
    deadline = time.time() + timeout
    while not all((out / "shards" / f"rank{r}" / "checkpoints" / "latest.json").is_file() for r in (0, 1)):
        assert launcher.poll() is None, launcher.communicate()[0][-3000:]
        assert time.time() < deadline, "no shard checkpoint within the timeout"
        time.sleep(0.05)
    pid = shard_pid(launcher, rank)
    assert pid is not None
    os.kill(pid, signal.SIGKILL)


def check_finished_fleet_run(out: Path, steps: list[int]) -> dict:
    """What a 2-shard run leaves when it ended: the fleet's summary and metrics, each shard's checkpoint, the policy."""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["env_steps"] == steps[-1] and summary["updates"] > 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == steps  # the whole fleet's env steps (2 shards x 4 agents)
    assert rows[-1]["norm_set_mean"] == 2 * 4 * 3  # in step, every decision normalizes the 2 x 4 agents' M = 3
    assert json.loads((out / "run_config.json").read_text())["world_size"] == 2
    for rank in (0, 1):  # each shard checkpoints its own buffer; rank 0 alone writes the policy
        assert (out / "shards" / f"rank{rank}" / "checkpoints" / "latest.json").is_file()
    assert (out / "model.safetensors").is_file()
    return summary


@pytest.mark.slow
def test_two_shard_fleet_finetunes_to_the_end(tiny_base_dir, tmp_path):
    """Slow: test_a_dead_shard_stops_the_run_and_torchrun_restarts_resume_it checks the same end of a 2-shard run
    (check_finished_fleet_run) after its restart, in the default run."""
    out = tmp_path / "run"
    launcher = torchrun(tiny_args(tiny_base_dir, out, steps=160))
    log = finish(launcher, 400)
    assert launcher.returncode == 0, log[-3000:]
    assert check_finished_fleet_run(out, [0, 80, 160])["resumed_from"] is None


def test_a_dead_shard_stops_the_run_and_torchrun_restarts_resume_it(tiny_base_dir, tmp_path):
    """One launch: rank 1 stops after its checkpoint at 40 env steps and is killed; rank 0 says why it stopped;
    torchrun restarts both shards, which resume from 40 and finish the run as a 2-shard fleet."""
    out = tmp_path / "restarts"
    args = tiny_args(tiny_base_dir, out, steps=80) + ["--eval_every=40", "--checkpoint_every=40", SHORT_EPISODES,
                                                       "--resume=true"]
    launcher = torchrun(args, max_restarts=1, stop_rank=1)
    kill_shard_after_checkpoint(launcher, out, rank=1)
    log = finish(launcher, 400)
    # The surviving shard said why it stopped and how to continue; torchrun then restarted both shards, which
    # resumed from their checkpoints and finished the run.
    assert ("rank 0 of 2 lost the fleet" in log or "rank 0 of 2 was stopped by its launcher" in log) and \
        "--resume=true" in log, "\n".join(line for line in log.splitlines() if "rank" in line.lower())[-4000:]
    assert launcher.returncode == 0, log[-3000:]
    assert check_finished_fleet_run(out, [0, 40, 80])["resumed_from"] == 40
