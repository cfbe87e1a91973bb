"""The paper's other exploration baselines, adapted (as its Section 5 describes) to choose among the same candidates.

DF-ExpEnse scores each candidate chunk with the critic ensemble it trains anyway. The baselines score the *same*
M candidates (p of them BC-SR) with extra learned models, and go through the same normalization and selection
(`lerobot_dfx.exploration.scoring.interest_terms`), so only the exploration term differs:

    E3B:          e = v_bar + alpha * b_bar,   b = phi(s'_hat)^T C^-1 phi(s'_hat),  phi(s'_hat) = g(phi(s), a)
    Plan2Explore: e = d_bar,                   d = mean over dims of Var_j[g_j(s, a)]

with v = min over the critic heads (as DF-ExpEnse's), g a learned dynamics model, C the agent's episodic
covariance of visited embeddings and g_j a dynamics ensemble. Every explorer has the same small contract with the
collector (see `CandidateExplorer`): `terms` at a decision, `observe` when decisions finish, `end_episodes`, and
`update` (one gradient step of its models, called alongside each agent update).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from lerobot_dfx.devices import CPU, randint
from lerobot_dfx.exploration.config import INTERESTS
from lerobot_dfx.exploration.scoring import ExplorationTerms
from lerobot_dfx.validation import FieldError, at_least, positive, recheck, require

_ENCODER_SPEC = re.compile(r"[A-Za-z_][\w.]*:[\w.]+")  # torchvision:<arch> or package.module:factory


@dataclass
class ExplorerConfig:
    """Models of the E3B and Plan2Explore baselines (ignored by the ensemble-scored methods)."""

    # State representation of E3B: 'state' learns phi on the base's observation features with an inverse dynamics
    # head (E3B-State); anything else is a frozen encoder of the image observation (E3B with e.g. DINO weights):
    # 'torchvision:<arch>' (weights from encoder_weights, a local .safetensors file) or 'package.module:factory'
    # (a callable returning an nn.Module that maps images [B, 3, H, W] in ImageNet normalization to [B, D]).
    encoder: str = "state"
    # Local safetensors weights of a 'torchvision:<arch>' encoder (nothing is downloaded).
    encoder_weights: str = ""
    # The image observation the frozen encoder sees (default: the env's first `observation.images.*` key).
    image_key: str = ""
    # Images are resized to this size before the frozen encoder (DINO and ImageNet models: 224).
    image_size: int = 224
    # Learned embedding size of E3B-State's phi.
    embed_dim: int = 32
    # Hidden width and layers of every model (phi, inverse dynamics, dynamics).
    hidden: int = 128
    layers: int = 2
    # E3B's ridge: C starts as ridge * I at every episode start.
    ridge: float = 0.1
    # Plan2Explore's dynamics ensemble size.
    ensemble_size: int = 5
    lr: float = 1e-3
    batch_size: int = 128
    # Transitions kept for training the models (x, a, x'), one per finished decision.
    memory_capacity: int = 100_000

    def __post_init__(self):
        require(self, "encoder", self.encoder == "state" or _ENCODER_SPEC.fullmatch(self.encoder or "") is not None,
                "'state', 'torchvision:<arch>' or 'package.module:factory'")
        for name in ("embed_dim", "hidden", "layers", "batch_size", "memory_capacity", "image_size"):
            at_least(self, name, 1)
        if not (isinstance(self.ensemble_size, int) and self.ensemble_size >= 2):
            raise FieldError("ensemble_size", self.ensemble_size, "an integer >= 2 (disagreement needs two models)",
                             text=f"ensemble_size must be >= 2 (disagreement needs two models), got "
                                  f"{self.ensemble_size}")
        positive(self, "ridge", "lr")

    def validate(self) -> list[str]:
        """Problems of a config changed after it was made ([] for one that parsed: __post_init__ checked it)."""
        try:
            recheck(self)
        except FieldError as err:
            return [err.message("explorer.")]
        return []


class CandidateExplorer(Protocol):
    """What the fleet collector needs from an exploration baseline."""

    def terms(self, agents: np.ndarray, s: Tensor, raw_obs: dict, chunks: Tensor, q: Tensor, value: str,
              alpha: float, normalization: str) -> ExplorationTerms:
        """Scores of the candidates chunks [n, M, n_act, A] of `agents` at observation features s [n, C]."""

    def observe(self, agents: np.ndarray, rows: dict[str, Tensor], raw_next_obs: dict) -> None:
        """The decisions of `agents` finished as replay `rows` (next observations raw in raw_next_obs)."""

    def end_episodes(self, agents: np.ndarray) -> None:
        """The episodes of `agents` ended (episodic state resets)."""

    def update(self, generator: torch.Generator | None = None) -> dict[str, float]:
        """One gradient step of the explorer's models; returns losses."""


