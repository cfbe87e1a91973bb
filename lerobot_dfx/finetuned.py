"""A finetuned DSRL policy: the frozen base steered by the noise actor (exploration off), saved and reloaded.

Folder layout: `finetune_config.json` (the run's config, including the base's path or hub id and revision, and the
network dimensions), `agent.safetensors` (actor, action and noise critics, target critic, temperature).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.base import FrozenBase
from lerobot_dfx.errors import CheckpointError

CONFIG_NAME = "finetune_config.json"
WEIGHTS_NAME = "agent.safetensors"


class FinetunedPolicy:
    """actor -> base with the actor's deterministic noise w = b tanh(mu(s)): what evaluation runs."""

    def __init__(self, base: FrozenBase, agent: DSRLNAAgent):
        self.base, self.agent = base, agent
        self.n_obs_steps = base.n_obs_steps

    @torch.no_grad()
    def act(self, observation) -> np.ndarray:
        s = self.base.condition(observation)
        chunk = self.base.sample_conditioned(s, self.agent.deterministic_noise(s))
        return self.base.to_env_action(chunk).cpu().numpy()


def agent_dims(base: FrozenBase) -> dict:
    obs_dim = base.condition({k: torch.zeros(1, base.n_obs_steps, *s) for k, s in base.feature_shapes().items()
                              if k != "action"}).shape[-1]
    return {"obs_dim": obs_dim, "noise_shape": list(base.noise_shape), "chunk_dim": base.n_action_steps * base.action_dim}


def save_finetuned(directory: str | Path, agent: DSRLNAAgent, run_config: dict, dims: dict) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in agent.state_dict().items()}
    tmp = directory / (WEIGHTS_NAME + ".tmp")
    save_file(tensors, str(tmp))
    tmp.replace(directory / WEIGHTS_NAME)
    (directory / CONFIG_NAME).write_text(json.dumps({**run_config, "dims": dims}, indent=2))
    return directory


def is_finetuned_dir(path: str | Path) -> bool:
    return (Path(path) / CONFIG_NAME).is_file()


def load_finetuned(directory: str | Path, device: str = "cpu", num_inference_steps: int | None = None) -> FinetunedPolicy:
    directory = Path(directory)
    try:
        cfg = json.loads((directory / CONFIG_NAME).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{directory / CONFIG_NAME} could not be read ({err})") from err
    base_ref = cfg["base"]
    steps = num_inference_steps if num_inference_steps is not None else cfg.get("num_inference_steps")
    base = FrozenBase.from_pretrained(base_ref["path"], num_inference_steps=steps, device=device,
                                      revision=base_ref.get("revision"))
    dims = cfg["dims"]
    agent = DSRLNAAgent(dims["obs_dim"], tuple(dims["noise_shape"]), dims["chunk_dim"], DSRLConfig(**cfg["agent"]))
    try:
        agent.load_state_dict(load_file(str(directory / WEIGHTS_NAME)))
    except Exception as err:
        raise CheckpointError(f"{directory / WEIGHTS_NAME} could not be loaded ({type(err).__name__}: {err})") from err
    return FinetunedPolicy(base, agent.eval())
