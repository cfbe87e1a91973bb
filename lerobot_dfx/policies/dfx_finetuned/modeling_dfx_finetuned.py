"""A finetuned policy as a LeRobot `PreTrainedPolicy`: the frozen base steered by the DSRL-NA noise actor
(w = b tanh(mu(s))) or corrected by the ResFiT residual actor (a = clip(a_base + pi(s, a_base), -1, 1)), with
exploration off.

Inputs are what LeRobot's eval loop gives a policy after its preprocessor: one observation per env step, normalized
by the base's normalizer ({key: [B, ...]}). `select_action` keeps the last `n_obs_steps` observations and a queue of
the current chunk's actions (in the normalized action space; the postprocessor unnormalizes them), like LeRobot's
diffusion policy. The base's weights are not part of this module's state dict: `model.safetensors` holds only the
agent (actor, critics, target critic(s), temperature), and the base lives in `base/` (or at `config.base_path`).

Only JSON and safetensors are read.
"""

from __future__ import annotations

import os
import shutil
from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION, OBS_IMAGES
from torch import Tensor

from lerobot_dfx.errors import CheckpointError

from .configuration_dfx_finetuned import EMBEDDED_BASE, DfxFinetunedConfig

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
# Files of a LeRobot policy folder that are copied (the base) or loaded; never pickles.
POLICY_FILE_SUFFIXES = (".json", ".safetensors")


def make_agent(algo: str, dims: dict, algo_cfg):
    """A fresh DSRL-NA or ResFiT agent for a base of the given dimensions."""
    from lerobot_dfx.agents.config import algorithms
    from lerobot_dfx.agents.config import make_agent as make_algorithm_agent

    if algo not in algorithms():
        raise CheckpointError(f"unknown algo {algo!r} (expected one of {', '.join(algorithms())})")
    return make_algorithm_agent(algo_cfg, dims)


def resolve_folder(path_or_repo_id: str | os.PathLike, revision: str | None = None, **hub_kwargs) -> Path:
    """A local folder for a finetuned policy given as a directory or a Hub id (JSON, safetensors, README, base/)."""
    from lerobot_dfx.hub import resolve

    return resolve.resolve_folder(path_or_repo_id, revision, missing="policy folder", **hub_kwargs)


def resolve_base_dir(config: DfxFinetunedConfig, folder: Path | None) -> Path:
    from lerobot_dfx.policies.frozen_base import resolve_pretrained

    if folder is not None and not Path(config.base_path).is_absolute() and (folder / config.base_path).is_dir():
        return folder / config.base_path
    if config.base_path == EMBEDDED_BASE:
        raise CheckpointError(f"{folder} has no base/ folder: the finetuned policy's frozen base is missing")
    return resolve_pretrained(config.base_path, config.base_revision)


def copy_policy_files(src: Path, dst: Path, only_processors: bool = False) -> list[str]:
    """Copy what loading a LeRobot policy folder reads: config.json, model.safetensors and the processors' JSON and
    safetensors (the processors only, if asked). Nothing else: a base folder's other files (a pretraining summary,
    lerobot-train's train_config.json) name the machine that made it, and a finetuned policy is shared."""
    dst.mkdir(parents=True, exist_ok=True)
    copied = []
    for f in sorted(src.iterdir()):
        if not f.is_file() or f.suffix not in POLICY_FILE_SUFFIXES:
            continue
        processor = f.name.startswith(("policy_preprocessor", "policy_postprocessor"))
        if not processor and (only_processors or f.name not in ("config.json", WEIGHTS_NAME)):
            continue
        if (dst / f.name).resolve() != f.resolve():
            shutil.copyfile(f, dst / f.name)
        copied.append(f.name)
    return copied


