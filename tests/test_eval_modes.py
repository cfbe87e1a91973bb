"""Both ways a finetuned policy can act, evaluated and saved: 'stochastic' (DSRL: a sample of the noise actor, the
DSRL reference's metric) and 'deterministic' (w = b tanh(mu(s)))."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import SHORT_EPISODES, random_history

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.cli import main
from lerobot_dfx.policies.finetuned import FinetunedPolicy, agent_dims
from lerobot_dfx.policies.frozen_base import FrozenBase


def run_args(base_dir, out, *extra):
    return ["finetune", f"--base.path={base_dir}", f"--output_dir={out}", "--total_env_steps=48", "--eval_every=24",
            "--eval_episodes=2", "--eval_n_envs=2", "--n_envs=2", "--learning_starts=8", "--algorithm.hidden=16",
            "--algorithm.layers=1", "--algorithm.ensemble_size=2", "--algorithm.batch_size=8",
            "--algorithm.noise_critic_steps=1", *extra]


def test_the_two_modes_act_as_documented(tiny_base_dir):
    base = FrozenBase.from_pretrained(tiny_base_dir, num_inference_steps=2)
    dims = agent_dims(base)
    torch.manual_seed(0)
    agent = DSRLNAAgent(dims["obs_dim"], tuple(dims["noise_shape"]), dims["chunk_dim"],
                        DSRLConfig(hidden=16, layers=1, ensemble_size=2))
    history = random_history(base, batch=3)
    s = base.condition(history)
    det = FinetunedPolicy(base, agent, seed=1, mode="deterministic")
    assert (det.act(history) == det.act(history)).all()  # the actor's mode: the same chunk every time
    expected = base.to_env_action(base.sample_conditioned(s, agent.deterministic_noise(s))).numpy()
    assert (det.act(history) == expected).all()
    sto = FinetunedPolicy(base, agent, seed=1, mode="stochastic")
    w = agent.sample_noise(s, 1, generator=torch.Generator().manual_seed(1))[:, 0]  # the actor's sample, by hand
    assert (sto.act(history) == base.to_env_action(base.sample_conditioned(s, w)).numpy()).all()
    assert not (sto.act(history) == sto.act(history)).all()  # a fresh sample per call
    with pytest.raises(ValueError, match="mode must be one of"):
        FinetunedPolicy(base, agent, mode="greedy")


def test_finetune_evaluates_both_modes_and_saves_the_better_one(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run_args(tiny_base_dir, out)) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    for row in rows:
        for mode in ("stochastic", "deterministic"):
            lo, rate, hi = (row[f"eval_{mode}_success_{k}"] for k in ("lo", "rate", "hi"))
            assert lo <= rate <= hi
        assert row["eval_success_rate"] == row["eval_stochastic_success_rate"]  # the first of eval_modes
    summary = json.loads((out / "summary.json").read_text())
    final = rows[-1]
    better = "deterministic" if final["eval_deterministic_success_rate"] > final["eval_stochastic_success_rate"] \
        else "stochastic"
    assert summary["policy_mode"] == better
    assert json.loads((out / "config.json").read_text())["policy_mode"] == better
    assert "acts in mode" in (out / "README.md").read_text()
    from huggingface_hub import ModelCard

    card = ModelCard.load(out / "README.md")  # the metadata parses back, both modes as model-index results
    assert card.data.library_name == "lerobot" and "dsrl" in card.data.tags and "two_route" in card.data.tags
    results = {r.metric_name.split(" ")[0]: r.metric_value for r in card.data.eval_results}
    assert results == {m: final[f"eval_{m}_success_rate"] for m in ("stochastic", "deterministic")}
    assert "lerobot-dfx finetune --config_path=train_config.json" in card.text
    assert json.loads((out / "train_config.json").read_text())["exploration"]["type"] == "dfexpense"
    capsys.readouterr()
    assert main(["eval", f"--policy.path={out}", "--episodes=2", "--n_envs=2", "--output=",
                 "--policy_mode=deterministic"]) == 0
    assert "(deterministic policy)" in capsys.readouterr().out


def test_one_eval_mode_and_a_chosen_saved_mode(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    # Episodes of 10 steps: what is checked is which modes are evaluated and saved, not how well they do.
    assert main(run_args(tiny_base_dir, out, "--eval_modes=[deterministic]", "--policy_mode=deterministic",
                         SHORT_EPISODES)) == 0
    row = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert "eval_stochastic_success_rate" not in row
    assert row["eval_success_rate"] == row["eval_deterministic_success_rate"]
    for folder in (out, out / "best"):
        assert json.loads((folder / "config.json").read_text())["policy_mode"] == "deterministic"
    # A saved mode is chosen by its own evaluations: one never evaluated cannot be kept.
    capsys.readouterr()
    assert main(run_args(tiny_base_dir, tmp_path / "other", "--eval_modes=[deterministic]",
                         "--policy_mode=stochastic")) == 2
    assert "--policy_mode='stochastic': must be 'best' or one of eval_modes ['deterministic']" in capsys.readouterr().err


@pytest.mark.parametrize("arg, message", [
    ("--eval_modes=[]", "--eval_modes=[]: must be a non-empty list of distinct"),
    ("--eval_modes=[greedy]", "--eval_modes=['greedy']: must be a non-empty list of distinct"),
    ("--policy_mode=greedy", "--policy_mode='greedy': must be one of 'best', 'stochastic', 'deterministic'"),
])
def test_bad_modes_are_refused_before_anything_runs(tiny_base_dir, tmp_path, capsys, arg, message):
    assert main(run_args(tiny_base_dir, tmp_path / "run", arg)) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
