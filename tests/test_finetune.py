"""End-to-end `lerobot-dfx finetune` on the built-in task (tiny budgets), presets, checkpoint -> eval, errors."""

from __future__ import annotations

import csv
import json

import pytest

from lerobot_dfx.cli import main
from lerobot_dfx.commands.finetune import FinetuneConfig
from lerobot_dfx.exploration.config import methods


def tiny_args(base_dir, out, preset="dfexpense", steps=160, seed=0):
    return [
        "finetune", f"--base.path={base_dir}", f"--preset={preset}", f"--output_dir={out}", f"--seed={seed}",
        f"--total_env_steps={steps}", "--eval_every=80", "--eval_episodes=2", "--eval_n_envs=2", "--n_envs=4",
        "--learning_starts=8", "--algorithm.hidden=16", "--algorithm.layers=2", "--algorithm.ensemble_size=3",
        "--algorithm.batch_size=8", "--algorithm.noise_critic_steps=1", "--algorithm.gradient_steps=1",
    ]


def test_finetune_runs_end_to_end_and_eval_loads_its_checkpoint(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(tiny_args(tiny_base_dir, out)) == 0
    for name in ("config.json", "model.safetensors", "base/model.safetensors", "policy_preprocessor.json", "README.md",
                 "learning_curve.png", "metrics.csv", "metrics.jsonl", "summary.json"):
        assert (out / name).is_file(), name
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [0, 80, 160]
    assert rows[-1]["updates"] > 0 and "q_action_loss" in rows[-1] and "bcsr_win_rate" in rows[-1]
    assert list(csv.DictReader((out / "metrics.csv").open()))[-1]["env_steps"] == "160"
    config = json.loads((out / "config.json").read_text())
    assert config["type"] == "dfx_finetuned" and config["base_source"] == str(tiny_base_dir.resolve())
    assert main(["eval", f"--policy.path={out}", "--episodes=2", "--n_envs=2", f"--output={tmp_path / 'e.json'}"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 2
    assert "eval success" in capsys.readouterr().out


def test_same_seed_repeats_the_run(tiny_base_dir, tmp_path):
    runs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        assert main(tiny_args(tiny_base_dir, out, steps=80)) == 0
        runs.append([json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()])
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(runs[0]) == strip(runs[1])


@pytest.mark.parametrize("preset", sorted(set(methods()) - {"e3b_image"}))  # e3b_image needs cameras: test_explorers
def test_every_preset_runs(preset, tiny_base_dir, tmp_path):
    assert main(tiny_args(tiny_base_dir, tmp_path / preset, preset=preset, steps=48)) == 0


def test_presets_resolve_as_documented():
    from lerobot_dfx.cli import _parse

    assert FinetuneConfig(preset="dfexpense").exploration.__dict__ == dict(
        m=3, p=1, alpha=0.5, value="min", normalization="fleet", selection="argmax", temperature=1.0, interest="ensemble")
    cfg = FinetuneConfig(preset="maxq")
    assert cfg.exploration.alpha == 0.0 and cfg.exploration.p == 0 and cfg.method == "maxq"
    cfg = _parse(FinetuneConfig, ["--exploration.type=maxq", "--exploration.p=1"], "test")
    assert cfg.exploration.p == 1 and cfg.exploration.alpha == 0.0  # explicit fields override the type's defaults
    assert _parse(FinetuneConfig, ["--preset=maxq"], "test").exploration == cfg.exploration.__class__()


def test_bad_finetune_arguments(tiny_base_dir, tmp_path, capsys):
    assert main(tiny_args(tiny_base_dir, tmp_path / "a", preset="greedy")) == 2
    assert "--preset='greedy': must be one of 'dfexpense', 'vanilla'" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "b") + ["--exploration.p=5"]) == 2
    assert "--exploration.p=5: must be an integer in [0, m=3]" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "c") + ["--algorithm.ensemble_size=1"]) == 2
    assert "algorithm.ensemble_size=1: must be >= 2" in capsys.readouterr().err
    assert main(tiny_args(tmp_path / "nobase", tmp_path / "d")) == 2
    assert "does not exist" in capsys.readouterr().err
