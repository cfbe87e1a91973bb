"""DF-ExpEnse's fleet normalization when the fleet is split over several processes (torch.distributed shards, see
`lerobot_dfx.rl.distributed`).

DF-ExpEnse scores candidate m of agent n by e = v_bar + alpha * d_bar, where v_bar and d_bar are v and d
standardized over the whole fleet's N x C candidates ('fleet'; see `lerobot_dfx.exploration.scoring`). The mean and the
population std of a set split over shards follow from its sufficient statistics, which add up over shards:

    count = sum_r n_r C,   s1 = sum_r sum x,   s2 = sum_r sum x^2,
    avg(x) = s1 / count,   std(x) = sqrt(max(s2 / count - avg(x)^2, 0)),   x_bar = (x - avg(x)) / std(x)

Design:

* One collective per decision step. v and d share their count, so one all-reduce of the 6-vector
  [count, non-finite count, sum v, sum d, sum v^2, sum d^2] serves both (`fleet_sums`); the non-finite count lets every
  rank raise together when one shard's q holds a NaN, instead of the others waiting forever in the all-reduce.
* float64 sums. For float32 q, each square x^2 (48 significant bits) is exact in float64 and s2 / count - avg^2
  loses precision only for a spread near float32's own resolution of the values; an all-equal set keeps
  s1 / count == x exactly, so x - avg(x) == 0 and it standardizes to 0, as in `exploration._standardize`.
* Every rank participates at every env step, even with zero deciding agents (q of shape [0, C, K]): it
  contributes zeros. A rank that skipped the call would leave the others blocked in the all-reduce.
* Exactness. `moment_standardize` is the same formula for one process and for many; shards only change the order
  of the float64 additions (~1e-16 relative), far below the float32 rounding of the returned scores, so the
  choices equal those of `distributed_exploration_terms` on the concatenated candidates with world size 1. The
  moment formula and `exploration._standardize` (float32, two-pass) agree to float32 rounding: equal choices
  except for candidates whose scores tie to within it, allclose scores.
* Clusters (the paper's future work): with `cluster_size` c, ranks [0..c-1], [c..2c-1], ... each form a
  subgroup and the fleet statistics are reduced within the rank's cluster only, so each cluster is a fleet of its
  own. Learning (`average_gradients`, `broadcast_module_`) always spans the whole world: one shared agent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch
import torch.distributed as dist
from torch import Tensor

from lerobot_dfx.exploration.scoring import ExplorationTerms, exploration_terms, validate_q, value_term

if TYPE_CHECKING:
    from lerobot_dfx.rl.distributed import DistributedContext


# ---- fleet normalization ---------------------------------------------------------------------------------------
def _moments(count: Tensor, s1: Tensor, s2: Tensor) -> tuple[Tensor, Tensor]:
    """Mean and population std from float64 sufficient statistics (count 0: mean 0, std 0)."""
    n = count.clamp(min=1)
    mean = s1 / n
    # Rounding can leave s2 / n - mean^2 a hair below 0 for a (nearly) constant set.
    std = (s2 / n - mean * mean).clamp(min=0).sqrt()
    return mean, std


def moment_standardize(x: Tensor, count: Tensor | float, s1: Tensor | float, s2: Tensor | float) -> Tensor:
    """(x - avg) / std with avg and the population std taken from count, s1 = sum x and s2 = sum x^2 (float64).

    The same formula whether the sums cover one process's x or a whole fleet's (then all-reduced). count, s1 and s2
    broadcast against x (several sets at once: x [2, n, C] with s1, s2 [2, 1, 1]). A set of equal values
    standardizes to 0, not NaN. Computed in float64, returned in x's dtype.
    """
    count, s1, s2 = (torch.as_tensor(t, dtype=torch.float64, device=x.device) for t in (count, s1, s2))
    mean, std = _moments(count, s1, s2)
    x64 = x.to(torch.float64)
    x_bar = torch.where(std > 0, (x64 - mean) / torch.where(std > 0, std, torch.ones_like(std)), torch.zeros_like(x64))
    return x_bar.to(x.dtype)


def _reduce(stats: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None) -> Tensor:
    return ctx.all_reduce_sum(stats, group=ctx.cluster_group if group is None else group)


def fleet_moments(x: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None = None) -> tuple[Tensor, Tensor]:
    """Mean and population std (float64) of the values x [n, C] of every shard of this rank's fleet group
    (default: its cluster; n may be 0). One all-reduce of [count, sum x, sum x^2]."""
    x64 = x.flatten().to(torch.float64)
    count = torch.tensor([x.numel()], dtype=torch.float64, device=x.device)
    count, s1, s2 = _reduce(torch.cat([count, x64.sum(0, keepdim=True), (x64 * x64).sum(0, keepdim=True)]), ctx, group)
    return _moments(count, s1, s2)


class FleetSums(NamedTuple):
    """Sufficient statistics of v and d over a fleet group (float64)."""

    count: Tensor  # candidates in the group (0-d)
    nonfinite: Tensor  # non-finite Q-values in the group's q (0-d)
    s1: Tensor  # [2]: sum v, sum d
    s2: Tensor  # [2]: sum v^2, sum d^2


def fleet_sums(v: Tensor, d: Tensor, ctx: DistributedContext, group: dist.ProcessGroup | None = None,
               nonfinite: int = 0) -> FleetSums:
    """The fleet group's (default: this rank's cluster's) sums of v and d [n, C], in ONE all-reduce of the 6 numbers
    [count, non-finite count, sum v, sum d, sum v^2, sum d^2]."""
    vd = torch.stack([v, d]).flatten(1).to(torch.float64)  # v and d side by side: every op serves both
    header = torch.tensor([v.numel(), nonfinite], dtype=torch.float64, device=v.device)
    stats = _reduce(torch.cat([header, vd.sum(1), (vd * vd).sum(1)]), ctx, group)
    return FleetSums(count=stats[0], nonfinite=stats[1], s1=stats[2:4], s2=stats[4:6])


def _validate(q: Tensor, value: str, normalization: str) -> None:
    # exploration_terms' checks, less N >= 1: a shard may hold no deciding agent at this env step.
    validate_q(q, value, normalization, min_agents=0)


def distributed_exploration_terms(
    q: Tensor, alpha: float, value: str, normalization: str, ctx: DistributedContext,
    group: dist.ProcessGroup | None = None,
) -> ExplorationTerms:
    """`exploration_terms` of this shard's q [n, C, K] (n >= 0), with 'fleet' standardizing over every shard of
    the fleet group (default: this rank's cluster). 'fleet' is a collective: every rank of the group calls it at
    every decision step, with n = 0 when none of its agents decides. 'agent' and 'none' are purely local."""
    _validate(q, value, normalization)
    n, c, _ = q.shape
    if normalization != "fleet":
        if n == 0:
            empty = q.new_empty(0, c)
            return ExplorationTerms(v=empty, d=empty, v_bar=empty, d_bar=empty, e=empty)
        return exploration_terms(q, alpha, value, normalization)

    nonfinite = ~torch.isfinite(q)
    bad = int(nonfinite.sum())
    if n == 0:  # no deciding agent here, yet a (zero) share of the fleet sums: q.std would warn on [0, C, K]
        v = d = q.new_empty(0, c)
    else:
        v = value_term(q, value)  # exploration_terms' v and d, op for op
        d = q.std(dim=-1, correction=1)
    sums = fleet_sums(v, d, ctx, group, nonfinite=bad)
    if bad:
        where = nonfinite.nonzero()[0].tolist()
        raise ValueError(f"q holds NaN or infinite Q-values (first at agent, candidate, head = {where})")
    if sums.nonfinite > 0:  # raised on every rank of the group, after the collective: nobody is left waiting
        raise ValueError(f"q of another shard (rank != {ctx.rank}) holds {int(sums.nonfinite)} NaN or infinite "
                         "Q-values; see that rank's error")
    # v and d standardized in one pass: their sums broadcast over the stacked [2, n, C].
    v_bar, d_bar = moment_standardize(torch.stack([v, d]), sums.count, sums.s1.view(2, 1, 1), sums.s2.view(2, 1, 1))
    e = v_bar + alpha * d_bar
    return ExplorationTerms(v=v, d=d, v_bar=v_bar, d_bar=d_bar, e=e)


