"""The built-in task's base shipped with the package (lerobot_dfx/bases/two_route): intact, made by `pretrain`'s
defaults, what the main job starts from when outputs/bases/two_route is missing, and (slow) as good as a re-made one."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from types import SimpleNamespace

import pytest
import torch

from lerobot_dfx import bases
from lerobot_dfx.bases import SUMS, ShippedBaseError, check_sums, install_shipped_base, recorded_sums, shipped_base
from lerobot_dfx.config_types import BUILTIN_BASE

# What decides the weights pretraining makes (the rest says where files go, how often it logs).
TRAINING_FIELDS = ("dataset", "model", "steps", "batch_size", "lr", "warmup_steps", "weight_decay", "seed",
                   "builtin_demos")


def test_every_shipped_file_is_listed_with_its_hash():
    folder = shipped_base()
    check_sums(folder)
    assert set(recorded_sums(folder)) == {p.name for p in folder.iterdir()} - {SUMS}
    assert "model.safetensors" in recorded_sums(folder)


def test_shipped_base_was_made_with_pretrains_defaults():
    """Pretraining's defaults changed? Then the shipped base is stale: re-make it (lerobot_dfx/bases/two_route/
    README.md says how) and update SHA256SUMS."""
    from lerobot_dfx.commands.pretrain import PretrainConfig

    made_with = json.loads((shipped_base() / "pretrain_summary.json").read_text())["config"]
    defaults = json.loads(json.dumps(asdict(PretrainConfig())))  # tuples as the summary's lists
    assert {k: made_with[k] for k in TRAINING_FIELDS} == {k: defaults[k] for k in TRAINING_FIELDS}


def test_finetune_copies_the_shipped_base_only_when_missing(tmp_path, monkeypatch):
    from lerobot_dfx.commands.finetune import ensure_builtin_base

    monkeypatch.chdir(tmp_path)
    cfg = SimpleNamespace(base=SimpleNamespace(path=BUILTIN_BASE), task="two_route")
    ensure_builtin_base(cfg)
    for name in recorded_sums(shipped_base()):
        assert (tmp_path / BUILTIN_BASE / name).read_bytes() == (shipped_base() / name).read_bytes()
    made = tmp_path / BUILTIN_BASE / "model.safetensors"
    made.write_bytes(b"a base the user made")
    ensure_builtin_base(cfg)  # a base already there is the user's: kept
    assert made.read_bytes() == b"a base the user made"
    other = SimpleNamespace(base=SimpleNamespace(path="elsewhere"), task="two_route")
    ensure_builtin_base(other)  # another base asked for: nothing copied
    assert not (tmp_path / "elsewhere").exists()


def test_a_damaged_install_fails_naming_the_file(tmp_path, monkeypatch):
    damaged = tmp_path / "shipped"
    shutil.copytree(shipped_base(), damaged / "two_route")
    (damaged / "two_route" / "model.safetensors").write_bytes(b"truncated")
    monkeypatch.setattr(bases, "SHIPPED", damaged)
    with pytest.raises(ShippedBaseError, match="model.safetensors: sha256 differs"):
        install_shipped_base(tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing half-copied
    monkeypatch.setattr(bases, "SHIPPED", tmp_path / "none")
    assert install_shipped_base(tmp_path / "out") is False  # not shipped: the caller pretrains


def test_shipped_base_samples_chunks():
    from lerobot_dfx.policies.frozen_base import FrozenBase

    base = FrozenBase.from_pretrained(shipped_base(), num_inference_steps=4)
    obs = {k: torch.zeros(3, base.n_obs_steps, 4) for k in base.observation_keys}
    chunk = base.to_env_action(base.sample(obs, torch.randn(3, *base.noise_shape)))
    assert chunk.shape == (3, base.n_action_steps, 2) and torch.isfinite(chunk).all()


@pytest.mark.slow
def test_demos_and_pretrain_remake_a_base_as_good_as_the_shipped_one(tmp_path, monkeypatch):
    """Bit-identical only on a CPU with the same vector units (rounding), so the re-made base is compared by its
    success on the same 200 episodes: within 0.15 (3 standard errors of a difference at p = 0.5)."""
    from lerobot_dfx.commands.evaluate import EvalConfig, evaluate
    from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain
    from lerobot_dfx.config_types import PolicyRef

    monkeypatch.chdir(tmp_path)
    pretrain(PretrainConfig(), progress=False)  # the defaults: records the built-in demos first

    def success(path) -> float:
        return evaluate(EvalConfig(policy=PolicyRef(path=str(path)), episodes=200, output=""))["success_rate"]

    remade, shipped = success(BUILTIN_BASE), success(shipped_base())
    assert abs(remade - shipped) <= 0.15, (remade, shipped)
