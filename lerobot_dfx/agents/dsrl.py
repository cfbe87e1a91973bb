"""DSRL-NA (noise aliasing): SAC over the frozen base's initial noise (the paper's Algorithm 1, update part).

Notation as in the paper: s observation features, w noise, a = pi_dp(s, w) the base's action chunk,
pi_theta the noise actor, Q^A = [Q_phi_1..Q_phi_K] the action critic ensemble, Q^W = [Q_psi_1..Q_psi_K] the noise
critic ensemble, alpha_ent the SAC temperature (not DF-ExpEnse's alpha).

    Q^A:  min_phi_k E[(Q_phi_k(s, a) - y)^2],   y = r + gamma (1 - terminal) [min_k Q^A_targ(s', a') - alpha_ent log pi(w'|s')],
          w' ~ pi_theta(s'), a' = pi_dp(s', w')
    Q^W:  min_psi_k E_{w ~ N(0, I)}[(Q_psi_k(s, w) - Q_phi_k(s, pi_dp(s, w)))^2]      (head k from head k)
    pi:   min_theta E[alpha_ent log pi(w|s) - min_k Q^W_k(s, w)],  w ~ pi_theta(s)
    alpha_ent: min E[-log alpha_ent (log pi(w|s) + target_entropy)]

The actor is a tanh-squashed Gaussian scaled by the action magnitude b: w = b * tanh(u), u ~ N(mu(s), sigma(s)).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_dfx.agents.config import AlgorithmConfig
from lerobot_dfx.agents.networks import EnsembleMLP, mlp
from lerobot_dfx.exploration.scoring import CandidateSpec, propose_noises

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@AlgorithmConfig.register_subclass("dsrl")
@dataclass
class DSRLConfig(AlgorithmConfig):
    """DSRL-NA hyperparameters. The defaults are CPU-sized (2 cores) for the built-in task; the paper's GPU-sized
    values (width 2048, 20-30 gradient steps, 10 distillation steps, tau 0.005, ...) are in configs/dsrl/*.yaml.

    Two defaults deviate from the paper on purpose, both measured on the built-in task: with 1 gradient step per
    decision round instead of 20, the target critic must move faster (tau 0.05, not 0.005) for values to
    propagate back over the ~12 decisions to the sparse reward; and the temperature starts at 0.001, because with
    target entropy 0 and a 16-dimensional noise a temperature near 1 makes the entropy bonus outweigh the sparse
    reward (longer, failing episodes collect more of it) and the critic learns to prefer failure.
    """

    # Hidden width of the actor and both critics (paper: 2048; HalfCheetah 1024).
    hidden: int = 128
    # Hidden layers of each network (paper: 3).
    layers: int = 3
    # Activation after each LayerNorm (paper: tanh).
    activation: str = "tanh"
    # Critic ensemble size K (shared by Q^A and Q^W; DF-ExpEnse scores with Q^A). Paper: 10 (Walker2d: 2).
    ensemble_size: int = 10
    # Adam learning rate of all networks and the temperature (paper: 3e-4).
    lr: float = 1e-3
    # Replay batch size (paper: 256).
    batch_size: int = 128
    # Discount per decision (one decision executes one action chunk). Paper: 0.99 (Square 0.999).
    gamma: float = 0.97
    # Polyak rate of the target Q^A, applied every gradient step (paper: 0.005).
    tau: float = 0.05
    # Action magnitude b: the actor's noise lies in [-b, b] (paper: 1.5; Walker 2.5; Tool Hang 1).
    action_magnitude: float = 1.5
    # SAC target entropy (paper: 0).
    target_entropy: float = 0.0
    # Initial SAC temperature (learned from there).
    init_temperature: float = 0.001
    # Q^W distillation steps per update, each on fresh w ~ N(0, I) (paper: 10).
    noise_critic_steps: int = 2
    # Gradient steps per decision round of the fleet (paper: 20; Lift 30).
    gradient_steps: int = 1
    # Heads in the TD target's min: 0 = all K (DSRL-NA), n = n heads drawn at random per update (REDQ-style, less
    # pessimistic with a large K).
    target_heads: int = 0


class NoiseActor(nn.Module):
    """pi_theta(w | s): tanh-squashed Gaussian over the flattened noise, scaled by b."""

    def __init__(self, obs_dim: int, noise_dim: int, hidden: int, layers: int, b: float, activation: str = "tanh"):
        super().__init__()
        if b <= 0:
            raise ValueError(f"action magnitude b must be > 0, got {b}")
        self.b = b
        self.noise_dim = noise_dim
        self.net = mlp(obs_dim, hidden, 2 * noise_dim, layers, activation)

    def _dist(self, s: Tensor) -> tuple[Tensor, Tensor]:
        mu, log_std = self.net(s).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, s: Tensor, num_samples: int | None = None, generator: torch.Generator | None = None):
        """Reparameterized w [B, D] (or [B, num_samples, D]) and log pi(w|s) of the squashed, scaled sample."""
        mu, log_std = self._dist(s)
        if num_samples is not None:
            mu, log_std = mu.unsqueeze(1).expand(-1, num_samples, -1), log_std.unsqueeze(1).expand(-1, num_samples, -1)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        u = mu + log_std.exp() * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |dw/du| = log b + log(1 - tanh(u)^2), the latter written stably as 2 (log 2 - u - softplus(-2u)).
        log_prob = log_prob - (math.log(self.b) + 2 * (math.log(2.0) - u - F.softplus(-2 * u))).sum(-1)
        return self.b * torch.tanh(u), log_prob

    def deterministic(self, s: Tensor) -> Tensor:
        return self.b * torch.tanh(self._dist(s)[0])


class DSRLNAAgent(nn.Module):
    def __init__(self, obs_dim: int, noise_shape: tuple[int, int], chunk_dim: int, cfg: DSRLConfig):
        super().__init__()
        self.cfg = cfg
        self.noise_shape = tuple(noise_shape)
        noise_dim = noise_shape[0] * noise_shape[1]
        self.actor = NoiseActor(obs_dim, noise_dim, cfg.hidden, cfg.layers, cfg.action_magnitude, cfg.activation)
        self.q_action = EnsembleMLP(cfg.ensemble_size, obs_dim + chunk_dim, cfg.hidden, cfg.layers, cfg.activation)
        self.q_action_target = copy.deepcopy(self.q_action).requires_grad_(False)
        self.q_noise = EnsembleMLP(cfg.ensemble_size, obs_dim + noise_dim, cfg.hidden, cfg.layers, cfg.activation)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_temperature)))
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.q_action_optim = torch.optim.Adam(self.q_action.parameters(), lr=cfg.lr)
        self.q_noise_optim = torch.optim.Adam(self.q_noise.parameters(), lr=cfg.lr)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=cfg.lr)

    # ---- acting ----------------------------------------------------------------------------------------------
    def action_values(self, s: Tensor, a: Tensor) -> Tensor:
        """Q^A_1..K(s, a) [B, K] for observation features s [B, C] and flattened chunks a [B, n*A]."""
        return self.q_action(torch.cat([s, a], dim=-1))

    @torch.no_grad()
    def sample_noise(self, s: Tensor, num_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """num_samples noises per observation from the actor: [B, num_samples, H, A]."""
        w, _ = self.actor(s, num_samples=num_samples, generator=generator)
        return w.reshape(s.shape[0], num_samples, *self.noise_shape)

    @torch.no_grad()
    def deterministic_noise(self, s: Tensor) -> Tensor:
        return self.actor.deterministic(s).reshape(s.shape[0], *self.noise_shape)

    @torch.no_grad()
    def propose_candidates(self, s: Tensor, spec: CandidateSpec, base, generator: torch.Generator | None = None):
        """M candidates per agent: p BC-SR noises N(0, I) then M - p actor samples, all through the base in one
        batched call. Returns noises [n, M, H, A] and chunks [n, M, n_act, A]."""
        noises = propose_noises(self.sample_noise(s, spec.m - spec.p, generator=generator), spec, generator=generator)
        return noises, base.sample_conditioned(s, noises)

    @torch.no_grad()
    def policy_chunk(self, s: Tensor, base, generator: torch.Generator | None = None) -> Tensor:
        """Exploration off: the base steered by the actor's deterministic noise w = b tanh(mu(s)). [B, n_act, A]."""
        return base.sample_conditioned(s, self.deterministic_noise(s))

    # ---- learning --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def td_target(self, r: Tensor, s_next: Tensor, a_next: Tensor, logp_next: Tensor, not_terminal: Tensor) -> Tensor:
        """y = r + gamma (1 - terminal) [min_k Q^A_targ(s', a') - alpha_ent log pi(w'|s')]."""
        q_next = self.q_action_target(torch.cat([s_next, a_next], -1))
        if 0 < self.cfg.target_heads < q_next.shape[-1]:
            q_next = q_next[:, torch.randperm(q_next.shape[-1])[: self.cfg.target_heads]]
        q_next = q_next.amin(-1)
        return r + self.cfg.gamma * not_terminal * (q_next - self.log_alpha.exp() * logp_next)

    def update(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> dict[str, float]:
        cfg = self.cfg
        s, a, r, s_next = batch["obs"], batch["chunk"], batch["reward"], batch["next_obs"]
        not_terminal = 1.0 - batch["terminal"].float()  # time-limit truncations bootstrap
        alpha_ent = self.log_alpha.exp().detach()

        # The base's chunks do not depend on the critics, so a' for the TD target and the distillation chunks
        # pi_dp(s, w0) of all noise-critic steps come from one batched base call (same math, fewer kernel calls).
        steps = cfg.noise_critic_steps
        with torch.no_grad():
            w_next, logp_next = self.actor(s_next, generator=generator)
            w0 = torch.randn((steps, s.shape[0], *self.noise_shape), generator=generator)
            conds = torch.cat([s_next, s.repeat(steps, 1)])
            noises = torch.cat([w_next.reshape(-1, *self.noise_shape), w0.reshape(-1, *self.noise_shape)])
            chunks = base.sample_conditioned(conds, noises).flatten(1)
            a_next, a0 = chunks[: s.shape[0]], chunks[s.shape[0] :].reshape(steps, s.shape[0], -1)

        # Q^A by TD on executed chunks, min over the target ensemble at s'.
        y = self.td_target(r, s_next, a_next, logp_next, not_terminal)
        q = self.action_values(s, a)
        q_action_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
        self.q_action_optim.zero_grad(set_to_none=True)
        q_action_loss.backward()
        self.q_action_optim.step()

        # Q^W distilled head by head from (the updated) Q^A on w ~ N(0, I).
        for j in range(steps):
            with torch.no_grad():
                target = self.action_values(s, a0[j])
            q_noise_loss = (self.q_noise(torch.cat([s, w0[j].flatten(1)], -1)) - target).pow(2).mean(0).sum()
            self.q_noise_optim.zero_grad(set_to_none=True)
            q_noise_loss.backward()
            self.q_noise_optim.step()

        # Actor maximizes min_k Q^W_k(s, w) with the entropy bonus.
        w, logp = self.actor(s, generator=generator)
        actor_loss = (alpha_ent * logp - self.q_noise(torch.cat([s, w], -1)).amin(-1)).mean()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + cfg.target_entropy)).mean()
        self.alpha_optim.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optim.step()

        with torch.no_grad():
            for p, p_targ in zip(self.q_action.parameters(), self.q_action_target.parameters(), strict=True):
                p_targ.lerp_(p, cfg.tau)
        return {
            "q_action_loss": q_action_loss.item(),
            "q_noise_loss": q_noise_loss.item() if steps else float("nan"),
            "actor_loss": actor_loss.item(),
            "temperature": alpha_ent.item(),
            "entropy": -logp.mean().item(),
            "q_mean": q.mean().item(),
            "q_std_heads": q.std(-1).mean().item(),
        }
