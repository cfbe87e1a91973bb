"""DF-ExpEnse action selection (the paper's Section 3), as pure functions.

For agent n of a fleet of N and its candidate m of C, with a K-head critic ensemble Q_1..Q_K:

    v[n, m] = min_k Q_k(s_n, a_{n,m})          (or the mean over k: value="mean")
    d[n, m] = std_k Q_k(s_n, a_{n,m})
    v_bar = (v - avg(v)) / std(v),  d_bar = (d - avg(d)) / std(d)    over all N x C ("fleet"),
                                                                    over each agent's C ("agent"), or not ("none")
    e = v_bar + alpha * d_bar
    a*_n = a_{n, argmax_m e[n, m]}                                    (or sampled from softmax(e / T): "sample")

alpha = 0 is the Max-Q baseline. Candidates: p of the C = M per agent are BC-SR samples (the frozen base fed plain
N(0, I) noise, bypassing the actor) and M - p come from actor -> base. We follow the paper's equation: the BC-SR
samples *replace* p of the M, so an agent always scores exactly M candidates (M=3, p=1: 1 BC-SR + 2 actor).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_dfx.devices import multinomial, randn

VALUES = ("min", "mean")
NORMALIZATIONS = ("fleet", "agent", "none")
SELECTIONS = ("argmax", "sample")


@dataclass
class ExplorationTerms:
    """Every term of the exploration interest, each [N, C]."""

    v: Tensor
    d: Tensor
    v_bar: Tensor
    d_bar: Tensor
    e: Tensor

    def rows(self, index) -> ExplorationTerms:
        """The terms of some agents only (index into N)."""
        return ExplorationTerms(self.v[index], self.d[index], self.v_bar[index], self.d_bar[index], self.e[index])


def _standardize(x: Tensor, dims: tuple[int, ...]) -> Tensor:
    mean = x.mean(dim=dims, keepdim=True)
    std = x.std(dim=dims, keepdim=True, correction=0)
    # A set whose values are all equal carries no ranking information: it standardizes to 0, not NaN.
    return torch.where(std > 0, (x - mean) / torch.where(std > 0, std, torch.ones_like(std)), torch.zeros_like(x))


def validate_q(q: Tensor, value: str, normalization: str, min_agents: int = 1) -> None:
    """ValueError for ensemble Q-values q that are not [N >= min_agents, C >= 1, K >= 2] or for unknown options (a
    shard of a distributed fleet may hold no deciding agent: min_agents 0)."""
    if q.ndim != 3:
        raise ValueError(f"q must be [N agents, C candidates, K heads], got shape {tuple(q.shape)}")
    n, c, k = q.shape
    if n < min_agents:
        raise ValueError("q must hold at least one agent (N >= 1)")
    if c < 1:
        raise ValueError(f"each agent needs at least one candidate (C >= 1), got C={c}")
    if k < 2:
        raise ValueError(f"critic disagreement (std over heads) needs an ensemble of K >= 2 heads, got K={k}")
    if value not in VALUES:
        raise ValueError(f"value must be one of {VALUES}, got {value!r}")
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")


def value_term(q: Tensor, value: str) -> Tensor:
    """v [N, C] from ensemble Q-values q [N, C, K]: the min (or the mean) over the K heads."""
    return q.amin(dim=-1) if value == "min" else q.mean(dim=-1)


def exploration_terms(q: Tensor, alpha: float, value: str = "min", normalization: str = "fleet") -> ExplorationTerms:
    validate_q(q, value, normalization)
    if not torch.isfinite(q).all():
        bad = (~torch.isfinite(q)).nonzero()[0].tolist()
        raise ValueError(f"q holds NaN or infinite Q-values (first at agent, candidate, head = {bad})")

    v = value_term(q, value)
    d = q.std(dim=-1, correction=1)
    return interest_terms(v, d, alpha, normalization)


def interest_terms(v: Tensor, d: Tensor, alpha: float, normalization: str = "fleet",
                   value_weight: float = 1.0) -> ExplorationTerms:
    """e = value_weight * v_bar + alpha * d_bar from a value term v [N, C] and an exploration term d [N, C].

    DF-ExpEnse's d is the critic disagreement; the baselines that choose among the same candidates put their own
    term there (E3B: the elliptical episodic bonus of the predicted next state; Plan2Explore: the disagreement of a
    dynamics ensemble, with value_weight 0), so every method is normalized and selected the same way.
    """
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")
    if normalization == "fleet":
        v_bar, d_bar = _standardize(v, (0, 1)), _standardize(d, (0, 1))
    elif normalization == "agent":
        v_bar, d_bar = _standardize(v, (1,)), _standardize(d, (1,))
    else:
        v_bar, d_bar = v, d
    e = value_weight * v_bar + alpha * d_bar
    return ExplorationTerms(v=v, d=d, v_bar=v_bar, d_bar=d_bar, e=e)


def score_candidates(q: Tensor, alpha: float, value: str = "min", normalization: str = "fleet") -> Tensor:
    """Exploration interest e [N, C] of C candidates of N agents from ensemble Q-values q [N, C, K]."""
    return exploration_terms(q, alpha, value, normalization).e


def select_candidates(
    scores: Tensor, selection: str = "argmax", temperature: float = 1.0, generator: torch.Generator | None = None
) -> Tensor:
    """Index [N] of the candidate each agent executes: argmax of e, or a sample of softmax(e / temperature)."""
    if selection == "argmax":
        return scores.argmax(dim=-1)
    if selection == "sample":
        if temperature <= 0:
            raise ValueError(f"sampling temperature must be > 0, got {temperature}")
        probs = torch.softmax(scores / temperature, dim=-1)
        return multinomial(probs, 1, generator).squeeze(-1)
    raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")


@dataclass
class CandidateSpec:
    """How many candidates each agent scores (m) and how many of them are BC-SR samples (p)."""

    m: int = 3
    p: int = 1

    def __post_init__(self):
        if self.m < 1:
            raise ValueError(f"the number of candidates M must be >= 1, got M={self.m}")
        if not 0 <= self.p <= self.m:
            raise ValueError(f"the number of BC-SR candidates p must be in [0, M={self.m}], got p={self.p}")

    def bcsr_mask(self, device: torch.device | str | None = None) -> Tensor:
        """[M] bool, True where a candidate is a BC-SR sample (the first p), on `device` (the chosen indices')."""
        return torch.arange(self.m, device=device) < self.p


def propose_noises(actor_noise: Tensor, spec: CandidateSpec, generator: torch.Generator | None = None) -> Tensor:
    """Candidate noises [N, M, H, A]: p plain N(0, I) draws (BC-SR) followed by the M - p actor samples.

    actor_noise: [N, M - p, H, A], the noise actor's samples for each agent.
    """
    n = actor_noise.shape[0]
    if actor_noise.shape[1] != spec.m - spec.p:
        raise ValueError(f"expected {spec.m - spec.p} actor noises per agent, got {actor_noise.shape[1]}")
    bcsr = randn((n, spec.p, *actor_noise.shape[2:]), generator, actor_noise.device, actor_noise.dtype)
    return torch.cat([bcsr, actor_noise], dim=1)
