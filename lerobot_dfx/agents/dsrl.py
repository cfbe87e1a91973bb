"""DSRL-NA (noise aliasing): SAC over the frozen base's initial noise (the paper's Algorithm 1, update part).

Notation as in the paper: s observation features, w noise, a = pi_dp(s, w) the base's action chunk,
pi_theta the noise actor, Q^A = [Q_phi_1..Q_phi_K] the action critic ensemble, Q^W = [Q_psi_1..Q_psi_K] the noise
critic ensemble, alpha_ent the SAC temperature (not DF-ExpEnse's alpha).

    Q^A:  min_phi_k E[(Q_phi_k(s, a) - y)^2],   y = r + gamma (1 - terminal) [min_k Q^A_targ(s', a') - alpha_ent log pi(w'|s')],
          w' ~ pi_theta(s'), a' = pi_dp(s', w')
    Q^W:  min_psi_k E_{w ~ N(0, I)}[(Q_psi_k(s, w) - Q_phi_k(s, pi_dp(s, w)))^2]      (head k from head k)
    pi:   min_theta E[alpha_ent log pi(w|s) - min_k Q^W_k(s, w)],  w ~ pi_theta(s)
    alpha_ent: min E[-log alpha_ent (log pi(w|s) + target_entropy)]

gamma is per decision: a replay row spanning n decisions (its `nsteps`, `lerobot_dfx.rl.nstep`) bootstraps with
gamma^n. The trainer builds DSRL-NA's rows one decision each (DSRLConfig has no n_step), so gamma^1 there.

The actor is a tanh-squashed Gaussian scaled by the action magnitude b: w = b * tanh(u), u ~ N(mu(s), sigma(s)).
**b and the entropy**: log pi is the density of w / b = tanh(u), i.e. without the D ln b of the scaling. The public
reference applies no b on this path (b = 1), so its target entropy 0 and its soft TD term are those of tanh(u);
leaving D ln b out keeps both meaning exactly that for any b (with it, b = 1.5 and D = 16 would shift the target
by 16 ln 1.5 = 6.5 nats and add alpha_ent * 6.5 to every TD target). The logged entropy is that of w / b.

**Schedule** (`update_path`): "round" (default) is the reference's training call, `train_round`: `gradient_steps`
x (Q^A TD step, actor and temperature step, Polyak), each on a fresh replay batch, then `noise_critic_steps`
distillation steps of Q^W once, each on a fresh replay batch. "per_step" is the earlier update (distillation inside
every gradient step, all on that step's batch, pairs through the base), kept as the benchmarks' baseline.

**Where the base is called** (`distill_source`, `td_bootstrap`). The default calls no base in an update: the
TD target's a' = pi_dp(s', w') is kept per replay row (`td_bootstrap="refreshed"`, `lerobot_dfx.agents.bootstrap`:
w' drawn by the actor when the row's a' was made, `refresh_rows` rows remade in each collection base call; a'
lags the actor), and Q^W is distilled on pairs_per_row pairs (w ~ N(0, I), pi_dp(s, w)) per row made in the
collection's base call of its decision (`distill_source="stored"`: few fixed w per state), drawn from a stream of
their own. **One learner for every method**: neither depends on how the exploration chose, so the same replay
rows give every exploration method the same update (tests/test_fair_learner.py). Both are approximations of the
paper's sampling: `distill_source="base"` (fresh w ~ N(0, I) through the base at every distillation step) and
`td_bootstrap="action_critic"` (a' through the base for the rows that bootstrap, a round's first a' and its fresh
pairs in one base call: `_prefetch`, the same samples). `distill_source="collected"` distills on each decision's
own candidates (the earlier default): the learner then depends on the exploration method (vanilla distills on its
executed noise alone), which is no ground for comparing methods. `td_bootstrap="noise_critic"` replaces
min_k Q^A_targ(s', pi_dp(s', w')) by min_k Q^W_k(s', w') (no base call in a gradient step): an approximation
beyond the paper's math (Q^W is only a distillation of Q^A, and has no Polyak target): on the same seed it
collapsed where the exact target learned (built-in task: 0.52 vs 0.96 at 12k env steps; Lift: 0.30 -> 0.00 over
40k; docs/results/learner_builtin/, docs/results/lift_learner/).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_dfx.agents.config import AlgorithmConfig
from lerobot_dfx.agents.distillation import distillation_pairs, has_pairs, pick_pairs
from lerobot_dfx.agents.networks import ACTIVATIONS, EnsembleMLP, mlp
from lerobot_dfx.devices import module_device, randn, randperm
from lerobot_dfx.exploration.scoring import CandidateSpec, propose_noises
from lerobot_dfx.rl.buffer import UPDATES_FIELD
from lerobot_dfx.validation import FieldError, at_least, finite, in_range, one_of, positive

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
UPDATE_PATHS = ("round", "per_step")
DISTILL_SOURCES = ("stored", "base", "collected")
TD_BOOTSTRAPS = ("action_critic", "noise_critic", "refreshed")


@AlgorithmConfig.register_subclass("dsrl")
@dataclass
class DSRLConfig(AlgorithmConfig):
    """DSRL-NA hyperparameters. The defaults are CPU-sized (2 cores) for the built-in task; the paper's GPU-sized
    values (width 2048, 20-30 gradient steps, 10 distillation steps, tau 0.005, ...) are in configs/dsrl/*.yaml.

    Defaults that deviate from the paper on purpose, each measured on the built-in task (docs/learner.md, "Where the CPU
    defaults deviate"). With 1 gradient step per decision round instead of 20, the target critic must move faster
    (tau 0.05, not 0.005) for values to propagate back over the ~12 decisions to the sparse reward. The TD
    target leaves out the entropy bonus (`backup_entropy`), the temperature starts at 0.01 (reference: 1.0), the
    TD min takes a random pair of target heads, and 1 distillation step follows each gradient step: together (the
    Lift CPU recipe, docs/results/lift_learner/) the main job's stochastic evaluation stayed in 0.86-0.99 from 8k
    env steps on 3 seeds (AUC IQM 0.83 [0.82, 0.84], final IQM 0.95 [0.92, 0.99]) where the paper's soft target
    with temperature 0.001, all 10 heads and 2 distillation steps swung in 0.60-0.99 (AUC IQM 0.76 [0.73, 0.77],
    final 0.87 [0.74, 0.98]; docs/results/builtin_defaults/). From 1.0 the temperature cannot fall far over the
    CPU budget (~1,500 updates; Adam moves log alpha_ent by about lr per update). The paper configs
    (configs/dsrl/*.yaml, 20-30 gradient steps per round) keep the paper's values.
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
    # SAC target entropy of w / b (paper: 0).
    target_entropy: float = 0.0
    # Initial SAC temperature, learned from there (reference: 1.0; see the class docstring for 0.01 on CPU).
    init_temperature: float = 0.01
    # Q^W distillation steps per training call, each on a fresh replay batch (paper: 10 per call of 20-30 steps).
    noise_critic_steps: int = 1
    # Gradient steps per decision round of the fleet (paper: 20; Lift 30).
    gradient_steps: int = 1
    # Heads in the TD target's min: 0 = all K (DSRL-NA's), n = n heads drawn at random per update (REDQ-style, less
    # pessimistic with a large K; ResFiT's reference uses a random pair); n >= K: all K.
    target_heads: int = 2
    # 'round': the reference's schedule (train_round: distillation once per call); 'per_step': distillation in
    # every gradient step on its batch (the earlier update, kept as the benchmarks' baseline).
    update_path: str = "round"
    # Distillation pairs: 'stored' (default: pairs_per_row pairs (w ~ N(0, I), pi_dp(s, w)) made in the
    # collection's base call of each row's decision, from a stream of their own: no base call in the distillation,
    # and the same pairs whatever the exploration method), 'base' (fresh w ~ N(0, I) through the base at every
    # distillation step: the paper's sampling, ~1.6x the main job's time) or 'collected' (each row's decision's M
    # candidates (w, pi_dp(s, w)) plus pairs_per_row N(0, I) pairs: the pairs are the exploration's own, so the
    # learner differs between methods, vanilla distilling on its executed noise alone: not for comparisons).
    # Both 'stored' and 'base' give every method one learner (tests/test_fair_learner.py). Rows without pairs
    # (e.g. offline demos) fall back to fresh ones. docs/results/builtin_compare/README.md has the measurements.
    distill_source: str = "stored"
    # N(0, I) pairs made per replay row in the collector's base call of the decision ('stored': at least 1;
    # 'collected': on top of the candidates); each distillation step uses one of a row's pairs, drawn at random.
    pairs_per_row: int = 4
    # TD bootstrap: 'refreshed' (default: min Q^A_targ(s', a') with a' = pi_dp(s', w') kept per replay row, w' drawn
    # by the actor when it was made, `refresh_rows` rows remade in each collection base call; no base call in a
    # gradient step; a' lags the actor: on the main job it learned like the exact target,
    # docs/results/builtin_refreshed/), 'action_critic' (min Q^A_targ(s', pi_dp(s', w')), w' ~ pi_theta(s') now
    # through the base: the paper's) or 'noise_critic' (min Q^W(s', w'): an approximation that collapsed on the
    # built-in task and Lift, seed 0).
    td_bootstrap: str = "refreshed"
    # Replay rows whose a' is remade per collection base call under td_bootstrap='refreshed' (rows without one first,
    # then the oldest). 22 with the fleet in step (one call per fleet decision, 4 rows each on the main job) remakes
    # as many a' per row as 8 did out of step (1.45 rows per call): the main job's final IQM 0.98 against 0.92 with
    # 8, docs/results/builtin_in_step/.
    refresh_rows: int = 22
    # The most learner updates a kept a' may lag the actor under td_bootstrap='refreshed' (0: no cap). A batch's rows
    # whose a' is older draw it through the base with the actor of now in their gradient step (exact for them), so
    # the lag is bounded whatever the buffer holds; `td_exact_frac` logs the share of rows that did.
    refresh_max_age: int = 0
    # The entropy bonus in the TD target (SAC's soft value, the paper's): y = r + gamma [min Q - alpha_ent log pi].
    # False (the default): y = r + gamma min Q, the entropy stays in the actor's loss only (jaxrl's
    # `backup_entropy`). With a positive entropy every non-terminal decision earns alpha_ent H, so where success
    # ends the episode (the built-in task, terminate_on_success in the CPU task configs) the soft value of not
    # succeeding grows past the sparse reward of 1 (see docs/learner.md).
    backup_entropy: bool = False
    # The noise actor's initialization: 'prior' (state-independent, samples with N(0, I)'s variance: the untrained
    # actor acts like the base fed plain noise) or 'default' (PyTorch's, as the reference). See NoiseActor.
    actor_init: str = "prior"

    def __post_init__(self):
        positive(self, "lr", "action_magnitude", "init_temperature")
        for name in ("hidden", "layers", "ensemble_size", "batch_size", "refresh_rows"):
            at_least(self, name, 1)
        for name in ("gradient_steps", "noise_critic_steps", "target_heads", "refresh_max_age"):
            at_least(self, name, 0)
        in_range(self, "gamma", 0, 1, low_open=True)
        in_range(self, "tau", 0, 1, low_open=True)
        finite(self, "target_entropy")
        one_of(self, "activation", tuple(ACTIVATIONS))
        one_of(self, "update_path", UPDATE_PATHS)
        one_of(self, "distill_source", DISTILL_SOURCES)
        one_of(self, "td_bootstrap", TD_BOOTSTRAPS)
        if self.refresh_max_age and self.td_bootstrap != "refreshed":
            raise FieldError("refresh_max_age", self.refresh_max_age, "0 unless td_bootstrap='refreshed' (it caps the "
                             f"age of the kept a'; td_bootstrap is {self.td_bootstrap!r})")
        at_least(self, "pairs_per_row", 1 if self.distill_source == "stored" else 0)  # stored: the only pairs
        one_of(self, "actor_init", ("prior", "default"))
        one_of(self, "backup_entropy", (True, False))


def prior_log_std(b: float) -> float:
    """log sigma such that b tanh(u), u ~ N(0, sigma^2), has the variance of the base's N(0, 1) noise per dimension
    (the largest allowed sigma when b is too small to reach it). E[tanh(u)^2] by Gauss-Hermite quadrature."""
    nodes, weights = np.polynomial.hermite_e.hermegauss(64)  # E[f(z)], z ~ N(0, 1) = sum w f(x) / sqrt(2 pi)
    weights = weights / weights.sum()

    def variance(log_std: float) -> float:
        return float(b * b * (weights * np.tanh(math.exp(log_std) * nodes) ** 2).sum())

    lo, hi = LOG_STD_MIN, LOG_STD_MAX
    if variance(hi) <= 1.0:
        return hi
    for _ in range(60):  # bisection: the variance grows with sigma
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if variance(mid) < 1.0 else (lo, mid)
    return 0.5 * (lo + hi)


class NoiseActor(nn.Module):
    """pi_theta(w | s): tanh-squashed Gaussian over the flattened noise, scaled by b.

    init 'prior': the last layer starts at zero weights, mu = 0 and log sigma = prior_log_std(b), so the untrained
    actor is state-independent and its samples have the variance of N(0, I): it steers the base like the plain
    noise the base was trained on (the stochastic evaluation at step 0 is the base's own). 'default': PyTorch's
    initialization (the reference's), whose mu(s) offsets the noise state by state from the start.
    """

    def __init__(self, obs_dim: int, noise_dim: int, hidden: int, layers: int, b: float, activation: str = "tanh",
                 init: str = "prior"):
        super().__init__()
        if b <= 0:
            raise ValueError(f"action magnitude b must be > 0, got {b}")
        self.b = b
        self.noise_dim = noise_dim
        self.net = mlp(obs_dim, hidden, 2 * noise_dim, layers, activation)
        if init == "prior":
            last = self.net[-1]
            with torch.no_grad():
                last.weight.zero_()
                last.bias[:noise_dim] = 0.0
                last.bias[noise_dim:] = prior_log_std(b)

    def _dist(self, s: Tensor) -> tuple[Tensor, Tensor]:
        mu, log_std = self.net(s).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, s: Tensor, num_samples: int | None = None, generator: torch.Generator | None = None):
        """Reparameterized w [B, D] (or [B, num_samples, D]) and log pi(w|s), the density of w / b."""
        mu, log_std = self._dist(s)
        if num_samples is not None:
            mu, log_std = mu.unsqueeze(1).expand(-1, num_samples, -1), log_std.unsqueeze(1).expand(-1, num_samples, -1)
        eps = randn(mu.shape, generator, mu.device, mu.dtype)
        u = mu + log_std.exp() * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log pi of w / b = tanh(u) (no D ln b, see the module docstring): log |d tanh/du| = log(1 - tanh(u)^2),
        # written stably as 2 (log 2 - u - softplus(-2u)).
        log_prob = log_prob - (2 * (math.log(2.0) - u - F.softplus(-2 * u))).sum(-1)
        return self.b * torch.tanh(u), log_prob

    def deterministic(self, s: Tensor) -> Tensor:
        return self.b * torch.tanh(self._dist(s)[0])


class DSRLNAAgent(nn.Module):
    def __init__(self, obs_dim: int, noise_shape: tuple[int, int], chunk_dim: int, cfg: DSRLConfig, device=None):
        super().__init__()
        self.cfg = cfg
        self.noise_shape, self.chunk_dim = tuple(noise_shape), chunk_dim
        noise_dim = noise_shape[0] * noise_shape[1]
        self.actor = NoiseActor(obs_dim, noise_dim, cfg.hidden, cfg.layers, cfg.action_magnitude, cfg.activation,
                                cfg.actor_init)
        self.q_action = EnsembleMLP(cfg.ensemble_size, obs_dim + chunk_dim, cfg.hidden, cfg.layers, cfg.activation)
        self.q_action_target = copy.deepcopy(self.q_action).requires_grad_(False)
        self.q_noise = EnsembleMLP(cfg.ensemble_size, obs_dim + noise_dim, cfg.hidden, cfg.layers, cfg.activation)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_temperature)))
        # Initialized on the CPU (a GPU run starts from a CPU run's weights), moved before the optimizers are made.
        self.to(device)
        # fused: one kernel per step instead of ~10 per parameter tensor (same math; ~25% of a critic step on CPU)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr, fused=True)
        self.q_action_optim = torch.optim.Adam(self.q_action.parameters(), lr=cfg.lr, fused=True)
        self.q_noise_optim = torch.optim.Adam(self.q_noise.parameters(), lr=cfg.lr, fused=True)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=cfg.lr, fused=True)

    @property
    def device(self) -> torch.device:
        """Where the networks live (make_agent's device: the base's); every tensor the agent makes goes there."""
        return module_device(self)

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

    @property
    def _reads_replay_extras(self) -> bool:
        """Whether updates read the rows' stored pairs and kept a' ('per_step' draws everything through the base,
        so the collector need not make them)."""
        return self.cfg.update_path == "round"

    @property
    def pairs_per_row(self) -> int:
        """Pairs w ~ N(0, I) the collection's base call makes per deciding row (0: none)."""
        stores = self.cfg.distill_source in ("stored", "collected") and self._reads_replay_extras
        return self.cfg.pairs_per_row if stores else 0

    @property
    def keeps_candidate_pairs(self) -> bool:
        """Whether a row's distillation pairs include its decision's candidates (distill_source='collected')."""
        return self.cfg.distill_source == "collected" and self._reads_replay_extras

    def row_pairs(self, candidates: int) -> int:
        """Distillation pairs a replay row carries with `candidates` per decision (0: the distillation draws fresh
        ones through the base)."""
        return self.pairs_per_row + (candidates if self.keeps_candidate_pairs else 0)

    @property
    def refresh_rows(self) -> int:
        """Rows whose TD bootstrap chunk the collector remakes per base call (0: the TD target calls the base)."""
        return self.cfg.refresh_rows if self.cfg.td_bootstrap == "refreshed" and self._reads_replay_extras else 0

    @torch.no_grad()
    def candidate_noises(self, s: Tensor, spec: CandidateSpec, generator: torch.Generator | None = None) -> Tensor:
        """M candidate noises per agent [n, M, H, A]: p BC-SR noises N(0, I) then M - p actor samples."""
        return propose_noises(self.sample_noise(s, spec.m - spec.p, generator=generator), spec, generator=generator)

    def candidate_chunks(self, s: Tensor, spec: CandidateSpec, base_chunks: Tensor,
                         generator: torch.Generator | None = None) -> Tensor:
        """The executed candidates: the base's chunks of the candidate noises themselves (DSRL steers the noise)."""
        return base_chunks

    bootstrap_goes_stale = True  # a kept a' was drawn with an older actor: the refresher remakes the oldest

    def bootstrap_noise(self, s_next: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """w' ~ pi_theta(s') [R, H, A] for the rows' kept a' (td_bootstrap='refreshed')."""
        return self.sample_noise(s_next, 1, generator=generator)[:, 0]

    @torch.no_grad()
    def propose_candidates(self, s: Tensor, spec: CandidateSpec, base, generator: torch.Generator | None = None):
        """The candidate noises, all through the base in one batched call. Returns noises [n, M, H, A] and chunks
        [n, M, n_act, A]."""
        noises = self.candidate_noises(s, spec, generator)
        return noises, base.sample_conditioned(s, noises)

    @torch.no_grad()
    def policy_chunk(self, s: Tensor, base, generator: torch.Generator | None = None,
                     mode: str = "stochastic") -> Tensor:
        """Exploration off: the base steered by the actor's noise, a sample w ~ pi_theta(s) ('stochastic', what the
        reference evaluates) or its mode w = b tanh(mu(s)) ('deterministic'). [B, n_act, A]."""
        if mode == "deterministic":
            return base.sample_conditioned(s, self.deterministic_noise(s))
        return base.sample_conditioned(s, self.sample_noise(s, 1, generator=generator)[:, 0])


    # ---- learning --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def distillation_pairs(self, s: Tensor, base, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Pairs for replay rows, from their observation features s [n, C]: {"distill_noise": w ~ N(0, I)
        [n, P, H*A], "distill_chunk": pi_dp(s, w) [n, P, n_act*A]} (see lerobot_dfx.agents.distillation)."""
        return distillation_pairs(base, s, self.noise_shape, generator, pairs=max(1, self.pairs_per_row))

    def _target_heads(self, generator: torch.Generator | None) -> Tensor | None:
        """The heads of the TD target's min: None (all K), or target_heads of them drawn at random."""
        k = self.cfg.ensemble_size
        if 0 < self.cfg.target_heads < k:
            return randperm(k, generator, self.device)[: self.cfg.target_heads]
        return None

    @torch.no_grad()
    def td_target(self, r: Tensor, s_next: Tensor, a_next: Tensor, logp_next: Tensor, not_terminal: Tensor,
                  generator: torch.Generator | None = None, nsteps: Tensor | None = None) -> Tensor:
        """y = r + gamma^nsteps (1 - terminal) [min_k Q^A_targ(s', a') - alpha_ent log pi(w'|s')] (the last term
        only with backup_entropy; nsteps None: one decision per row)."""
        return self._bellman(r, self.q_action_target, torch.cat([s_next, a_next], -1), logp_next, not_terminal,
                             generator, nsteps)

    @torch.no_grad()
    def td_target_noise_critic(self, r: Tensor, s_next: Tensor, w_next: Tensor, logp_next: Tensor,
                               not_terminal: Tensor, generator: torch.Generator | None = None,
                               nsteps: Tensor | None = None) -> Tensor:
        """td_bootstrap='noise_critic' (approximation): y = r + gamma^nsteps (1 - terminal) [min_k Q^W_k(s', w') -
        alpha_ent log pi(w'|s')], no base call."""
        return self._bellman(r, self.q_noise, torch.cat([s_next, w_next], -1), logp_next, not_terminal, generator,
                             nsteps)

    def _bellman(self, r: Tensor, critic: EnsembleMLP, x_next: Tensor, logp_next: Tensor, not_terminal: Tensor,
                 generator: torch.Generator | None, nsteps: Tensor | None = None) -> Tensor:
        """r + gamma^nsteps (1 - terminal) V(s'), V(s') = min over the target heads of critic(x_next) - alpha_ent
        log pi(w'|s') (the entropy term only with backup_entropy). Only the drawn heads are computed. A row spanning
        n decisions (an n-step row, `lerobot_dfx.rl.nstep`: r is R^(n), s' is n decisions on) bootstraps with
        gamma^n, as ResFiT's target; nsteps None: one decision per row."""
        v_next = critic(x_next, self._target_heads(generator)).amin(-1)
        if self.cfg.backup_entropy:
            v_next = v_next - self.log_alpha.exp() * logp_next
        gamma = self.cfg.gamma if nsteps is None else self.cfg.gamma ** nsteps.to(v_next.dtype)
        return r + gamma * not_terminal * v_next

    @torch.no_grad()
    def bootstrap_chunks(self, s_next: Tensor, w_next: Tensor, not_terminal: Tensor, base) -> Tensor:
        """a' = pi_dp(s', w') [B, n_act*A], through the base only for the rows that bootstrap (terminal rows: 0,
        the TD target multiplies their bootstrap by 0)."""
        a_next = torch.zeros(s_next.shape[0], self.chunk_dim, device=s_next.device)
        rows = not_terminal.nonzero().squeeze(-1)
        if len(rows):
            a_next[rows] = base.sample_conditioned(s_next[rows], w_next[rows].reshape(-1, *self.noise_shape)).flatten(1)
        return a_next

    @torch.no_grad()
    def batch_td_target(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> Tensor:
        """y of a replay batch by td_bootstrap: a' = pi_dp(s', w') with w' ~ pi_theta(s') through the base (the
        paper's), Q^W(s', w') ('noise_critic'), or the rows' kept a' ('refreshed'; a batch without them goes
        through the base, exact). The actor's pass on s' is skipped where nothing needs w' or log pi(w'|s')."""
        r, s_next, nsteps = batch["reward"], batch["next_obs"], batch.get("nsteps")  # nsteps: decisions per row
        not_terminal = 1.0 - batch["terminal"].float()  # time-limit truncations bootstrap
        if "a_next" in batch:  # drawn by train_round's prefetch (the actor's w' of now, through the base)
            return self.td_target(r, s_next, batch["a_next"], batch["logp_next"], not_terminal, generator, nsteps)
        a_next = self._kept_chunk(batch)
        if a_next is not None and "next_chunk_stale" in batch:
            a_next = self._renew_stale(batch, a_next, base, generator)
        if a_next is not None and not self.cfg.backup_entropy:
            return self.td_target(r, s_next, a_next, torch.zeros_like(r), not_terminal, generator, nsteps)
        w_next, logp_next = self.actor(s_next, generator=generator)
        if self.cfg.td_bootstrap == "noise_critic":
            return self.td_target_noise_critic(r, s_next, w_next, logp_next, not_terminal, generator, nsteps)
        if a_next is None:
            a_next = self.bootstrap_chunks(s_next, w_next, not_terminal, base)
        return self.td_target(r, s_next, a_next, logp_next, not_terminal, generator, nsteps)

    @torch.no_grad()
    def _renew_stale(self, batch: dict[str, Tensor], a_next: Tensor, base, generator: torch.Generator | None) -> Tensor:
        """The kept a' [B, n_act*A] with the stale rows' (refresh_max_age) drawn now: w' ~ pi_theta(s'), through the
        base."""
        stale = batch["next_chunk_stale"].nonzero().squeeze(-1)
        if len(stale) == 0:
            return a_next
        s_next = batch["next_obs"][stale]
        w_next, _ = self.actor(s_next, generator=generator)
        a_next = a_next.clone()
        a_next[stale] = base.sample_conditioned(s_next, w_next.reshape(-1, *self.noise_shape)).flatten(1)
        return a_next

    def mark_stale(self, batch: dict[str, Tensor], updates_done: int) -> dict[str, Tensor]:
        """The batch with `next_chunk_stale` [B]: rows that bootstrap whose kept a' was made more than
        refresh_max_age updates ago (the batch unchanged without a cap or without the rows' update counts)."""
        if not self.cfg.refresh_max_age or UPDATES_FIELD not in batch:
            return batch
        age = updates_done - batch[UPDATES_FIELD]
        return {**batch, "next_chunk_stale": (age > self.cfg.refresh_max_age) & ~batch["terminal"].bool()}

    def critic_step(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None):
        """One TD step of Q^A on executed chunks (time-limit truncations bootstrap). Returns (q, loss)."""
        s, a = batch["obs"], batch["chunk"]
        y = self.batch_td_target(batch, base, generator)
        q = self.action_values(s, a)
        loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
        self.q_action_optim.zero_grad(set_to_none=True)
        loss.backward()
        self.q_action_optim.step()
        return q.detach(), loss.detach()

    def actor_step(self, s: Tensor, generator: torch.Generator | None = None):
        """The actor maximizes min_k Q^W_k(s, w) with the entropy bonus; then the temperature step. Returns
        (actor loss, log pi, alpha_ent used)."""
        alpha_ent = self.log_alpha.exp().detach()
        w, logp = self.actor(s, generator=generator)
        self.q_noise.requires_grad_(False)  # the actor needs dQ^W/dw only, not Q^W's weight gradients
        q_w = self.q_noise(torch.cat([s, w], -1)).amin(-1)
        self.q_noise.requires_grad_(True)
        actor_loss = (alpha_ent * logp - q_w).mean()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + self.cfg.target_entropy)).mean()
        self.alpha_optim.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optim.step()
        return actor_loss.detach(), logp.detach(), alpha_ent

    @torch.no_grad()
    def polyak(self) -> None:
        for p, p_targ in zip(self.q_action.parameters(), self.q_action_target.parameters(), strict=True):
            p_targ.lerp_(p, self.cfg.tau)

    def _uses_stored_pairs(self, batch: dict[str, Tensor]) -> bool:
        return self.cfg.distill_source != "base" and has_pairs(batch)

    @torch.no_grad()
    def _distillation_inputs(self, batches: list[dict[str, Tensor]], base, generator,
                             fresh_pairs: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """(s, w, pi_dp(s, w)) of every batch, concatenated: stored pairs where the rows carry them (and
        distill_source is 'stored'), else w ~ N(0, I) through the base, all such batches in one base call (or
        `fresh_pairs`, (w, pi_dp(s, w)) of those batches' rows drawn by train_round's prefetch)."""
        stored = [self._uses_stored_pairs(b) for b in batches]
        fresh = [b["obs"] for b, st in zip(batches, stored, strict=True) if not st]
        made = iter(())
        if fresh:
            if fresh_pairs is None:
                made_pairs = distillation_pairs(base, torch.cat(fresh), self.noise_shape, generator)
                fresh_pairs = made_pairs["distill_noise"][:, 0], made_pairs["distill_chunk"][:, 0]
            sizes = [len(f) for f in fresh]
            made = iter(zip(fresh_pairs[0].split(sizes), fresh_pairs[1].split(sizes), strict=True))
        ws, chunks = [], []
        for b, st in zip(batches, stored, strict=True):
            w, a = pick_pairs(b, generator) if st else next(made)
            ws.append(w.flatten(1))
            chunks.append(a.flatten(1))
        return torch.cat([b["obs"] for b in batches]), torch.cat(ws), torch.cat(chunks)

    def distill(self, batches: list[dict[str, Tensor]], base, generator: torch.Generator | None = None,
                fresh_pairs: tuple[Tensor, Tensor] | None = None) -> float:
        """One Q^W step per batch: head k regresses on Q^A_k(s, pi_dp(s, w)), w ~ N(0, I). Q^A does not change
        while Q^W learns, so all steps' targets come from one Q^A pass. Returns the last step's loss."""
        if not batches:
            return float("nan")
        s, w, a = self._distillation_inputs(batches, base, generator, fresh_pairs)
        with torch.no_grad():
            targets = self.action_values(s, a)
        loss = torch.tensor(float("nan"), device=s.device)
        for rows in torch.arange(len(s), device=s.device).split([len(b["obs"]) for b in batches]):
            loss = (self.q_noise(torch.cat([s[rows], w[rows]], -1)) - targets[rows]).pow(2).mean(0).sum()
            self.q_noise_optim.zero_grad(set_to_none=True)
            loss.backward()
            self.q_noise_optim.step()
        return loss.item()

    def gradient_step(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> dict:
        """Q^A TD step, actor and temperature step, Polyak: one gradient step of a training call (no distillation)."""
        q, q_action_loss = self.critic_step(batch, base, generator)
        actor_loss, logp, alpha_ent = self.actor_step(batch["obs"], generator)
        self.polyak()
        return {"q_action_loss": q_action_loss.item(), "actor_loss": actor_loss.item(),
                "temperature": alpha_ent.item(), "entropy": -logp.mean().item(), "q_mean": q.mean().item(),
                "q_std_heads": q.std(-1).mean().item()}

    def train_round(self, sample_fn: Callable[[], dict[str, Tensor]], base, generator: torch.Generator | None = None,
                    gradient_steps: int | None = None, updates_done: int = 0) -> dict[str, float]:
        """The reference's training call: `gradient_steps` (default cfg.gradient_steps) gradient steps, each on a
        fresh batch sample_fn(), then cfg.noise_critic_steps distillation steps once, each on a fresh batch.
        Under update_path='per_step', `gradient_steps` x update(sample_fn()) instead. `updates_done`: the learner's
        updates before this call (the age of a kept a', refresh_max_age). Returns the last step's stats."""
        steps = self.cfg.gradient_steps if gradient_steps is None else gradient_steps
        if self.cfg.update_path == "per_step":
            stats = {}
            for _ in range(steps):
                stats = self._update_per_step(sample_fn(), base, generator)
            return stats
        batches = [self.mark_stale(sample_fn(), updates_done + i) for i in range(steps)]
        distill_batches = [sample_fn() for _ in range(self.cfg.noise_critic_steps)]
        first, fresh_pairs = self._prefetch(batches[0] if batches else None, distill_batches, base, generator)
        stats = {}
        for batch in [first, *batches[1:]] if batches else []:
            stats = self.gradient_step(batch, base, generator)
        if batches and "next_chunk_stale" in batches[0]:
            stats["td_exact_frac"] = torch.cat([b["next_chunk_stale"] for b in batches]).float().mean().item()
        return {**stats, "q_noise_loss": self.distill(distill_batches, base, generator, fresh_pairs)}

    def _kept_chunk(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The rows' kept a' under td_bootstrap='refreshed' (None: the TD target draws a' through the base)."""
        return batch.get("next_chunk") if self.cfg.td_bootstrap == "refreshed" else None

    def _bootstraps_through_base(self, batch: dict[str, Tensor]) -> bool:
        """Whether this batch's TD target needs a' = pi_dp(s', w') from the base now."""
        return self.cfg.td_bootstrap != "noise_critic" and self._kept_chunk(batch) is None

    @torch.no_grad()
    def _prefetch(self, batch: dict[str, Tensor] | None, distill_batches: list[dict[str, Tensor]], base,
                  generator: torch.Generator | None):
        """The round's base samples that can be drawn up front, in one base call: the first gradient step's a'
        (w' ~ pi_theta(s') of the actor as it is now, the step's own) and the distillation's fresh pairs
        (w ~ N(0, I), pi_dp(s, w): the base is frozen, so when they are drawn does not matter). The same samples as
        drawing each where it is used, one call instead of two (the base's per-call overhead); later gradient
        steps need the actor after the step before. Returns (the first batch, with a_next and logp_next when
        drawn here, a copy; the fresh pairs (w [n, H*A], chunks [n, n_act*A]) or None)."""
        wants_a = batch is not None and self._bootstraps_through_base(batch)
        fresh = [b["obs"] for b in distill_batches if not self._uses_stored_pairs(b)]
        if not wants_a and not fresh:
            return batch, None
        conds, noises = [], []
        if wants_a:
            w_next, logp_next = self.actor(batch["next_obs"], generator=generator)
            rows = (~batch["terminal"].bool()).nonzero().squeeze(-1)  # terminal rows do not bootstrap
            conds.append(batch["next_obs"][rows])
            noises.append(w_next[rows].reshape(-1, *self.noise_shape))
        if fresh:
            conds.append(torch.cat(fresh))
            noises.append(randn((len(conds[-1]), *self.noise_shape), generator, self.device))
        chunks = base.sample_conditioned(torch.cat(conds), torch.cat(noises)).flatten(1)
        if wants_a:
            a_next = torch.zeros(len(batch["next_obs"]), self.chunk_dim, device=chunks.device)
            a_next[rows] = chunks[: len(rows)]
            batch = {**batch, "a_next": a_next, "logp_next": logp_next}
            chunks = chunks[len(rows):]
        return batch, (noises[-1].flatten(1), chunks) if fresh else None

    def update(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> dict[str, float]:
        """One gradient step on `batch`, then (update_path='round') the distillation steps on that same batch: a
        training call of one step for callers that hold one batch. train_round follows the reference closer
        (fresh batches for the distillation)."""
        if self.cfg.update_path == "per_step":
            return self._update_per_step(batch, base, generator)
        return self.train_round(lambda: batch, base, generator, gradient_steps=1)

    def _update_per_step(self, batch: dict[str, Tensor], base, generator: torch.Generator | None = None) -> dict:
        """The earlier update (update_path='per_step'): Q^A TD step, noise_critic_steps Q^W steps on this batch with
        fresh w0 through the base, actor, temperature, Polyak; a' and all w0 chunks in one batched base call."""
        cfg = self.cfg
        s, a, r, s_next = batch["obs"], batch["chunk"], batch["reward"], batch["next_obs"]
        not_terminal = 1.0 - batch["terminal"].float()  # time-limit truncations bootstrap
        alpha_ent = self.log_alpha.exp().detach()
        steps, n = cfg.noise_critic_steps, s.shape[0]
        with torch.no_grad():
            w_next, logp_next = self.actor(s_next, generator=generator)
            w0 = randn((steps, n, *self.noise_shape), generator, s.device)
            conds = torch.cat([s_next, s.repeat(steps, 1)])
            noises = torch.cat([w_next.reshape(-1, *self.noise_shape), w0.reshape(-1, *self.noise_shape)])
            chunks = base.sample_conditioned(conds, noises).flatten(1)
            a_next, a0 = chunks[:n], chunks[n:].reshape(steps, n, chunks.shape[-1])

        y = self.td_target(r, s_next, a_next, logp_next, not_terminal, generator, batch.get("nsteps"))
        q = self.action_values(s, a)
        q_action_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
        self.q_action_optim.zero_grad(set_to_none=True)
        q_action_loss.backward()
        self.q_action_optim.step()

        for j in range(steps):
            with torch.no_grad():
                target = self.action_values(s, a0[j])
            q_noise_loss = (self.q_noise(torch.cat([s, w0[j].flatten(1)], -1)) - target).pow(2).mean(0).sum()
            self.q_noise_optim.zero_grad(set_to_none=True)
            q_noise_loss.backward()
            self.q_noise_optim.step()

        w, logp = self.actor(s, generator=generator)
        actor_loss = (alpha_ent * logp - self.q_noise(torch.cat([s, w], -1)).amin(-1)).mean()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + cfg.target_entropy)).mean()
        self.alpha_optim.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optim.step()
        self.polyak()
        return {"q_action_loss": q_action_loss.item(), "q_noise_loss": q_noise_loss.item() if steps else float("nan"),
                "actor_loss": actor_loss.item(), "temperature": alpha_ent.item(), "entropy": -logp.mean().item(),
                "q_mean": q.mean().item(), "q_std_heads": q.std(-1).mean().item()}
