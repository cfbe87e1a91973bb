"""ResFiT: off-policy residual RL on top of the frozen base (the paper's Algorithm 2, update part).

Notation: s observation features, a_base = pi_dp(s, w) the base's action chunk for w ~ N(0, I), pi_theta the
residual actor, Q = [Q_phi_1..Q_phi_K] the critic ensemble. Chunks are flattened and in the base's normalized
action space; the executed chunk is a = clip(a_base + r, -1, 1) with the residual r = pi_theta(s, a_base).

    residual:  pi_theta(s, a_base) = action_scale * tanh(f_theta(s, a_base)),  f's last layer initialised to zero
               (training starts exactly at the base); exploration adds N(0, exploration_std) per action entry.
    Q:   min_phi_k E[(Q_phi_k(s, a) - y)^2],   n-step TD over decisions (the buffer sums the rewards):
         y = R^(n) + gamma^n (1 - terminal) min(Q_targ_i, Q_targ_j)(s', a'),   (i, j) a random pair of heads,
         a' = clip(a_base' + pi_targ(s', a_base') + clip(eps, -c, c), -1, 1),  eps ~ N(0, target_noise_std)
    pi:  max_theta E[mean_k Q_phi_k(s, clip(a_base + pi_theta(s, a_base), -1, 1))]      (after the critic warm-up)

One decision executes one chunk, so gamma and n count decisions (see `lerobot_dfx.rl.nstep`). The residual acts on the
whole chunk (DF-ExpEnse's candidates are chunks); the reference acts per step.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_dfx.agents.config import AlgorithmConfig
from lerobot_dfx.agents.networks import ACTIVATIONS, EnsembleMLP, mlp
from lerobot_dfx.devices import module_device, randn, randperm
from lerobot_dfx.exploration.scoring import CandidateSpec
from lerobot_dfx.validation import (
    FieldError,
    at_least,
    in_range,
    non_negative,
    one_of,
    positive,
    recheck,
)

BASE_CHUNKS = ("fresh", "stored")


@AlgorithmConfig.register_subclass("resfit")
@dataclass
class ResFiTConfig(AlgorithmConfig):
    """ResFiT hyperparameters. Defaults are CPU-sized for the built-in task; the reference's values are noted and in
    configs/resfit/*.yaml (its actor learning rate, 1e-6..5e-6, is tuned for ~1M-step GPU runs: with our budgets of
    tens of thousands of steps the residual would not move, so the CPU default is 1e-4)."""

    # Hidden width of the residual actor and the critics.
    hidden: int = 128
    # Hidden layers of each network.
    layers: int = 3
    # Activation after each LayerNorm (reference: relu).
    activation: str = "relu"
    # Critic ensemble size K (reference: 10).
    ensemble_size: int = 10
    # Residual bound: the residual lies in [-action_scale, action_scale] per action entry, in the base's normalized
    # action space (reference: 0.1; bimanual 0.2).
    action_scale: float = 0.1
    # TD3-style exploration noise added to the executed residual (reference: 0.05).
    exploration_std: float = 0.05
    # Target-policy smoothing noise std and clip (reference: clip 0.3).
    target_noise_std: float = 0.05
    target_noise_clip: float = 0.3
    # n-step returns over decisions (reference: 3).
    n_step: int = 3
    # Discount per decision (one decision executes one chunk). Reference (per step): 0.99.
    gamma: float = 0.97
    # AdamW learning rates (reference: critic 1e-4, actor 1e-6..5e-6; see the class docstring).
    critic_lr: float = 1e-3
    actor_lr: float = 1e-4
    weight_decay: float = 1e-4
    # Gradient-norm clip of both networks (reference: 1.0).
    grad_clip: float = 1.0
    # Polyak rate of the target critic and actor, every gradient step.
    tau: float = 0.05
    # Replay batch size (online + offline rows).
    batch_size: int = 128
    # Gradient steps per decision round of the fleet: the update-to-data ratio (reference: UTD 4).
    gradient_steps: int = 1
    # Critic-only gradient steps before the actor starts learning (reference: 10k env steps of warm-up).
    critic_warmup_steps: int = 300
    # Actor update every this many critic updates (TD3's policy delay).
    actor_delay: int = 2
    # Fraction of each batch drawn from the demo dataset (reference: 0.5); 0: online only.
    offline_fraction: float = 0.5
    # Where an update's base chunks come from: 'fresh' (a_base at s and s' drawn through the base in every update,
    # w ~ N(0, I) each time) or 'stored' (one w ~ N(0, I) per replay row and state, drawn once: a_base(s) with the
    # row's decision, a_base(s') in a later collection base call, the demo rows' when they are loaded; no base call
    # in an update, as the reference, whose rows store the base's action with the observation).
    base_chunks: str = "fresh"
    # base_chunks='stored': rows whose a_base(s') a collection base call makes at most (rows without one only: an
    # N(0, I) draw never goes stale). At least the rows a decision of the fleet adds (n_envs), or rows wait longer.
    refresh_rows: int = 8

    def __post_init__(self):
        at_least(self, "hidden", 1)
        at_least(self, "layers", 0)  # 0: linear networks
        one_of(self, "activation", ACTIVATIONS)
        at_least(self, "ensemble_size", 1)
        positive(self, "action_scale", "critic_lr", "actor_lr", "grad_clip")
        non_negative(self, "exploration_std", "target_noise_std", "target_noise_clip", "weight_decay")
        at_least(self, "n_step", 1)
        in_range(self, "gamma", 0, 1, low_open=True)
        in_range(self, "tau", 0, 1, low_open=True)
        at_least(self, "batch_size", 1)
        at_least(self, "gradient_steps", 0)
        at_least(self, "critic_warmup_steps", 0)
        at_least(self, "actor_delay", 1)
        in_range(self, "offline_fraction", 0, 1, high_open=True)
        one_of(self, "base_chunks", BASE_CHUNKS)
        at_least(self, "refresh_rows", 1)

    def validate(self) -> list[str]:
        """Problems of a config changed after it was made ([] for one that parsed: __post_init__ checked it)."""
        try:
            recheck(self)
        except FieldError as err:
            return [err.message()]
        return []


# A residual entry counts as at its bound from this fraction of action_scale on (tanh(f) >= 0.95: |f| >= 1.83).
AT_BOUND = 0.95


def with_residual(a_base: Tensor, residual: Tensor) -> Tensor:
    """The executed chunk clip(a_base + r, -1, 1)."""
    return (a_base + residual).clamp(-1.0, 1.0)


def share_at_bound(residual: Tensor, action_scale: float) -> float:
    """The share of the entries of r with |r| >= AT_BOUND * action_scale."""
    return (residual.abs() >= AT_BOUND * action_scale).float().mean().item()


class ResidualActor(nn.Module):
    """pi_theta(s, a_base) = action_scale * tanh(f(s, a_base)); f's last layer starts at zero, so pi starts at 0."""

    def __init__(self, obs_dim: int, chunk_dim: int, hidden: int, layers: int, action_scale: float, activation: str):
        super().__init__()
        self.action_scale = action_scale
        self.net = mlp(obs_dim + chunk_dim, hidden, chunk_dim, layers, activation)
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, s: Tensor, a_base: Tensor) -> Tensor:
        return self.action_scale * torch.tanh(self.net(torch.cat([s, a_base], dim=-1)))


class ResFiTAgent(nn.Module):
    def __init__(self, obs_dim: int, noise_shape: tuple[int, int], chunk_dim: int, cfg: ResFiTConfig, device=None):
        super().__init__()
        self.cfg = cfg
        self.noise_shape = tuple(noise_shape)
        self.chunk_dim = chunk_dim
        self.actor = ResidualActor(obs_dim, chunk_dim, cfg.hidden, cfg.layers, cfg.action_scale, cfg.activation)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic = EnsembleMLP(cfg.ensemble_size, obs_dim + chunk_dim, cfg.hidden, cfg.layers, cfg.activation)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        # Initialized on the CPU (a GPU run starts from a CPU run's weights), moved before the optimizers are made.
        self.to(device)
        self.actor_optim = torch.optim.AdamW(self.actor.parameters(), lr=cfg.actor_lr, weight_decay=cfg.weight_decay)
        self.critic_optim = torch.optim.AdamW(self.critic.parameters(), lr=cfg.critic_lr, weight_decay=cfg.weight_decay)

    @property
    def device(self) -> torch.device:
        """Where the networks live (make_agent's device: the base's); every tensor the agent makes goes there."""
        return module_device(self)

    # ---- acting ----------------------------------------------------------------------------------------------
    def action_values(self, s: Tensor, a: Tensor) -> Tensor:
        """Q_1..K(s, a) [B, K] for observation features s [B, C] and flattened chunks a [B, n*A]."""
        return self.critic(torch.cat([s, a], dim=-1))

    def residual_chunk(self, s: Tensor, a_base: Tensor, exploration_std: float = 0.0,
                       generator: torch.Generator | None = None) -> Tensor:
        """clip(a_base + pi(s, a_base) [+ N(0, std)], -1, 1) for flattened chunks a_base [B, n*A]."""
        residual = self.actor(s, a_base)
        if exploration_std > 0:
            residual = residual + exploration_std * randn(residual.shape, generator, residual.device)
        return with_residual(a_base, residual)

    @torch.no_grad()
    def residual_at_bound(self, s: Tensor, a_base: Tensor) -> float:
        """The share of the residual's entries at the bound, |r| >= AT_BOUND * action_scale: near 1, the tanh is
        saturated and the bound, not the critic, limits how far the policy moves from the base."""
        return share_at_bound(self.actor(s, a_base), self.actor.action_scale)

    @torch.no_grad()
    def candidate_noises(self, s: Tensor, spec: CandidateSpec, generator: torch.Generator | None = None) -> Tensor:
        """M base noises per agent, all w ~ N(0, I): [n, M, H, A]."""
        return randn((s.shape[0], spec.m, *self.noise_shape), generator, s.device)

    @torch.no_grad()
    def candidate_chunks(self, s: Tensor, spec: CandidateSpec, base_chunks: Tensor,
                         generator: torch.Generator | None = None) -> Tensor:
        """The executed candidates from the base's chunks [n, M, n_act, A] of the candidate noises: the p BC-SR ones
        (first) as the base's own sample, the M - p others with the residual and exploration noise."""
        n, k = s.shape[0], spec.m - spec.p
        chunks = base_chunks.clone()
        if k:
            a_base = base_chunks[:, spec.p :].reshape(n * k, -1)
            s_rep = s.unsqueeze(1).expand(-1, k, -1).reshape(n * k, -1)
            executed = self.residual_chunk(s_rep, a_base, self.cfg.exploration_std, generator)
            chunks[:, spec.p :] = executed.reshape(n, k, *base_chunks.shape[2:])
        return chunks

    @torch.no_grad()
    def propose_candidates(self, s: Tensor, spec: CandidateSpec, base, generator: torch.Generator | None = None):
        """M candidates per agent, every a_base from w ~ N(0, I) in one base call (`candidate_chunks`). Returns
        noises [n, M, H, A] and chunks [n, M, n_act, A]."""
        noises = self.candidate_noises(s, spec, generator)
        return noises, self.candidate_chunks(s, spec, base.sample_conditioned(s, noises), generator)

    # ---- what the collector stores per row (base_chunks='stored') ----------------------------------------------
    @property
    def pairs_per_row(self) -> int:
        """(w ~ N(0, I), a_base(s) = pi_dp(s, w)) pairs the collection's base call makes per deciding row: one when
        the base chunks are stored (the collector's `distill_*` fields, drawn from a stream of their own)."""
        return 1 if self.cfg.base_chunks == "stored" else 0

    keeps_candidate_pairs = False  # a row's a_base(s) is never one of its decision's (selected) candidates

    def row_pairs(self, candidates: int) -> int:
        return self.pairs_per_row

    @property
    def refresh_rows(self) -> int:
        """Rows whose a_base(s') the collection's base call makes (0: every update draws it through the base)."""
        return self.cfg.refresh_rows if self.cfg.base_chunks == "stored" else 0

    bootstrap_goes_stale = False  # a_base(s') does not depend on the learner: made once per row, never remade

    def bootstrap_noise(self, s_next: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """w' ~ N(0, I) [R, H, A] for the rows' a_base(s') (`lerobot_dfx.agents.bootstrap`)."""
        return randn((s_next.shape[0], *self.noise_shape), generator, s_next.device)

    @torch.no_grad()
    def policy_chunk(self, s: Tensor, base, generator: torch.Generator | None = None,
                     mode: str = "deterministic") -> Tensor:
        """Exploration off: a_base (w ~ N(0, I)) plus the residual ('deterministic': no noise on the residual, the
        reference's evaluation; 'stochastic': with the actor's exploration noise). [B, n_act, A]."""
        noise = randn((s.shape[0], *self.noise_shape), generator, s.device)
        a_base = base.sample_conditioned(s, noise)
        std = self.cfg.exploration_std if mode == "stochastic" else 0.0
        return self.residual_chunk(s, a_base.flatten(1), std, generator).reshape(a_base.shape)

    # ---- learning --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def td_target(self, reward: Tensor, s_next: Tensor, a_base_next: Tensor, discount: Tensor,
                  generator: torch.Generator | None = None) -> Tensor:
        """y = R^(n) + gamma^n (1 - terminal) min over a random pair of target heads; `discount` holds
        gamma^n (1 - terminal) per row."""
        cfg = self.cfg
        eps = (cfg.target_noise_std * randn(a_base_next.shape, generator, a_base_next.device)).clamp(
            -cfg.target_noise_clip, cfg.target_noise_clip)
        a_next = (a_base_next + self.actor_target(s_next, a_base_next) + eps).clamp(-1.0, 1.0)
        q_next = self.critic_target(torch.cat([s_next, a_next], -1))
        pair = randperm(q_next.shape[-1], generator, q_next.device)[:2]
        return reward + discount * q_next[:, pair].amin(-1)

    def base_chunks(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None):
        """(a_base(s'), a_base(s)) [B, n_act*A] of a batch: the rows' stored ones (base_chunks='stored'), else both
        drawn now through the base in one batched call."""
        if self.cfg.base_chunks == "stored":
            return batch["next_chunk"], batch["distill_chunk"][:, 0]
        s, b = batch["obs"], batch["obs"].shape[0]
        with torch.no_grad():
            noise = randn((2 * b, *self.noise_shape), generator, s.device)
            base_chunks = base.sample_conditioned(torch.cat([batch["next_obs"], s]), noise).flatten(1)
        return base_chunks[:b], base_chunks[b:]

    def update(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> dict[str, float]:
        cfg = self.cfg
        s, a, reward, s_next = batch["obs"], batch["chunk"], batch["reward"], batch["next_obs"]
        discount = cfg.gamma ** batch["nsteps"].float() * (1.0 - batch["terminal"].float())
        a_base_next, a_base = self.base_chunks(batch, base, generator)
        y = self.td_target(reward, s_next, a_base_next, discount, generator)
        q = self.action_values(s, a)
        critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
        self.critic_optim.step()
        self.updates += 1

        stats = {"q_action_loss": critic_loss.item(), "q_mean": q.mean().item(), "q_std_heads": q.std(-1).mean().item()}
        if self.updates > cfg.critic_warmup_steps and int(self.updates) % cfg.actor_delay == 0:
            residual = self.actor(s, a_base)  # once: the loss's chunk and the logged share both use it
            a_pi = with_residual(a_base, residual)
            actor_loss = -self.action_values(s, a_pi).mean()
            self.actor_optim.zero_grad(set_to_none=True)
            actor_loss.backward()
            nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
            self.actor_optim.step()
            stats["actor_loss"] = actor_loss.item()
            stats["residual_abs"] = (a_pi - a_base).abs().mean().item()
            stats["residual_at_bound"] = share_at_bound(residual.detach(), self.actor.action_scale)  # before the step

        with torch.no_grad():
            for net, target in ((self.critic, self.critic_target), (self.actor, self.actor_target)):
                for p, p_targ in zip(net.parameters(), target.parameters(), strict=True):
                    p_targ.lerp_(p, cfg.tau)
        return stats
