"""E3B (Henaff et al., 2022) adapted to choose among the candidate chunks, as in the paper's Section 5.

Vanilla E3B adds an elliptical episodic bonus to the rewards of trajectories already collected. Here it scores
each candidate a_m of an agent before execution, with a learned dynamics model g that predicts the embedding of
the state the chunk leads to:

    z = phi(s),   z'_m = z + g(z, a_m),   b_m = z'_m^T C^-1 z'_m,   e_m = v_bar_m + alpha * b_bar_m

C = ridge * I + sum of z z^T over the states of the agent's current episode where it decided (the current one
included), kept as C^-1 with Sherman-Morrison rank-one updates and reset at every episode start; v = min over
the critic heads, as DF-ExpEnse's; b_bar and v_bar are normalized like DF-ExpEnse's terms.

phi: E3B-State learns it on the base's observation features with E3B's inverse-dynamics objective (predict the
executed chunk from phi(s), phi(s')); with a frozen image encoder (E3B-DINO in the paper) phi is that encoder.
g is trained to predict phi(s') (held fixed) from phi(s) and the executed chunk, on the explorer's own memory
of finished decisions.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_dfx.agents.networks import mlp
from lerobot_dfx.exploration.encoders import FrozenImageEncoder
from lerobot_dfx.exploration.explorers import ExplorerConfig, TransitionMemory
from lerobot_dfx.exploration.scoring import ExplorationTerms, interest_terms, value_term


class E3BExplorer(nn.Module):
    def __init__(self, cfg: ExplorerConfig, obs_dim: int, chunk_dim: int, n_agents: int,
                 encoder: FrozenImageEncoder | None = None, device=None):
        super().__init__()
        self.cfg, self.encoder = cfg, encoder
        self.learned = encoder is None
        if self.learned:  # E3B-State: phi and its inverse-dynamics head are learned
            x_dim, z_dim = obs_dim, cfg.embed_dim
            self.phi = mlp(x_dim, cfg.hidden, z_dim, cfg.layers, "relu")
            self.inverse = mlp(2 * z_dim, cfg.hidden, chunk_dim, cfg.layers, "relu")
        else:  # a frozen encoder's features are the embedding
            x_dim = z_dim = encoder.dim
            self.phi = nn.Identity()
        self.dynamics = mlp(z_dim + chunk_dim, cfg.hidden, z_dim, cfg.layers, "relu")
        self.z_dim = z_dim
        # Per agent: C^-1 of its episode and the input x of its current decision (for the memory row).
        self.register_buffer("c_inv", torch.eye(z_dim).repeat(n_agents, 1, 1) / cfg.ridge)
        self.register_buffer("x", torch.zeros(n_agents, x_dim))
        # Initialized on the CPU, moved (with C^-1) before the optimizer is made; the memory on the same device.
        self.to(device)
        self.optim = torch.optim.Adam([p for p in self.parameters() if p.requires_grad], lr=cfg.lr)
        self.memory = TransitionMemory(cfg.memory_capacity, self.c_inv.device)

    def features(self, s: Tensor, raw_obs: dict) -> Tensor:
        """The input x of phi: the base's observation features (E3B-State) or the frozen encoder's."""
        return s if self.learned else self.encoder(raw_obs)

    def _visit(self, agents: np.ndarray, z: Tensor) -> None:
        """C <- C + z z^T for each agent, as C^-1 <- C^-1 - (C^-1 z)(C^-1 z)^T / (1 + z^T C^-1 z)."""
        c_inv = self.c_inv[agents]
        u = torch.einsum("nde,ne->nd", c_inv, z)
        self.c_inv[agents] = c_inv - torch.einsum("nd,ne->nde", u, u) / (1.0 + (z * u).sum(-1)).view(-1, 1, 1)

    @torch.no_grad()
    def bonus(self, agents: np.ndarray, x: Tensor, chunks: Tensor) -> Tensor:
        """b [n, M]: the elliptical bonus of each candidate's predicted next embedding (after visiting phi(x))."""
        n, m = chunks.shape[:2]
        z = self.phi(x)
        self._visit(agents, z)
        z_rep = z.unsqueeze(1).expand(-1, m, -1)
        z_next = z_rep + self.dynamics(torch.cat([z_rep, chunks.reshape(n, m, -1)], -1))
        return torch.einsum("nmd,nde,nme->nm", z_next, self.c_inv[agents], z_next)

    def terms(self, agents, s, raw_obs, chunks, q, value, alpha, normalization) -> ExplorationTerms:
        x = self.features(s, raw_obs)
        self.x[agents] = x
        b = self.bonus(agents, x, chunks)
        return interest_terms(value_term(q, value), b, alpha, normalization)

    def observe(self, agents, rows, raw_next_obs) -> None:
        x_next = rows["next_obs"] if self.learned else self.encoder(raw_next_obs)
        self.memory.add(self.x[agents], rows["chunk"], x_next)

    def end_episodes(self, agents) -> None:
        self.c_inv[agents] = torch.eye(self.z_dim, device=self.c_inv.device) / self.cfg.ridge

    def update(self, generator: torch.Generator | None = None) -> dict[str, float]:
        if len(self.memory) < self.cfg.batch_size:
            return {}
        batch = self.memory.sample(self.cfg.batch_size, generator)
        x, a, x_next = batch["x"], batch["a"], batch["x_next"]
        z, z_next = self.phi(x), self.phi(x_next)
        # g predicts where a chunk leads in embedding space; phi's targets are held fixed for it.
        z_in = z.detach()
        dynamics_loss = F.mse_loss(z_in + self.dynamics(torch.cat([z_in, a], -1)), z_next.detach())
        losses = {"e3b_dynamics_loss": dynamics_loss}
        if self.learned:  # E3B's representation objective: which chunk took phi(s) to phi(s')
            losses["e3b_inverse_loss"] = F.mse_loss(self.inverse(torch.cat([z, z_next], -1)), a)
        loss = sum(losses.values())
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        return {k: v.item() for k, v in losses.items()}
