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

from lerobot_dfx.config_types import BUILTIN_BASE, BUILTIN_DATASET_ROOT, DatasetConfig
from lerobot_dfx.datasets.lerobot_dataset import ACTION, ChunkWindows, load_dataset
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.utils import seed_everything
from lerobot_dfx.validation import (
    FieldError,
    at_least,
    non_empty,
    non_negative,
    output_folder,
    positive,
    recheck,
    require,
)

log = logging.getLogger(__name__)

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

    def __post_init__(self):
        if self.type not in ("diffusion", "flow"):
            raise FieldError("type", self.type, "'diffusion' or 'flow'",
                             text=f"type must be 'diffusion' or 'flow', got {self.type!r}")
        for name in ("n_obs_steps", "horizon", "n_groups", "num_train_timesteps", "num_inference_steps"):
            at_least(self, name, 1)
        self._check_unet()
        k = 2 ** len(self.down_dims)
        require(self, "horizon", self.horizon % k == 0, f"a multiple of 2**len(down_dims) = {k}")
        most = self.horizon - self.n_obs_steps + 1
        require(self, "n_action_steps", isinstance(self.n_action_steps, int) and 1 <= self.n_action_steps <= most,
                f"an integer in [1, horizon - n_obs_steps + 1 = {most}]")
        if self.type == "diffusion":  # DDIM cannot take more steps than the schedule has
            require(self, "num_inference_steps", self.num_inference_steps <= self.num_train_timesteps,
                    f"<= num_train_timesteps = {self.num_train_timesteps} (DDIM)")

    def _check_unet(self):
        """The U-Net's own constraints (LeRobot's conv U-Net, also used by the flow policy)."""
        dims = self.down_dims
        require(self, "down_dims", len(dims) > 0 and all(isinstance(d, int) and d >= 1 for d in dims),
                "a non-empty list of integers >= 1, e.g. [32, 64]")
        require(self, "n_groups", all(d % self.n_groups == 0 for d in dims),
                f"a divisor of every down_dims entry {list(dims)}")
        # An even kernel makes each convolution one step longer than its input (padding kernel_size // 2).
        require(self, "kernel_size", isinstance(self.kernel_size, int) and self.kernel_size >= 1
                and self.kernel_size % 2 == 1, "an odd integer >= 1")
        # The sinusoidal step embedding has dim // 2 frequencies (dim // 2 - 1 in a denominator) and dim outputs.
        e = self.diffusion_step_embed_dim
        require(self, "diffusion_step_embed_dim", isinstance(e, int) and e >= 4 and e % 2 == 0,
                "an even integer >= 4")


@dataclass
class PretrainConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    # Where the policy folder is written.
    output_dir: str = BUILTIN_BASE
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

    def __post_init__(self):
        at_least(self, "steps", 1)
        at_least(self, "batch_size", 1)
        positive(self, "lr")
        at_least(self, "warmup_steps", 0)
        non_negative(self, "weight_decay")
        at_least(self, "seed", 0)
        at_least(self, "log_every", 1)
        at_least(self, "builtin_demos", 1)
        non_empty(self, "output_dir")
        output_folder(self, "output_dir")
        from lerobot_dfx.policies.frozen_base import check_device

        check_device(self.device)

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that was made was checked by __post_init__)."""
        recheck(self)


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


def normalized_batch(raw: dict, normalizer, device: str) -> dict:
    """A sampled window batch through the policy's normalizer, as the policy's forward takes it."""
    from lerobot.processor import TransitionKey

    obs = {k: v for k, v in raw.items() if k.startswith("observation.")}
    normalized = normalizer({TransitionKey.OBSERVATION: obs, TransitionKey.ACTION: raw[ACTION]})
    batch = {**normalized[TransitionKey.OBSERVATION], ACTION: normalized[TransitionKey.ACTION],
             "action_is_pad": raw["action_is_pad"]}
    return {k: v.to(device) for k, v in batch.items()}


def save_policy_folder(out: Path, policy, preprocessor, postprocessor) -> None:
    """A LeRobot policy folder (config, weights, processors) in `out`, replacing what was there."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    policy.save_pretrained(out)
    preprocessor.save_pretrained(out)
    postprocessor.save_pretrained(out)


def pretrain(cfg: PretrainConfig, progress: bool = True) -> dict:
    recheck(cfg)  # a config changed after it was made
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
    from lerobot.processor import NormalizerProcessorStep, make_default_pre_post_processors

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
        batch = normalized_batch(windows.sample(cfg.batch_size, generator), normalizer, cfg.device)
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
    save_policy_folder(out, policy, preprocessor, postprocessor)
    summary = {
        "output_dir": str(out), "dataset": {"repo_id": cfg.dataset.repo_id, "root": cfg.dataset.root},
        "episodes": dataset.meta.total_episodes, "frames": dataset.meta.total_frames,
        "parameters": sum(p.numel() for p in policy.parameters()), "loss_history": history,
        "config": asdict(cfg),
    }
    (out / "pretrain_summary.json").write_text(json.dumps(summary, indent=2))
    return summary
