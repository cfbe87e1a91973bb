"""Collection and learning overlapped (--overlap_learning, lerobot_dfx/rl/overlap.py): the learner's round in a
thread beside the env steps, with a bounded policy lag, the same updates and the same seed's curve every time."""

from __future__ import annotations

import json
import threading
import time

import pytest
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.rl.overlap import BackgroundRound, check_overlap
from lerobot_dfx.timing import RunTimer, charge, use_timer


def test_a_background_round_runs_one_at_a_time_and_its_error_reaches_join():
    rounds, done = BackgroundRound(), []
    assert rounds.join() is False  # nothing to wait for
    rounds.start(lambda: (time.sleep(0.05), done.append(1)))
    assert rounds.running
    with pytest.raises(RuntimeError, match="already running"):
        rounds.start(lambda: None)
    assert rounds.join() is True and done == [1] and not rounds.running

    def fails():
        raise ValueError("the round broke")

    rounds.start(fails)
    with pytest.raises(ValueError, match="the round broke"):
        rounds.join()
    assert not rounds.running and rounds.join() is False  # the error is raised once


def test_threads_keep_their_own_phases_and_parts():
    timer, started = RunTimer(), threading.Event()

    def learner():
        with timer.phase("learn"):
            started.set()
            with charge("base"):
                time.sleep(0.1)

    with use_timer(timer):
        with timer.phase("collect"):
            thread = threading.Thread(target=learner)
            thread.start()
            started.wait()
            with charge("env"):  # the learner's open part does not keep this thread's part from counting
                time.sleep(0.05)
            with charge("learner_wait"):
                thread.join()
    row = timer.snapshot()
    assert row["time_learn_base_s"] >= 0.1 and row["time_learn_s"] >= row["time_learn_base_s"]
    assert row["time_collect_env_s"] >= 0.05 and row["time_collect_learner_wait_s"] > 0
    assert "time_collect_base_s" not in row and "time_learn_env_s" not in row  # no part charged across threads
    # Each figure is rounded to the millisecond: two rounded parts can sum past their rounded phase by up to 1 ms
    # (0.050 + 0.052 > 0.102 in floating point was seen on CI).
    assert row["time_collect_s"] >= row["time_collect_env_s"] + row["time_collect_learner_wait_s"] - 1e-3


def test_overlap_needs_one_process_and_one_thread_count():
    check_overlap(1, 1, 1)
    with pytest.raises(ConfigError, match="not under torchrun"):
        check_overlap(2, 1, 1)
    with pytest.raises(ConfigError, match="--learner_threads=2 must equal --torch_threads=1"):
        check_overlap(1, 2, 1)


def test_overlap_with_other_learner_threads_stops_before_anything_is_written(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(tiny_args(tiny_base_dir, out) + ["--overlap_learning=true", "--learner_threads=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--learner_threads=2 must equal --torch_threads=1" in err[0]
    assert not out.exists()


def run_rows(base_dir, out, *extra) -> list[dict]:
    args = tiny_args(base_dir, out, steps=120) + ["--eval_every=40", SHORT_EPISODES, *extra]
    assert main(args) == 0
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def overlapped(tiny_base_dir, tmp_path_factory):
    """A tiny run, overlapped twice and sequentially once, on one seed (E3B-State: a baseline with models of its
    own, which learn in the loop's thread beside the round)."""
    extra = ("--preset=e3b_state", "--explorer.batch_size=4", "--algorithm.gradient_steps=2")
    root = tmp_path_factory.mktemp("overlap")
    return {name: run_rows(tiny_base_dir, root / name, *extra, f"--overlap_learning={name != 'sequential'}")
            for name in ("overlapped", "again", "sequential")}


def test_an_overlapped_run_repeats_its_curve(overlapped):
    keep = lambda row: {k: v for k, v in row.items() if k != "wall_s" and not k.startswith("time_")}  # noqa: E731
    assert [keep(r) for r in overlapped["overlapped"]] == [keep(r) for r in overlapped["again"]]


def test_an_overlapped_run_learns_every_update_with_a_lag_of_at_most_one_round(overlapped):
    runs = overlapped["overlapped"], overlapped["sequential"]
    # At every evaluation the learner has had the updates of every row collected before it, as sequentially.
    assert [r["updates"] for r in runs[0]] == [r["updates"] for r in runs[1]] and runs[0][-1]["updates"] > 0
    lags = [r["learner_lag_updates"] for r in runs[0]]
    assert max(lags) <= 2 and max(lags) > 0  # gradient_steps: one round behind, never more
    assert "learner_lag_updates" not in runs[1][-1]
    assert runs[0][-1]["time_collect_learner_wait_s"] >= 0 and runs[0][-1]["time_learn_s"] > 0
    assert "e3b_dynamics_loss" in runs[0][-1] and "e3b_dynamics_loss" in runs[1][-1]  # the baseline learned too