class TransitionMemory:
    """A ring buffer of (x, a, x') rows: the explorer's own training data (x may be a frozen encoder's features,
    which the agent's replay buffer does not hold), on the explorer's device (its models train on its batches)."""

    def __init__(self, capacity: int, device: torch.device | str = CPU):
        self.capacity, self.size, self.ptr = capacity, 0, 0
        self.device = torch.device(device)
        self.data: dict[str, Tensor] = {}

    def __len__(self) -> int:
        return self.size

    def add(self, x: Tensor, a: Tensor, x_next: Tensor) -> None:
        rows = {"x": x, "a": a, "x_next": x_next}
        if not self.data:
            self.data = {k: torch.zeros(self.capacity, v.shape[-1], dtype=v.dtype, device=self.device)
                         for k, v in rows.items()}
        idx = (self.ptr + torch.arange(len(x), device=self.device)) % self.capacity
        for k, v in rows.items():
            self.data[k][idx] = v.detach().to(self.device)
        self.ptr = (self.ptr + len(x)) % self.capacity
        self.size = min(self.capacity, self.size + len(x))

    def sample(self, batch_size: int, generator: torch.Generator | None = None, heads: int | None = None) -> dict:
        """A batch [B, .] (or one independent batch per ensemble member: [heads, B, .], bootstrapped)."""
        shape = (batch_size,) if heads is None else (heads, batch_size)
        idx = randint(self.size, shape, generator, self.device)
        return {k: v[idx] for k, v in self.data.items()}

    def state_dict(self) -> dict:
        return {"size": self.size, "ptr": self.ptr, **{k: v[: self.size].to(CPU, copy=True) for k, v in self.data.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.size, self.ptr = int(state["size"]), int(state["ptr"])
        self.data = {}
        if self.size:
            self.data = {k: torch.zeros(self.capacity, state[k].shape[-1], dtype=state[k].dtype, device=self.device)
                         for k in ("x", "a", "x_next")}
            for k in self.data:
                self.data[k][: self.size] = state[k]


def make_explorer(interest: str, cfg: ExplorerConfig, dims: dict, n_agents: int, observation_space=None,
                  device: torch.device | str = CPU):
    """The explorer of `interest` ('e3b' or 'plan2explore') on `device` (the learner's), or None for the
    ensemble-scored methods."""
    if interest == "ensemble":
        return None
    if interest == "e3b":
        from lerobot_dfx.exploration.e3b import E3BExplorer
        from lerobot_dfx.exploration.encoders import make_encoder

        encoder = make_encoder(cfg, observation_space, device)
        return E3BExplorer(cfg, dims["obs_dim"], dims["chunk_dim"], n_agents, encoder, device)
    if interest == "plan2explore":
        from lerobot_dfx.exploration.plan2explore import Plan2ExploreExplorer

        return Plan2ExploreExplorer(cfg, dims["obs_dim"], dims["chunk_dim"], device)
    raise ValueError(f"exploration.interest must be one of {INTERESTS}, got {interest!r}")
