"""`lerobot-dfx sweep` continues an unfinished run from its checkpoint instead of starting it over."""

from __future__ import annotations

import json

import yaml

from lerobot_dfx.cli import main
from lerobot_dfx.commands.sweep import (
    expand,
    launch_args,
    load_experiment,
    resolved_config,
    set_aside_summary,
    status,
)


def experiment(tmp_path, base_dir, steps: int) -> list:
    spec = {"name": "resume", "output_dir": str(tmp_path / "sweep"), "tasks": {"two_route": {"base.path": str(base_dir)}},
            "presets": ["dfexpense"], "seeds": [0],
            "common": {"total_env_steps": steps, "eval_every": 16, "eval_episodes": 1, "eval_n_envs": 1, "n_envs": 2,
                       "learning_starts": 4, "checkpoint_every": 16, "buffer_capacity": 1000,
                       "env_kwargs": {"max_episode_steps": 10},
                       "algorithm": {"hidden": 16, "layers": 1, "ensemble_size": 2, "batch_size": 4,
                                     "noise_critic_steps": 1}}}
    path = tmp_path / "resume.yaml"
    path.write_text(yaml.safe_dump(spec))
    return expand(load_experiment(path))


def test_an_unfinished_run_with_a_checkpoint_resumes(tiny_base_dir, tmp_path):
    (run,) = experiment(tmp_path, tiny_base_dir, steps=32)
    assert status(run) == "todo" and launch_args(run) == run.args  # nothing there: a fresh run
    # The run as the sweep starts it, stopped after its first checkpoint: it made 16 of 32 env steps.
    first = [a if not a.startswith("--total_env_steps=") else "--total_env_steps=16" for a in run.args]
    assert main(first) == 0
    (run.folder / "summary.json").unlink()  # as if it had been killed before the end
    assert status(run) == "resume"
    args = launch_args(run)
    assert "--resume=true" in args and "--overwrite=true" not in args
    assert main(args) == 0  # continues from its checkpoint at 16 env steps to the experiment's 32
    summary = json.loads((run.folder / "summary.json").read_text())
    assert summary["resumed_from"] == 16 and summary["env_steps"] == 32
    rows = [json.loads(line) for line in (run.folder / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [0, 16, 32]  # the rows up to the checkpoint kept, none repeated


def test_a_finished_run_is_not_resumed(tiny_base_dir, tmp_path):
    (run,) = experiment(tmp_path, tiny_base_dir, steps=16)
    assert main(run.args) == 0
    (run.folder / "sweep_run.json").write_text(json.dumps(run.record(resolved_config(run.args))))
    assert status(run) == "finished" and launch_args(run) == run.args


def test_a_finished_run_whose_budget_grew_is_extended_from_its_checkpoint(tiny_base_dir, tmp_path):
    (short,) = experiment(tmp_path, tiny_base_dir, steps=16)
    assert main(short.args) == 0
    (short.folder / "sweep_run.json").write_text(json.dumps(short.record(resolved_config(short.args))))
    before = (short.folder / "metrics.jsonl").read_text().splitlines()
    (run,) = experiment(tmp_path, tiny_base_dir, steps=32)  # the same experiment, a larger budget
    assert status(run) == "extend"
    args = launch_args(run)
    assert "--resume=true" in args and "--overwrite=true" not in args
    assert set_aside_summary(run).name == "summary_16.json" and status(run) == "resume"  # cut here: it resumes
    assert main(args) == 0
    summary = json.loads((run.folder / "summary.json").read_text())
    assert summary["resumed_from"] == 16 and summary["env_steps"] == 32
    lines = (run.folder / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["env_steps"] for line in lines] == [0, 16, 32] and lines[:2] == before  # rows kept
    (run.folder / "sweep_run.json").write_text(json.dumps(run.record(resolved_config(run.args))))  # as sweep does
    assert status(run) == "finished"
    (other,) = experiment(tmp_path, tiny_base_dir, steps=64)
    other.args = [*other.args, "--algorithm.lr=0.5"]  # a larger budget and another change: its results are kept
    assert status(other) == "changed"
