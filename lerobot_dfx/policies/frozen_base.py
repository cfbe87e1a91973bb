"""The frozen base: a pretrained LeRobot diffusion (or flow) policy driven by an explicit initial noise.

DSRL steers a frozen generative policy through the noise it starts from, so sampling must be a deterministic
function of (observation, noise). LeRobot's diffusion policy is deterministic only with DDIM (eta = 0); a
checkpoint stored with DDPM is switched to DDIM on load, with the same training schedule. The flow policy
integrates with Euler steps, deterministic by construction.

`FrozenBase` is used with an explicit observation history (`ObservationHistory`), never with LeRobot's
`select_action` queues, so it works for any leading batch size (a fleet of N agents times M candidates).

Shapes: observation history tensors are [B, n_obs_steps, D]; noises are [B, horizon, A] or [B, M, horizon, A];
chunks are [B, n_action_steps, A] (or [B, M, n_action_steps, A]), in the policy's normalized action space.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor

from lerobot_dfx.errors import CheckpointError, ConfigError, FeatureMismatchError
from lerobot_dfx.policies.fast_sampling import TracedUNet, fast_ddim_scheduler_class, use_fast_mish
from lerobot_dfx.policies.lerobot_internals import check_model, conditional_sample, global_conditioning
from lerobot_dfx.timing import charge

SUPPORTED_TYPES = ("diffusion", "dfx_flow")


def _policy_class(policy_type: str):
    if policy_type == "diffusion":
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        return DiffusionPolicy
    if policy_type == "dfx_flow":
        from lerobot_dfx.policies.flow import FlowMatchingPolicy

        return FlowMatchingPolicy
    if policy_type == "dfx_finetuned":
        raise CheckpointError(
            "this folder is a `lerobot-dfx finetune` run (policy type 'dfx_finetuned'), not a base: pass its base/ "
            "subfolder (or the original base) as the base, or evaluate the run itself with `lerobot-dfx eval "
            "--policy.path=<run folder>`"
        )
    raise CheckpointError(
        f"unsupported policy type {policy_type!r}: lerobot-dfx finetunes bases of type {', '.join(SUPPORTED_TYPES)}"
    )


def check_device(device: str) -> None:
    """ConfigError unless `device` is a torch device string that exists on this machine."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as err:
        raise ConfigError(f"device {device!r} is not a torch device; expected cpu, cuda, cuda:<index> or mps") from err
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device {device!r} was asked for but CUDA is not available on this machine; "
                              "pass --device=cpu")
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ConfigError(f"device {device!r} does not exist: this machine has {torch.cuda.device_count()} "
                              "CUDA device(s), cuda:0 to cuda:N-1")
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"device {device!r} was asked for but MPS is not available on this machine; pass --device=cpu")


def check_inference_steps(num_inference_steps: int | None, config=None) -> None:
    """ConfigError unless num_inference_steps is null (the checkpoint's own) or >= 1, and, given the base's config,
    one its sampler takes: DDIM at most num_train_timesteps (diffusers' DDIMScheduler.set_timesteps refuses more);
    the flow policy's Euler integration takes any number."""
    if num_inference_steps is not None and num_inference_steps < 1:
        raise ConfigError(f"num_inference_steps must be >= 1 (or null: the checkpoint's own), got {num_inference_steps}")
    if config is not None and num_inference_steps is not None and config.type == "diffusion" \
            and num_inference_steps > config.num_train_timesteps:
        raise ConfigError(f"--num_inference_steps={num_inference_steps}: must be <= the base's num_train_timesteps = "
                          f"{config.num_train_timesteps} (DDIM takes at most one step per training timestep)")


def check_base_config(config, directory: Path, num_inference_steps: int | None) -> None:
    """The values that depend on the base, checked when it is loaded (before any env, run folder or training): the
    inference steps asked for, else the checkpoint's own, and its action chunk within its horizon."""
    check_inference_steps(num_inference_steps, config)
    own = config.num_inference_steps
    if num_inference_steps is None and own is not None and config.type == "diffusion" \
            and not 1 <= own <= config.num_train_timesteps:
        raise CheckpointError(f"{directory / 'config.json'} has num_inference_steps={own}, outside [1, "
                              f"num_train_timesteps = {config.num_train_timesteps}] (DDIM); pass --num_inference_steps="
                              f"<1..{config.num_train_timesteps}> or fix the checkpoint's config")
    most = config.horizon - config.n_obs_steps + 1
    if not 1 <= config.n_action_steps <= most:
        raise CheckpointError(f"{directory / 'config.json'} has n_action_steps={config.n_action_steps}, outside [1, "
                              f"horizon - n_obs_steps + 1 = {most}]: the chunk would run past the predicted actions; "
                              "the checkpoint's config is corrupted")


