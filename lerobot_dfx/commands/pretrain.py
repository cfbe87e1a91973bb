"""`lerobot-dfx pretrain`: behaviour cloning of a LeRobot diffusion (or flow) policy on a LeRobotDataset.

The result is an ordinary LeRobot policy folder (config.json, model.safetensors, policy_preprocessor.json,
policy_postprocessor.json and their stats), loadable by `DiffusionPolicy.from_pretrained` and
`make_pre_post_processors(config, pretrained_path=...)`. Defaults are CPU-sized for the built-in task.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from lerobot_dfx.datasets.lerobot_dataset import ACTION, ChunkWindows, load_dataset
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.utils import seed_everything

log = logging.getLogger(__name__)

BUILTIN_DATASET_ROOT = "outputs/demos/two_route"


@dataclass
class DatasetConfig:
    # Dataset repo id (a Hub id such as 'lerobot/pusht', or the local name stored in the dataset's metadata).
    repo_id: str = "local/two_route"
    # Local dataset folder. Leave empty (root=null) to load repo_id from the Hub or its offline cache.
    root: str | None = BUILTIN_DATASET_ROOT


@dataclass
class ModelConfig:
    # 'diffusion' (LeRobot DiffusionPolicy, DDIM sampling) or 'flow' (flow matching, Euler sampling).
    type: str = "diffusion"
    # Observation steps the policy conditions on.
    n_obs_steps: int = 2
    # Length of the predicted action sequence (a multiple of 2**len(down_dims)).
    horizon: int = 8
    # Actions executed per decision (the action chunk); at most horizon - n_obs_steps + 1.
    n_action_steps: int = 4
    # U-Net channel widths per level. CPU-sized default; LeRobot's own default is (512, 1024, 2048).
    down_dims: tuple[int, ...] = (32, 64)
    # Temporal convolution kernel size of the U-Net.
    kernel_size: int = 5
    # GroupNorm groups of the U-Net blocks (must divide every down_dims entry).
    n_groups: int = 8
    # Width of the diffusion-step (or flow-time) embedding.
    diffusion_step_embed_dim: int = 32
    # Diffusion training steps (the paper: 20 for Lift/Can, 100 for Square). Unused by 'flow'.
    num_train_timesteps: int = 20
    # Inference steps stored in the checkpoint: DDIM steps (paper: 8) or Euler steps (paper's Tool Hang: 10).
    num_inference_steps: int = 8


@dataclass
class PretrainConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    # Where the policy folder is written.
    output_dir: str = "outputs/bases/two_route"
    # Gradient steps.
    steps: int = 3000
    # Batch size (training windows per step).
    batch_size: int = 128
    # Adam learning rate (cosine decay after a linear warm-up).
    lr: float = 1e-3
    # Linear learning-rate warm-up steps.
    warmup_steps: int = 200
    # AdamW weight decay.
    weight_decay: float = 1e-6
    # Seed of the initialisation, the batch sampling and the diffusion noise.
    seed: int = 0
    # Log the mean training loss every this many steps.
    log_every: int = 500
    # Replace an existing output_dir (otherwise an existing folder is an error and is left untouched).
    overwrite: bool = False
    # When the dataset is the built-in default and is missing, record this many expert demos first.
    builtin_demos: int = 200
    # Torch device.
    device: str = "cpu"

    def validate(self):
        m = self.model
        if m.type not in ("diffusion", "flow"):
            raise ConfigError(f"model.type must be 'diffusion' or 'flow', got {m.type!r}")
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigError(f"steps and batch_size must be >= 1, got steps={self.steps}, batch_size={self.batch_size}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if self.warmup_steps < 0 or self.weight_decay < 0:
            raise ConfigError(f"warmup_steps and weight_decay must be >= 0, got warmup_steps={self.warmup_steps}, "
                              f"weight_decay={self.weight_decay}")
        if self.log_every < 1:
            raise ConfigError(f"log_every must be >= 1, got {self.log_every}")
        for name in ("n_obs_steps", "horizon", "kernel_size", "n_groups", "diffusion_step_embed_dim",
                     "num_train_timesteps", "num_inference_steps"):
            if getattr(m, name) < 1:
                raise ConfigError(f"model.{name} must be >= 1, got {getattr(m, name)}")
        if not m.down_dims or any(d < 1 for d in m.down_dims):
            raise ConfigError(f"model.down_dims must be a non-empty list of positive widths, e.g. [32,64]; got "
                              f"{list(m.down_dims)}")
        if m.horizon % (2 ** len(m.down_dims)) != 0:
            raise ConfigError(
                f"model.horizon={m.horizon} must be a multiple of 2**len(down_dims)={2 ** len(m.down_dims)}"
            )
        if not 1 <= m.n_action_steps <= m.horizon - m.n_obs_steps + 1:
            raise ConfigError(
                f"model.n_action_steps={m.n_action_steps} must be in [1, horizon - n_obs_steps + 1 = "
                f"{m.horizon - m.n_obs_steps + 1}]"
            )
        if any(d % m.n_groups for d in m.down_dims):
            raise ConfigError(f"every model.down_dims entry must be divisible by n_groups={m.n_groups}, got {m.down_dims}")
        from lerobot_dfx.policies.frozen_base import check_device

        check_device(self.device)


def build_policy_config(cfg: PretrainConfig, dataset_features: dict):
    from lerobot.configs.types import FeatureType
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_dfx.policies.flow import FlowMatchingConfig

    features = dataset_to_policy_features(dataset_features)
    m = cfg.model
    common = dict(
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION and k.startswith("observation.")},
        output_features={ACTION: features[ACTION]},
        n_obs_steps=m.n_obs_steps,
        horizon=m.horizon,
        n_action_steps=m.n_action_steps,
        down_dims=tuple(m.down_dims),
        kernel_size=m.kernel_size,
        n_groups=m.n_groups,
        diffusion_step_embed_dim=m.diffusion_step_embed_dim,
        num_inference_steps=m.num_inference_steps,
        pretrained_backbone_weights=None,
        device=cfg.device,
        push_to_hub=False,
    )
    if m.type == "flow":
        return FlowMatchingConfig(**common)
    return DiffusionConfig(noise_scheduler_type="DDIM", num_train_timesteps=m.num_train_timesteps, **common)


def pretrain(cfg: PretrainConfig, progress: bool = True) -> dict:
    cfg.validate()
    out = Path(cfg.output_dir)
    if out.exists() and any(out.iterdir()) and not cfg.overwrite:
        raise ConfigError(f"{out} already exists; pass --overwrite=true to replace it or choose another --output_dir")
    if cfg.dataset.root == BUILTIN_DATASET_ROOT and not Path(cfg.dataset.root).exists():
        from lerobot_dfx.commands.demos import DemosConfig, record_demos

        log.info("built-in dataset missing: recording %d expert demos into %s", cfg.builtin_demos, cfg.dataset.root)
        record_demos(DemosConfig(num_episodes=cfg.builtin_demos, output_dir=cfg.dataset.root), progress=progress)

    seed_everything(cfg.seed)
    dataset = load_dataset(cfg.dataset.repo_id, cfg.dataset.root)
    policy_cfg = build_policy_config(cfg, dataset.meta.features)
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.processor import NormalizerProcessorStep, TransitionKey, make_default_pre_post_processors

    from lerobot_dfx.policies.flow import FlowMatchingPolicy

    policy = (FlowMatchingPolicy if cfg.model.type == "flow" else DiffusionPolicy)(policy_cfg).to(cfg.device)
    preprocessor, postprocessor = make_default_pre_post_processors(policy_cfg, dataset_stats=dataset.meta.stats)
    normalizer = next(s for s in preprocessor.steps if isinstance(s, NormalizerProcessorStep))
    windows = ChunkWindows(dataset, policy_cfg.n_obs_steps, policy_cfg.horizon)

    from diffusers.optimization import get_scheduler

    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, betas=(0.95, 0.999), weight_decay=cfg.weight_decay)
    scheduler = get_scheduler("cosine", optimizer, num_warmup_steps=cfg.warmup_steps, num_training_steps=cfg.steps)
    generator = torch.Generator().manual_seed(cfg.seed)
    policy.train()
    history, running, t0 = [], 0.0, time.time()
    bar = tqdm(range(1, cfg.steps + 1), desc="pretrain", disable=not progress, unit="step", mininterval=2.0)
    for step in bar:
        raw = windows.sample(cfg.batch_size, generator)
        obs = {k: v for k, v in raw.items() if k.startswith("observation.")}
        normalized = normalizer({TransitionKey.OBSERVATION: obs, TransitionKey.ACTION: raw[ACTION]})
        batch = {**normalized[TransitionKey.OBSERVATION], ACTION: normalized[TransitionKey.ACTION],
                 "action_is_pad": raw["action_is_pad"]}
        batch = {k: v.to(cfg.device) for k, v in batch.items()}
        loss, _ = policy.forward(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        scheduler.step()
        running += loss.item()
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            history.append({"step": step, "loss": running / n, "seconds": time.time() - t0})
            bar.set_postfix(loss=f"{running / n:.4f}")
            log.info("step %d loss %.4f", step, running / n)
            running = 0.0
    policy.eval()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    policy.save_pretrained(out)
    preprocessor.save_pretrained(out)
    postprocessor.save_pretrained(out)
    summary = {
        "output_dir": str(out), "dataset": {"repo_id": cfg.dataset.repo_id, "root": cfg.dataset.root},
        "episodes": dataset.meta.total_episodes, "frames": dataset.meta.total_frames,
        "parameters": sum(p.numel() for p in policy.parameters()), "loss_history": history,
        "config": asdict(cfg),
    }
    (out / "pretrain_summary.json").write_text(json.dumps(summary, indent=2))
    return summary
