"""Finetuned policies are LeRobot policies: save -> PreTrainedPolicy-style from_pretrained -> the same actions;
LeRobot's factory, processors and eval-loop inputs; the model card."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import random_history
from safetensors.torch import load_file

from lerobot_dfx.agents.dsrl import DSRLConfig
from lerobot_dfx.agents.resfit import ResFiTConfig
from lerobot_dfx.policies.dfx_finetuned import DfxFinetunedConfig, DfxFinetunedPolicy
from lerobot_dfx.policies.finetuned import (
    FinetunedPolicy,
    agent_dims,
    is_finetuned_dir,
    load_finetuned,
    make_agent,
    save_finetuned,
)
from lerobot_dfx.policies.frozen_base import FrozenBase

ALGOS = {"dsrl": DSRLConfig(hidden=16, layers=2, ensemble_size=2),
         "resfit": ResFiTConfig(hidden=16, layers=2, ensemble_size=2)}


@pytest.fixture()
def base_dir(tiny_base_dir):
    return tiny_base_dir  # the session's tiny base (read only here: the policies copy it into their folders)


def trained_agent(base, algo, seed=0):
    torch.manual_seed(seed)
    agent = make_agent(algo, agent_dims(base), ALGOS[algo])
    with torch.no_grad():  # move the actor off its initialisation (ResFiT's starts at a zero residual)
        for p in agent.actor.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return agent.eval()


def run_config(base_dir, algo, **extra):
    return {"base": {"path": str(base_dir), "revision": None}, "algo": algo, "task": "two_route",
            "num_inference_steps": 3, "seed": 0, "preset": "dfexpense", "eval_episodes": 4, **extra}


def save_run(tmp_path, base_dir, algo, metrics=None):
    base = FrozenBase.from_pretrained(base_dir, num_inference_steps=3)
    agent = trained_agent(base, algo)
    out = tmp_path / algo
    out.mkdir()
    if metrics:
        (out / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in metrics))
    save_finetuned(out, agent, run_config(base_dir, algo), agent_dims(base))
    return out, base, agent


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_round_trip_gives_identical_actions(algo, base_dir, tmp_path):
    out, base, agent = save_run(tmp_path, base_dir, algo)
    policy = DfxFinetunedPolicy.from_pretrained(out)
    assert isinstance(policy.config, DfxFinetunedConfig) and policy.config.algo == algo
    assert policy.base.num_inference_steps == 3  # the steps the actor was trained with, not the checkpoint's
    saved = agent.state_dict()
    loaded = policy.agent.state_dict()
    assert saved.keys() == loaded.keys() and all(torch.equal(saved[k], loaded[k]) for k in saved)

    history = random_history(base, batch=3, seed=1)
    s = base.condition(history)
    mode = policy.config.policy_mode  # the saved policy acts in its saved mode
    expected = agent.policy_chunk(s, base, generator=torch.Generator().manual_seed(7), mode=mode)
    normalized = base.normalize_observation(history)
    policy.generator = torch.Generator().manual_seed(7)
    assert torch.equal(policy.predict_action_chunk(normalized), expected)
    # An explicit noise gives the same chunk as the same noise drawn inside (ResFiT) / is ignored (DSRL).
    generator = torch.Generator().manual_seed(7)
    noise = torch.randn((3, *base.noise_shape), generator=generator)
    policy.generator = generator if algo == "resfit" else torch.Generator().manual_seed(7)
    assert torch.equal(policy.predict_action_chunk(normalized, noise=noise), expected)
    # A second load acts the same as the first.
    again = DfxFinetunedPolicy.from_pretrained(out)
    again.generator = torch.Generator().manual_seed(7)
    assert torch.equal(again.predict_action_chunk(normalized), expected)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_lerobot_factory_processors_and_select_action(algo, base_dir, tmp_path):
    """What lerobot-eval does: config from the folder, policy class by type, processors from the folder, then
    preprocessor -> select_action -> postprocessor per env step; the actions equal lerobot-dfx's own policy's."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    out, base, _ = save_run(tmp_path, base_dir, algo)
    config = PreTrainedConfig.from_pretrained(out)
    assert config.type == "dfx_finetuned"
    assert get_policy_class(config.type) is DfxFinetunedPolicy
    policy = get_policy_class(config.type).from_pretrained(out, config=config)
    pre, post = make_pre_post_processors(config, pretrained_path=str(out))

    ours = load_finetuned(out, seed=3)
    assert isinstance(ours, FinetunedPolicy)
    first = random_history(base, batch=2, seed=4)
    history = {k: v[:, :1].expand_as(v).clone() for k, v in first.items()}  # an episode start: copies
    expected = ours.act(history)  # [2, n_action_steps, A] env actions
    torch.manual_seed(0)
    policy.generator = torch.Generator().manual_seed(3)
    policy.reset()
    step_obs = {k: v[:, 0] for k, v in history.items()}
    for t in range(base.n_action_steps):
        action = post(policy.select_action(pre({**step_obs, "task": ["", ""]})))
        assert action.shape == (2, base.action_dim)
        torch.testing.assert_close(action, torch.as_tensor(expected[:, t]), rtol=1e-5, atol=1e-5)
    assert len(policy._queues["action"]) == 0