def resolve_pretrained(path_or_repo_id: str | os.PathLike, revision: str | None = None) -> Path:
    """A local directory holding config.json, model.safetensors and the processors, for a path or a hub id (the
    Hub's cache serves it offline with HF_HUB_OFFLINE=1)."""
    from lerobot_dfx.hub.resolve import resolve_folder

    return resolve_folder(path_or_repo_id, revision, missing="checkpoint directory",
                          flag="--base.path=<folder> for finetune, --policy.path=<folder> for eval")


def _load_config(directory: Path, device: str, overrides: Mapping[str, object]):
    config_file = directory / "config.json"
    weights = directory / "model.safetensors"
    for f in (config_file, weights):
        if not f.is_file():
            raise CheckpointError(
                f"checkpoint {directory} has no {f.name}; it is not a LeRobot policy folder (expected one written by "
                "`lerobot-dfx pretrain` or LeRobot: config.json, model.safetensors, policy_preprocessor.json, ...)"
            )
    try:
        raw = json.loads(config_file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{config_file} is not valid JSON ({err}); the checkpoint is corrupted") from err
    except OSError as err:
        raise CheckpointError(f"{config_file} cannot be read ({err.strerror or err})") from err
    if not isinstance(raw, dict):
        raise CheckpointError(f"{config_file} holds a {type(raw).__name__}, not a mapping of policy config fields "
                              "(type, input_features, ...); the checkpoint is corrupted")
    policy_type = raw.get("type")
    cls = _policy_class(policy_type)
    from lerobot.configs import PreTrainedConfig

    try:
        config = PreTrainedConfig.from_pretrained(directory)
    except Exception as err:  # draccus decoding errors have many types
        raise CheckpointError(f"{config_file} could not be decoded as a {policy_type} config: {err}") from err
    config.device = device
    for key, value in overrides.items():
        setattr(config, key, value)
    return cls, config


class FrozenBase:
    """A pretrained diffusion/flow policy with deterministic, noise-controlled, batched sampling.

    Weights never receive gradients (requires_grad is off and sampling runs under no_grad). `fast_sampling`
    replaces the U-Net's Mish modules by a vectorized one and samples through a frozen trace of the U-Net (equal
    to float32 rounding, lerobot_dfx.policies.fast_sampling); False keeps LeRobot's modules as they are (the
    benchmarks' reference side). `compile_backend` (e.g. "inductor") samples through torch.compile instead of the
    trace (lerobot_dfx.policies.compiled_base, CUDA graphs on a GPU); None: off.
    """

    def __init__(self, policy, preprocessor, postprocessor, num_inference_steps: int | None = None,
                 fast_sampling: bool = True, compile_backend: str | None = None):
        from lerobot.processor import NormalizerProcessorStep, UnnormalizerProcessorStep

        self.policy = policy.eval()
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.config = policy.config
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self._normalizer = next(s for s in preprocessor.steps if isinstance(s, NormalizerProcessorStep))
        self._unnormalizer = next(s for s in postprocessor.steps if isinstance(s, UnnormalizerProcessorStep))
        self.model = policy.diffusion
        check_model(self.model)  # the LeRobot internals we call are still there, or a loud error now
        self._unet = None
        if fast_sampling:
            use_fast_mish(self.model)
            self._unet = TracedUNet(self.model.unet)
        if compile_backend is not None:  # instead of the trace (lerobot_dfx.policies.compiled_base: for GPUs)
            from lerobot_dfx.policies.compiled_base import CompiledUNet

            self._unet = CompiledUNet(self.model.unet, compile_backend)
        if self.config.type == "diffusion":
            self.model.noise_scheduler = self._ddim_scheduler(self.config, fast=fast_sampling)
            self.config.noise_scheduler_type = "DDIM"
        if num_inference_steps is not None:
            check_inference_steps(num_inference_steps, self.config)
            self.model.num_inference_steps = num_inference_steps
            self.config.num_inference_steps = num_inference_steps
        self.observation_keys = [k for k in self.config.input_features]
        self._shapes = self.feature_shapes()  # for the per-call shape checks

    def evaluation_calls(self):
        """A context for calls whose count must not decide when sampling switches to the traced U-Net (a finetune's
        evaluations: lerobot_dfx.policies.fast_sampling, TracedUNet.uncounted); a no-op without fast sampling."""
        return self._unet.uncounted() if self._unet is not None else contextlib.nullcontext()

    @staticmethod
    def _ddim_scheduler(config, fast: bool = True):
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler

        # Same training schedule as the checkpoint; DDIM's step() uses eta=0 unless told otherwise.
        return (fast_ddim_scheduler_class() if fast else DDIMScheduler)(
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
        )

    # ---- construction ----------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(
        cls,
        path_or_repo_id: str | os.PathLike,
        *,
        num_inference_steps: int | None = None,
        device: str = "cpu",
        revision: str | None = None,
        fast_sampling: bool = True,
        compile_backend: str | None = None,
    ) -> FrozenBase:
        check_device(device)
        check_inference_steps(num_inference_steps)
        directory = resolve_pretrained(path_or_repo_id, revision)
        # Image bases must not download backbone weights in the constructor: the checkpoint holds them.
        policy_cls, config = _load_config(directory, device, {"pretrained_backbone_weights": None})
        check_base_config(config, directory, num_inference_steps)
        try:
            policy = policy_cls.from_pretrained(directory, config=config, strict=True)
        except Exception as err:
            raise CheckpointError(
                f"weights in {directory / 'model.safetensors'} could not be loaded into a {config.type} policy "
                f"({type(err).__name__}: {err}); the file is corrupted or belongs to another architecture"
            ) from err
        from lerobot.policies.factory import make_pre_post_processors

        try:
            pre, post = make_pre_post_processors(config, pretrained_path=str(directory))
        except Exception as err:
            raise CheckpointError(
                f"processors in {directory} (policy_preprocessor.json / policy_postprocessor.json and their "
                f"stats) could not be loaded ({type(err).__name__}: {err})"
            ) from err
        return cls(policy, pre, post, num_inference_steps=num_inference_steps, fast_sampling=fast_sampling,
                   compile_backend=compile_backend)

    # ---- shapes ----------------------------------------------------------------------------------------------
    @property
    def n_obs_steps(self) -> int:
        return self.config.n_obs_steps

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def n_action_steps(self) -> int:
        return self.config.n_action_steps

    @property
    def action_dim(self) -> int:
        return self.config.output_features[ACTION].shape[0]

    @property
    def noise_shape(self) -> tuple[int, int]:
        return (self.horizon, self.action_dim)

    @property
    def num_inference_steps(self) -> int:
        return self.model.num_inference_steps

    @property
    def device(self) -> torch.device:
        return next(self.policy.parameters()).device

    def feature_shapes(self) -> dict[str, tuple[int, ...]]:
        shapes = {k: tuple(f.shape) for k, f in self.config.input_features.items()}
        shapes[ACTION] = tuple(self.config.output_features[ACTION].shape)
        return shapes

    def check_compatible(self, observation_shapes: Mapping[str, tuple[int, ...]], action_shape: tuple[int, ...]):
        """Raise FeatureMismatchError naming both shapes when the env does not fit the checkpoint."""
        expected = self.feature_shapes()
        problems = []
        for key in self.config.input_features:
            if key not in observation_shapes:
                problems.append(f"{key}: the checkpoint expects {expected[key]}, the env has no such observation")
            elif tuple(observation_shapes[key]) != expected[key]:
                problems.append(f"{key}: the checkpoint expects {expected[key]}, the env gives {observation_shapes[key]}")
        if tuple(action_shape) != expected[ACTION]:
            problems.append(f"action: the checkpoint expects {expected[ACTION]}, the env takes {tuple(action_shape)}")
        if problems:  # one line: the CLI prints it as `lerobot-dfx <cmd>: error: ...`
            raise FeatureMismatchError("the base policy does not fit this env: " + "; ".join(problems)
                                       + " (use a base pretrained on this task, or the task it was pretrained on)")

    def _check_trailing_shape(self, key: str, value: Tensor) -> None:
        """FeatureMismatchError when a per-step vector (state, action) has another size than the checkpoint's."""
        expected = self._shapes[key]
        if len(expected) == 1 and tuple(value.shape[-1:]) != expected:
            raise FeatureMismatchError(f"{key}: the checkpoint expects {expected} per step, got values of shape "
                                       f"{tuple(value.shape)} (data or env of another task?)")

    # ---- normalization -----------------------------------------------------------------------------------------
    def normalize_observation(self, observation: Mapping[str, Tensor]) -> dict[str, Tensor]:
        from lerobot.processor import TransitionKey

        missing = [k for k in self.observation_keys if k not in observation]
        if missing:
            raise FeatureMismatchError(f"the base needs the observations {', '.join(missing)}, which were not given "
                                       f"(given: {', '.join(sorted(observation))})")
        obs = {k: torch.as_tensor(observation[k], dtype=torch.float32, device=self.device) for k in self.observation_keys}
        for k, v in obs.items():
            self._check_trailing_shape(k, v)
        return self._normalizer({TransitionKey.OBSERVATION: obs})[TransitionKey.OBSERVATION]

    def to_env_action(self, chunk: Tensor) -> Tensor:
        """Normalized action chunk (any leading dims) -> env actions."""
        from lerobot.processor import TransitionKey

        return self._unnormalizer({TransitionKey.ACTION: chunk})[TransitionKey.ACTION]

    def from_env_action(self, action: Tensor) -> Tensor:
        """Env actions (any leading dims) -> the policy's normalized action space."""
        from lerobot.processor import TransitionKey

        action = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        self._check_trailing_shape(ACTION, action)
        return self._normalizer({TransitionKey.ACTION: action})[TransitionKey.ACTION]

    # ---- sampling ----------------------------------------------------------------------------------------------
    @torch.no_grad()
    def condition(self, observation: Mapping[str, Tensor]) -> Tensor:
        """Raw observation history {key: [B, n_obs_steps, D]} -> the U-Net's global conditioning [B, C]."""
        with charge("base"):
            return self._condition(observation)

    def _condition(self, observation: Mapping[str, Tensor]) -> Tensor:
        obs = self.normalize_observation(observation)
        state = obs[OBS_STATE]
        if state.ndim != 3 or state.shape[1] != self.n_obs_steps:
            raise ValueError(
                f"observation history must be [B, n_obs_steps={self.n_obs_steps}, D], got {tuple(state.shape)}"
            )
        if self.config.image_features:
            obs["observation.images"] = torch.stack([obs[k] for k in self.config.image_features], dim=-4)
        return global_conditioning(self.model, obs)

    @torch.no_grad()
    def sample_conditioned(self, global_cond: Tensor, noise: Tensor) -> Tensor:
        """Deterministic chunk(s) from conditioning [B, C] and noise [B, H, A] or [B, M, H, A]."""
        if tuple(noise.shape[-2:]) != self.noise_shape:
            raise ValueError(f"noise must end in {self.noise_shape} (horizon, action_dim), got {tuple(noise.shape)}")
        lead = noise.shape[:-2]
        if noise.ndim == 4:
            global_cond = global_cond.unsqueeze(1).expand(-1, noise.shape[1], -1)
        flat_cond = global_cond.reshape(-1, global_cond.shape[-1])
        flat_noise = noise.reshape(-1, *self.noise_shape).to(self.device, torch.float32)
        if flat_cond.shape[0] != flat_noise.shape[0]:
            raise ValueError(f"noise leading dims {tuple(lead)} do not match {global_cond.shape[0]} observations")
        with charge("base"):
            trajectory = conditional_sample(self.model, flat_noise.shape[0], flat_cond, flat_noise, unet=self._unet)
        start = self.n_obs_steps - 1
        chunk = trajectory[:, start : start + self.n_action_steps]
        return chunk.reshape(*lead, self.n_action_steps, self.action_dim)

    def sample(self, observation: Mapping[str, Tensor], noise: Tensor) -> Tensor:
        """Raw observation history [B, n_obs, D] per key and noise -> normalized chunk; same noise, same chunk."""
        return self.sample_conditioned(self.condition(observation), noise)


