"""End-to-end `lerobot-dfx finetune` on the built-in task (tiny budgets), every preset as a fleet-collector
configuration, checkpoint -> eval, errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from conftest import presets, tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.commands.finetune import FinetuneConfig

PRESETS = presets()
# ResFiT runs the presets the critic ensemble scores; the E3B / Plan2Explore baselines are tested with DSRL-NA.
PRESET_CASES = [("dsrl", p) for p in sorted(PRESETS)] + [
    ("resfit", p) for p in sorted(PRESETS) if PRESETS[p].interest == "ensemble"]


def test_finetune_runs_end_to_end_and_eval_loads_its_checkpoint(tiny_run, tiny_base_dir, tmp_path, capsys):
    out = tiny_run.dir
    for name in ("config.json", "model.safetensors", "base/model.safetensors", "policy_preprocessor.json", "README.md",
                 "learning_curve.png", "metrics.csv", "metrics.jsonl", "summary.json"):
        assert (out / name).is_file(), name
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [0, 40, 80]
    assert rows[-1]["updates"] > 0 and "q_action_loss" in rows[-1] and "bcsr_win_rate" in rows[-1]
    assert list(csv.DictReader((out / "metrics.csv").open()))[-1]["env_steps"] == "80"
    config = json.loads((out / "config.json").read_text())
    assert config["type"] == "dfx_finetuned" and config["base_source"] == ""  # a local base: the bundled base/
    assert json.loads((out / "train_config.json").read_text())["base"]["path"] == "base"
    assert json.loads((out / "run_config.json").read_text())["exploration_resolved"] == vars(PRESETS["dfexpense"])
    assert main(["eval", f"--policy.path={out}", "--episodes=2", "--n_envs=2", f"--output={tmp_path / 'e.json'}"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 2
    assert "two_route: success" in capsys.readouterr().out
    assert "dfexpense: eval success rate" in tiny_run.stdout


def test_same_seed_repeats_the_run(tiny_run, tmp_path):
    """The shared tiny run, made again with the same arguments in another folder: the same metrics."""
    out = tmp_path / "again"
    args = [f"--output_dir={out}" if a.startswith("--output_dir=") else a for a in tiny_run.args]
    assert main(args) == 0
    runs = [[json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()] for d in (tiny_run.dir, out)]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s" and not k.startswith("time_")}  # noqa: E731
                          for r in rows]
    assert strip(runs[0]) == strip(runs[1]) and runs[0][-1]["updates"] > 0


@pytest.mark.parametrize("algo,preset", PRESET_CASES)
def test_every_preset_drives_the_fleet_collector(algo, preset, tiny_base):
    """A preset is a configuration of the fleet collector; each one drives it on the tiny base: the candidates it
    proposes (M, of which p BC-SR), how they are scored (the ensemble's e, recomputed from q with the preset's alpha,
    value and normalization, or the baseline's own models) and chosen (argmax, sampled, or vanilla's one sample),
    and rows that train the agent (and the baseline's models). `--preset` itself: test_presets_resolve_as_documented,
    test_bad_finetune_arguments; whole runs: the two tests above (DSRL-NA) and test_resfit.py (ResFiT)."""
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.agents.resfit import ResFiTConfig
    from lerobot_dfx.envs import make_vector_env
    from lerobot_dfx.exploration.explorers import ExplorerConfig, make_explorer
    from lerobot_dfx.exploration.scoring import exploration_terms
    from lerobot_dfx.policies.finetuned import agent_dims, make_agent
    from lerobot_dfx.rl.buffer import ReplayBuffer
    from lerobot_dfx.rl.collector import FleetCollector
    from lerobot_dfx.rl.nstep import NStepAccumulator

    cfg, n, image = PRESETS[preset], 3, preset == "e3b_image"
    # Time limit 6: episodes end mid-chunk, so the rows cover episode ends too.
    venv = make_vector_env("two_route", n, max_episode_steps=6, **(dict(cameras=["top"], camera_size=32) if image else {}))
    torch.manual_seed(0)
    dims = agent_dims(tiny_base)
    algo_cfg = (DSRLConfig if algo == "dsrl" else ResFiTConfig)(hidden=16, layers=2, ensemble_size=3, batch_size=8)
    agent = make_agent(algo, dims, algo_cfg)
    explorer = make_explorer(cfg.interest, ExplorerConfig(
        hidden=16, batch_size=4, ensemble_size=2, image_size=16,
        encoder="test_explorers:tiny_conv_encoder" if image else "state"), dims, n, venv.single_observation_space)
    assert (explorer is None) == (cfg.interest == "ensemble")
    collector = FleetCollector(venv, tiny_base, agent, cfg, seed=0, explorer=explorer)
    decisions = []
    collector.on_decision = decisions.append
    collector.reset()
    nstep = NStepAccumulator(algo_cfg.n_step if algo == "resfit" else 1, algo_cfg.gamma, n)
    buffer = ReplayBuffer(256, dims["obs_dim"], dims["noise_shape"][0] * dims["noise_shape"][1], dims["chunk_dim"])
    for _ in range(16):
        rows = collector.step()
        if rows is not None and (rows := nstep.add(rows)) is not None:
            buffer.add(**rows)
    venv.close()

    assert collector.stats.env_steps == 16 * n and collector.stats.episodes >= n and len(decisions) >= 4
    for d in decisions:
        assert d.noises.shape[:2] == d.chunks.shape[:2] == (len(d.agents), cfg.m)
        assert int(d.is_bcsr.sum()) == cfg.p and bool(d.is_bcsr[: cfg.p].all())
        assert ((d.chosen >= 0) & (d.chosen < cfg.m)).all()
        if not cfg.scored:  # vanilla: the actor's single sample, executed as is
            assert d.q is None and d.terms is None and not d.chosen.any()
            continue
        assert d.q.shape == (len(d.agents), cfg.m, 3)
        ensemble = exploration_terms(d.q, cfg.alpha, cfg.value, cfg.normalization).e
        if cfg.interest == "ensemble":
            torch.testing.assert_close(d.terms.e, ensemble)
        else:  # the baseline's own models score the candidates
            assert not torch.allclose(d.terms.e, ensemble)
        if cfg.selection == "argmax":
            assert torch.equal(d.chosen, d.terms.e.argmax(-1))
    if cfg.selection == "sample":
        assert any(not torch.equal(d.chosen, d.terms.e.argmax(-1)) for d in decisions)
    assert collector.stats.decisions == sum(len(d.agents) for d in decisions)

    g = torch.Generator().manual_seed(0)
    assert len(buffer) >= 8
    stats = agent.update(buffer.sample(8, g), tiny_base, g)
    assert np.isfinite(stats["q_action_loss"])
    if explorer is not None:
        assert len(explorer.memory) > 0
        losses = explorer.update(g)
        assert losses and all(np.isfinite(v) for v in losses.values())


@pytest.mark.slow
@pytest.mark.parametrize("preset", sorted(set(PRESETS) - {"e3b_image"}))  # e3b_image needs cameras: test_explorers
def test_every_preset_runs(preset, tiny_base_dir, tmp_path):
    """Slow: each preset as a whole run. In the default run, test_every_preset_drives_the_fleet_collector tests
    every preset in the collector, test_finetune_runs_end_to_end_and_eval_loads_its_checkpoint a whole run (and
    test_explorers.py the baselines' runs)."""
    assert main(tiny_args(tiny_base_dir, tmp_path / preset, preset=preset, steps=48)) == 0


def test_presets_resolve_as_documented():
    assert FinetuneConfig(preset="dfexpense").exploration.__dict__ == dict(
        m=3, p=1, alpha=0.5, value="min", normalization="fleet", selection="argmax", temperature=1.0, interest="ensemble")
    from lerobot_dfx.cli import parse_config

    cfg = FinetuneConfig(preset="maxq")
    assert cfg.exploration.alpha == 0.0 and cfg.exploration.p == 0 and cfg.method == "maxq"
    cfg = parse_config(FinetuneConfig, ["--exploration.type=maxq", "--exploration.p=1"], "test")
    assert cfg.exploration.p == 1 and cfg.exploration.alpha == 0.0  # explicit fields override the type's defaults
    assert parse_config(FinetuneConfig, ["--preset=maxq"], "test").exploration == cfg.exploration.__class__()


def test_bad_finetune_arguments(tiny_base_dir, tmp_path, capsys):
    assert main(tiny_args(tiny_base_dir, tmp_path / "a", preset="greedy")) == 2
    assert "--preset='greedy': must be one of 'dfexpense', 'vanilla'" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "b") + ["--exploration.p=5"]) == 2
    assert "--exploration.p=5: must be an integer in [0, m=3]" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "c") + ["--algorithm.ensemble_size=1"]) == 2
    assert "algorithm.ensemble_size=1: must be >= 2" in capsys.readouterr().err
    assert main(tiny_args(tmp_path / "nobase", tmp_path / "d")) == 2
    assert "does not exist" in capsys.readouterr().err
