"""The one scoring interface the fleet collector calls at a decision: a `CandidateScorer` turns the candidates of
the deciding agents into `ExplorationTerms` (e [n, M] and its parts), which `select_candidates` then reads.

    EnsembleScorer        DF-ExpEnse / Max-Q in one process: e = v_bar + alpha * d_bar from the critic ensemble
    FleetEnsembleScorer   the same with the fleet's statistics all-reduced over torch.distributed shards (a
                          collective: every shard of the cluster calls it at every decision of the fleet)
    ExplorerScorer        E3B / Plan2Explore: the baselines' own models put their term in d's place

`make_scorer` picks one from the exploration config; vanilla DSRL (one candidate, nothing to score) gets None.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from torch import Tensor

from lerobot_dfx.exploration.config import ExplorationConfig
from lerobot_dfx.exploration.scoring import ExplorationTerms, exploration_terms


class CandidateScorer(Protocol):
    def terms(self, agents: np.ndarray, s: Tensor, raw_obs: dict, chunks: Tensor, q: Tensor) -> ExplorationTerms:
        """Terms of the candidates chunks [n, M, n_act, A] of `agents` at observation features s [n, C], with the
        critic ensemble's values q [n, M, K]; raw_obs holds the agents' current raw observations."""


class EnsembleScorer:
    def __init__(self, cfg: ExplorationConfig):
        self.cfg = cfg

    def terms(self, agents, s, raw_obs, chunks, q) -> ExplorationTerms:
        return exploration_terms(q, self.cfg.alpha, self.cfg.value, self.cfg.normalization)


class FleetEnsembleScorer(EnsembleScorer):
    """Fleet normalization over every shard of this rank's cluster (see exploration/fleet.py)."""

    def __init__(self, cfg: ExplorationConfig, ctx):
        super().__init__(cfg)
        self.ctx = ctx

    def terms(self, agents, s, raw_obs, chunks, q) -> ExplorationTerms:
        from lerobot_dfx.exploration.fleet import distributed_exploration_terms

        return distributed_exploration_terms(q, self.cfg.alpha, self.cfg.value, self.cfg.normalization, self.ctx)


class ExplorerScorer(EnsembleScorer):
    """A baseline's models (lerobot_dfx.exploration.explorers) scoring the candidates instead of the ensemble."""

    def __init__(self, cfg: ExplorationConfig, explorer):
        super().__init__(cfg)
        self.explorer = explorer

    def terms(self, agents, s, raw_obs, chunks, q) -> ExplorationTerms:
        cfg = self.cfg
        return self.explorer.terms(agents, s, raw_obs, chunks, q, cfg.value, cfg.alpha, cfg.normalization)


def make_scorer(cfg: ExplorationConfig, explorer=None, ctx=None) -> CandidateScorer | None:
    """The scorer of an exploration config; ctx: a distributed fleet's context (None or world size 1: one process)."""
    if not cfg.scored:
        return None
    distributed = ctx is not None and ctx.world_size > 1
    if explorer is not None:
        if distributed:
            raise ValueError("the E3B and Plan2Explore baselines run in one process only (no distributed fleet)")
        return ExplorerScorer(cfg, explorer)
    if distributed and cfg.normalization == "fleet":
        return FleetEnsembleScorer(cfg, ctx)
    return EnsembleScorer(cfg)
