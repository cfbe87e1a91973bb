"""Shared fixtures: a few expert demos and tiny bases trained on them (session-scoped: built once per run)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach a hub
# Offscreen MuJoCo rendering without a display (scripts/setup.sh installs libosmesa6).
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
torch.set_num_threads(1)

TINY_MODEL = dict(down_dims=(16, 32), diffusion_step_embed_dim=16, n_groups=8)


def tiny_pretrain(dataset_root: Path, out: Path, model_type: str = "diffusion", steps: int = 30):
    from lerobot_dfx.pretrain import DatasetConfig, ModelConfig, PretrainConfig, pretrain

    cfg = PretrainConfig(
        dataset=DatasetConfig(repo_id="local/test", root=str(dataset_root)),
        model=ModelConfig(type=model_type, **TINY_MODEL),
        output_dir=str(out), steps=steps, batch_size=32, warmup_steps=5, log_every=10,
    )
    pretrain(cfg, progress=False)
    return out


@pytest.fixture(scope="session")
def demo_dataset(tmp_path_factory) -> Path:
    from lerobot_dfx.demos import DemosConfig, record_demos

    root = tmp_path_factory.mktemp("demos") / "two_route"
    record_demos(DemosConfig(num_episodes=6, output_dir=str(root), repo_id="local/test", seed=3), progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_base_dir(demo_dataset, tmp_path_factory) -> Path:
    return tiny_pretrain(demo_dataset, tmp_path_factory.mktemp("bases") / "diffusion")


@pytest.fixture(scope="session")
def tiny_flow_dir(demo_dataset, tmp_path_factory) -> Path:
    return tiny_pretrain(demo_dataset, tmp_path_factory.mktemp("bases") / "flow", model_type="flow")


@pytest.fixture()
def tiny_base(tiny_base_dir):
    from lerobot_dfx.base import FrozenBase

    return FrozenBase.from_pretrained(tiny_base_dir)


def random_history(base, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(batch, base.n_obs_steps, *base.feature_shapes()[k], generator=g) for k in base.observation_keys}