def test_folder_layout_and_model_card(base_dir, tmp_path):
    metrics = [{"env_steps": 0, "eval_success_rate": 0.25, "eval_success_lo": 0.05, "eval_success_hi": 0.7,
                "eval_return": 0.25},
               {"env_steps": 80, "eval_success_rate": 0.75, "eval_success_lo": 0.3, "eval_success_hi": 0.95,
                "eval_return": 0.75}]
    out, _, _ = save_run(tmp_path, base_dir, "dsrl", metrics=metrics)
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json",
                 "base/config.json", "base/model.safetensors", "base/policy_preprocessor.json", "README.md",
                 "learning_curve.png"):
        assert name in files
    # Only JSON, safetensors and the card's Markdown/PNG: nothing that needs pickle to load.
    assert {p.rsplit(".", 1)[-1] for p in files} <= {"json", "safetensors", "md", "png", "jsonl"}
    assert {k.split(".")[0] for k in load_file(out / "model.safetensors")} == {"agent"}
    card = (out / "README.md").read_text()
    assert card.startswith("---\nlibrary_name: lerobot")
    assert "0.750" in card and "0.300-0.950" in card and "learning_curve.png" in card and "dfexpense" in card
    assert '"action_magnitude": 1.5' in card  # hyperparameters
    assert is_finetuned_dir(out) and not is_finetuned_dir(base_dir) and not is_finetuned_dir(tmp_path / "nothing")


def test_self_contained_folder_moves(base_dir, tmp_path):
    """The base is copied into the folder: moving the folder (or the base away) keeps it loadable."""
    import shutil

    out, base, agent = save_run(tmp_path, base_dir, "dsrl")
    moved = tmp_path / "elsewhere" / "policy"
    shutil.move(str(out), moved)
    policy = DfxFinetunedPolicy.from_pretrained(moved)
    history = random_history(base, batch=1)
    policy.generator = torch.Generator().manual_seed(3)
    assert torch.equal(policy.predict_action_chunk(base.normalize_observation(history)),
                       agent.policy_chunk(base.condition(history), base, torch.Generator().manual_seed(3),
                                          mode=policy.config.policy_mode))


def test_a_folder_without_a_dfx_finetuned_config_is_not_a_finetuned_policy(tmp_path):
    (tmp_path / "finetune_config.json").write_text("{}")  # the pre-release layout is not read any more
    assert not is_finetuned_dir(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"type": "dfx_finetuned"}))
    assert is_finetuned_dir(tmp_path)

def test_bad_folders_give_checkpoint_errors(base_dir, tmp_path):
    from lerobot_dfx.errors import CheckpointError

    with pytest.raises(CheckpointError, match="does not exist"):
        DfxFinetunedPolicy.from_pretrained(tmp_path / "missing")
    out, _, _ = save_run(tmp_path, base_dir, "dsrl")
    (out / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="model.safetensors could not be loaded"):
        DfxFinetunedPolicy.from_pretrained(out)
    with pytest.raises(CheckpointError, match="dfx_finetuned"):
        DfxFinetunedPolicy.from_pretrained(base_dir)


def test_the_base_config_is_read_once_per_version_of_its_file(base_dir, tmp_path):
    """A run saves its policy several times from one base: the base's config is parsed once, and again only once
    its config.json changed (a base re-made in place)."""
    import shutil

    from lerobot_dfx.errors import CheckpointError
    from lerobot_dfx.policies.finetuned import _base_config

    base = shutil.copytree(base_dir, tmp_path / "base")
    first = _base_config(base)
    assert _base_config(base) is first  # read once
    raw = json.loads((base / "config.json").read_text())
    raw["n_action_steps"] = first.n_action_steps - 1
    (base / "config.json").write_text(json.dumps(raw, indent=4))
    changed = _base_config(base)
    assert changed is not first and changed.n_action_steps == first.n_action_steps - 1
    with pytest.raises(CheckpointError, match="could not be read as a LeRobot policy config"):
        _base_config(tmp_path / "missing")