class DfxFinetunedPolicy(PreTrainedPolicy):
    """The finetuned actor over the frozen base; `from_pretrained` rebuilds both from a folder or Hub id."""

    config_class = DfxFinetunedConfig
    name = "dfx_finetuned"

    def __init__(self, config: DfxFinetunedConfig, base=None, agent=None, base_dir: str | os.PathLike | None = None,
                 **kwargs):
        super().__init__(config)
        self.config: DfxFinetunedConfig = config
        # A FrozenBase (plain object, not an nn.Module): its weights stay out of this module's state dict.
        self.base = base
        self.base_dir = Path(base_dir) if base_dir is not None else None
        self.agent = agent if agent is not None else make_agent(config.algo, config.dims, config.algo_config)
        # ResFiT samples the base's noise: None draws from torch's global RNG (lerobot-eval seeds it with --seed).
        self.generator: torch.Generator | None = None
        self.reset()

    # ---- loading / saving ------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: DfxFinetunedConfig | None = None,
                        revision: str | None = None, strict: bool = True, base=None, **kwargs):
        from lerobot.configs import PreTrainedConfig
        from safetensors.torch import load_file

        from lerobot_dfx.policies.frozen_base import FrozenBase

        folder = resolve_folder(pretrained_name_or_path, revision, **kwargs)
        if config is None:
            try:
                config = PreTrainedConfig.from_pretrained(folder)
            except Exception as err:  # draccus decoding errors have many types
                raise CheckpointError(f"{folder / CONFIG_NAME} could not be decoded: {err}") from err
        if not isinstance(config, DfxFinetunedConfig):
            raise CheckpointError(f"{folder} holds a {config.type!r} policy, not a dfx_finetuned one")
        device = config.device or "cpu"
        base_dir = None
        if base is None:
            base_dir = resolve_base_dir(config, folder)
            base = FrozenBase.from_pretrained(base_dir, num_inference_steps=config.num_inference_steps, device=device)
        policy = cls(config, base=base, base_dir=base_dir)
        weights = folder / WEIGHTS_NAME
        try:
            state = load_file(str(weights))
            missing, unexpected = policy.load_state_dict(state, strict=strict)
        except Exception as err:
            raise CheckpointError(
                f"{weights} could not be loaded into a {config.algo} agent ({type(err).__name__}: {err}); the file "
                "is missing, corrupted or does not match config.json"
            ) from err
        policy.to(device)
        policy.eval()
        return policy

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        from safetensors.torch import save_file

        save_directory = Path(save_directory)
        if self.base_dir is None:
            raise CheckpointError("this policy does not know its base's folder (base_dir); it cannot be saved")
        self.config._save_pretrained(save_directory)
        state = state_dict if state_dict is not None else self.state_dict()
        tensors = {k: v.detach().contiguous().cpu() for k, v in state.items()}
        tmp = save_directory / (WEIGHTS_NAME + ".tmp")
        save_file(tensors, str(tmp), metadata={"format": "pt"})
        tmp.replace(save_directory / WEIGHTS_NAME)
        if self.config.base_path == EMBEDDED_BASE:
            copy_policy_files(self.base_dir, save_directory / EMBEDDED_BASE)
        # The base's processors at the top level: LeRobot's make_pre_post_processors(pretrained_path=folder).
        copy_policy_files(self.base_dir, save_directory, only_processors=True)

    def _apply(self, fn, recurse: bool = True):
        # .to(device) / .cuda() / .float() also move the frozen base, which is not a registered submodule.
        super()._apply(fn, recurse)
        if self.base is not None:
            self.base.policy._apply(fn, recurse)
        return self

    # ---- acting ----------------------------------------------------------------------------------------------
    def reset(self):
        """Clear the observation and action queues; call at every env reset."""
        self._queues = {k: deque(maxlen=self.config.n_obs_steps) for k in self._observation_keys()}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)

    def _observation_keys(self) -> list[str]:
        if self.base is not None:
            return list(self.base.observation_keys)
        return list(self.config.input_features or {})

    def _check_base(self):
        if self.base is None:
            raise RuntimeError("DfxFinetunedPolicy has no base; load it with DfxFinetunedPolicy.from_pretrained")

    @torch.no_grad()
    def condition(self, batch: dict[str, Tensor]) -> Tensor:
        """Normalized observation history {key: [B, n_obs_steps, ...]} -> the base's global conditioning [B, C]."""
        self._check_base()
        obs = {k: batch[k] for k in self.base.observation_keys}
        image_keys = list(self.base.config.image_features)
        if image_keys:
            obs[OBS_IMAGES] = torch.stack([obs[k] for k in image_keys], dim=-4)
        from lerobot_dfx.policies.lerobot_internals import global_conditioning

        return global_conditioning(self.base.model, obs)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None, **kwargs) -> Tensor:
        """The normalized action chunk [B, n_action_steps, A] for a normalized observation history.

        DSRL: the base fed the actor's noise, a sample or its mode as config.policy_mode says (`noise` is ignored:
        the actor chooses it). ResFiT: the base fed `noise` [B, horizon, A] (default: drawn from `self.generator`,
        or torch's global RNG) plus the residual (with its exploration noise when policy_mode is 'stochastic').
        """
        s = self.condition(batch)
        if noise is None or self.config.algo == "dsrl":
            return self.agent.policy_chunk(s, self.base, generator=self.generator, mode=self.config.policy_mode)
        a_base = self.base.sample_conditioned(s, noise)
        std = self.agent.cfg.exploration_std if self.config.policy_mode == "stochastic" else 0.0
        return self.agent.residual_chunk(s, a_base.flatten(1), std, self.generator).reshape(a_base.shape)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None, **kwargs) -> Tensor:
        """One normalized action [B, A] per env for the current (normalized) observation {key: [B, ...]}."""
        self._check_base()
        obs = {k: batch[k] for k in self.base.observation_keys}
        self._queues = populate_queues(self._queues, obs)
        if len(self._queues[ACTION]) == 0:
            history = {k: torch.stack(list(self._queues[k]), dim=1) for k in obs}
            chunk = self.predict_action_chunk(history, noise=noise)
            self._queues[ACTION].extend(chunk.transpose(0, 1))
        return self._queues[ACTION].popleft()

    # ---- training (not through LeRobot) -----------------------------------------------------------------------
    def forward(self, batch: dict[str, Tensor]):
        raise NotImplementedError(
            "a dfx_finetuned policy is trained online by `lerobot-dfx finetune`, not by lerobot-train"
        )

    def get_optim_params(self) -> dict:
        return self.agent.actor.parameters()