@dataclass
class ObservationHistory:
    """The last `n_obs_steps` observations of each of N envs, as [N, n_obs_steps, D] tensors.

    At an episode start the history is filled with copies of the first observation (as LeRobot does), so an
    agent never sees the previous episode. With gymnasium's same-step autoreset the observation returned at an
    episode end is already the next episode's first one: pass `episode_start` = terminated | truncated.
    """

    n_obs_steps: int
    keys: tuple[str, ...] = (OBS_STATE, OBS_ENV_STATE)

    def __post_init__(self):
        self._history: dict[str, Tensor] = {}

    def reset(self, observation: Mapping[str, np.ndarray]) -> None:
        self._history = {
            k: torch.as_tensor(np.asarray(observation[k]), dtype=torch.float32)
            .unsqueeze(1)
            .repeat(1, self.n_obs_steps, *([1] * (np.asarray(observation[k]).ndim - 1)))
            for k in self.keys
        }

    def peek(self, observation: Mapping[str, np.ndarray]) -> dict[str, Tensor]:
        """The history as it would be after appending `observation` (same episode), without changing it."""
        if not self._history:
            raise RuntimeError("ObservationHistory used before reset")
        return {
            k: torch.cat([self._history[k][:, 1:], torch.as_tensor(np.asarray(observation[k]), dtype=torch.float32).unsqueeze(1)], dim=1)
            for k in self.keys
        }

    def push(self, observation: Mapping[str, np.ndarray], episode_start: np.ndarray | None = None) -> None:
        hist = self.peek(observation)
        if episode_start is not None and np.any(episode_start):
            idx = torch.as_tensor(np.flatnonzero(episode_start))
            for k in self.keys:
                new = hist[k][idx, -1:]
                hist[k][idx] = new.expand_as(hist[k][idx]).clone()
        self._history = hist

    def get(self) -> dict[str, Tensor]:
        return dict(self._history)
