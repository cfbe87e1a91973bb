"""Configuration of a finetuned policy: a frozen LeRobot diffusion/flow base plus the DSRL-NA noise actor or the
ResFiT residual actor learned by `lerobot-dfx finetune`.

The base is referenced by `base_path`: "base" (the default written by `lerobot-dfx finetune`) is a complete copy of
the base's LeRobot folder inside the finetuned folder, which makes the folder self-contained (it can be pushed to
the Hub and loaded anywhere); any other value is a local directory or a Hub id (with `base_revision`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from lerobot_dfx.agents.dsrl import DSRLConfig
from lerobot_dfx.agents.resfit import ResFiTConfig

EMBEDDED_BASE = "base"


@PreTrainedConfig.register_subclass("dfx_finetuned")
@dataclass
class DfxFinetunedConfig(PreTrainedConfig):
    # Observation history length and executed chunk length: the base's (copied at save time).
    n_obs_steps: int = 2
    n_action_steps: int = 8
    horizon: int = 16
    # The frozen base: "base" = the copy inside this folder; otherwise a local directory or a Hub id.
    base_path: str = EMBEDDED_BASE
    # Hub revision of base_path when it is a Hub id.
    base_revision: str | None = None
    # Where the base came from when it was finetuned (provenance only: a path or Hub id, and its revision).
    base_source: str = ""
    base_source_revision: str | None = None
    # The base's policy type (diffusion or dfx_flow).
    base_type: str = "diffusion"
    # DDIM / Euler steps of the base: the value the actor was trained with (null: the base checkpoint's).
    num_inference_steps: int | None = None
    # 'dsrl' (noise actor steering the base's initial noise) or 'resfit' (residual on the base's chunk).
    algo: str = "dsrl"
    # How it acts: 'stochastic' (DSRL: a sample of the noise actor; ResFiT: the residual with its exploration noise)
    # or 'deterministic' (DSRL: w = b tanh(mu(s)); ResFiT: the residual alone). `lerobot-dfx finetune` saves the mode
    # that evaluated better at the end of the run (its --policy_mode).
    policy_mode: str = "stochastic"
    # Hyperparameters of the algorithm (only the one named by `algo` is used; they fix the network shapes).
    dsrl: DSRLConfig = field(default_factory=DSRLConfig)
    resfit: ResFiTConfig = field(default_factory=ResFiTConfig)
    # Network dimensions: conditioning features, the base's noise shape (horizon, action_dim), flat chunk size.
    obs_dim: int = 0
    noise_shape: list[int] = field(default_factory=lambda: [16, 2])
    chunk_dim: int = 0
    # The task it was finetuned on (lerobot-dfx task name) and the run's seed.
    task: str = ""
    seed: int = 0
    # The base's normalization of each feature type (its processors do the normalization).
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    def __post_init__(self):
        super().__post_init__()
        if self.algo not in ("dsrl", "resfit"):
            raise ValueError(f"algo must be 'dsrl' or 'resfit', got {self.algo!r}")
        if self.policy_mode not in ("stochastic", "deterministic"):
            raise ValueError(f"policy_mode must be 'stochastic' or 'deterministic', got {self.policy_mode!r}")
        if self.n_action_steps < 1 or self.n_obs_steps < 1:
            raise ValueError("n_obs_steps and n_action_steps must be >= 1")

    @property
    def algo_config(self) -> DSRLConfig | ResFiTConfig:
        return self.dsrl if self.algo == "dsrl" else self.resfit

    @property
    def dims(self) -> dict:
        return {"obs_dim": self.obs_dim, "noise_shape": list(self.noise_shape), "chunk_dim": self.chunk_dim}

    # ---- PreTrainedConfig's abstract interface -----------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        # Not trained by lerobot-train (online RL happens in `lerobot-dfx finetune`); a preset is still required.
        return AdamConfig(lr=getattr(self.algo_config, "lr", getattr(self.algo_config, "actor_lr", 1e-4)))

    def get_scheduler_preset(self):
        return None

    def validate_features(self) -> None:
        if self.output_features and "action" not in self.output_features:
            raise ValueError("a dfx_finetuned policy outputs 'action'")
