"""Plan2Explore (Sekar et al., 2020) adapted to choose among the candidate chunks, as in the paper's Section 5.

An ensemble of J one-step dynamics models g_1..g_J, each predicting the change of the observation features a
chunk causes, s' - s, is trained on bootstrapped batches of finished decisions. A candidate's exploration
interest is the ensemble's disagreement about where it leads; the value is not used:

    d_m = mean over feature dims of Var_j[g_j(s, a_m)],    e_m = d_bar_m      (the most uncertain chunk is executed)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from lerobot_dfx.agents.networks import EnsembleMLP
from lerobot_dfx.exploration.explorers import ExplorerConfig, TransitionMemory
from lerobot_dfx.exploration.scoring import ExplorationTerms, interest_terms, value_term


class Plan2ExploreExplorer(nn.Module):
    def __init__(self, cfg: ExplorerConfig, obs_dim: int, chunk_dim: int, device=None):
        super().__init__()
        self.cfg = cfg
        self.models = EnsembleMLP(cfg.ensemble_size, obs_dim + chunk_dim, cfg.hidden, cfg.layers, "relu",
                                  out_dim=obs_dim).to(device)  # initialized on the CPU, moved before the optimizer
        self.optim = torch.optim.Adam(self.models.parameters(), lr=cfg.lr)
        self.memory = TransitionMemory(cfg.memory_capacity, next(self.models.parameters()).device)

    @torch.no_grad()
    def disagreement(self, s, chunks):
        """d [n, M]: variance over the J models of the predicted change, averaged over feature dims."""
        n, m = chunks.shape[:2]
        inputs = torch.cat([s.unsqueeze(1).expand(-1, m, -1), chunks.reshape(n, m, -1)], -1).reshape(n * m, -1)
        predictions = self.models(inputs)  # [J, n*M, obs_dim]
        return predictions.var(dim=0, correction=0).mean(-1).reshape(n, m)

    def terms(self, agents, s, raw_obs, chunks, q, value, alpha, normalization) -> ExplorationTerms:
        # v is kept for logging only: Plan2Explore picks by disagreement alone (value_weight 0, weight 1 on d).
        return interest_terms(value_term(q, value), self.disagreement(s, chunks), 1.0, normalization, value_weight=0.0)

    def observe(self, agents, rows, raw_next_obs) -> None:
        self.memory.add(rows["obs"], rows["chunk"], rows["next_obs"])

    def end_episodes(self, agents) -> None:
        """Plan2Explore keeps no episodic state."""

    def update(self, generator: torch.Generator | None = None) -> dict[str, float]:
        if len(self.memory) < self.cfg.batch_size:
            return {}
        batch = self.memory.sample(self.cfg.batch_size, generator, heads=self.cfg.ensemble_size)  # [J, B, .]
        x, a, x_next = batch["x"], batch["a"], batch["x_next"]
        loss = F.mse_loss(self.models(torch.cat([x, a], -1)), x_next - x) * self.cfg.ensemble_size
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        return {"p2e_dynamics_loss": loss.item() / self.cfg.ensemble_size}
