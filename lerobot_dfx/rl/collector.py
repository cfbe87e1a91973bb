"""The fleet collector: N agents in one gymnasium vector env, chunked decisions, DF-ExpEnse candidate selection.

A decision of agent n executes its chosen chunk step by step; the chunk ends after its last action or at the end
of the episode, whichever comes first (the rest of the chunk is dropped). Agents whose chunk ended at the same env
step decide together: their candidate noises go through the frozen base in one batched call and all candidate
chunks through the critic ensemble in one call; the exploration's scorer (`lerobot_dfx.exploration.scorers`)
turns them into e, and each deciding agent executes its choice.

In step or not (`in_step`). Kept in step (the default of `lerobot-dfx finetune`, `--fleet_in_step`), an agent whose
episode ended mid-chunk starts its next episode and waits there, not stepped, until the other agents' chunks end;
then the whole fleet decides together, as in the DSRL reference, whose vector env steps whole chunks. One base call
then serves N x M candidates at every decision (its cost is per decision, not per agent), and fleet normalization
is over all N x M candidates because every agent decides. The fleet's env steps count its slots, N per step, held
ones included (`held_fraction` in the metrics: what the budget spent waiting, a few percent).

Out of step (`in_step=False`), each agent decides as soon as its chunk ended, and the agents deciding at one env
step are often only a few. With normalization 'fleet', whenever any agent decides, *every* agent then proposes and
scores its M candidates at its current state (the non-deciding ones mid-chunk, their candidates used for the
statistics only), so v and d are still standardized over all N x M candidates. 'agent' and 'none' score the
deciding agents only. The cost (a base call over N x M instead of N' x M at each decision) is measured in
scripts/bench_dsrl.py.

Under torchrun the shards of a normalization cluster first add up their agents still mid-chunk (in step) or their
deciding agents (out of step): one all-reduce of one number per env step, so that they all decide, or all score,
at the same env step.

Every finished decision becomes one replay row (see `ReplayBuffer`). Terminal and truncated are kept apart: the
critic bootstraps through a time limit, not through a terminal. At an episode end the next observation is the
env's final observation from the same-step autoreset info, not the next episode's first one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from lerobot_dfx.agents.distillation import collection_call
from lerobot_dfx.envs.step_some import can_step_some, step_some
from lerobot_dfx.exploration.config import ExplorationConfig
from lerobot_dfx.exploration.scorers import make_scorer
from lerobot_dfx.exploration.scoring import select_candidates
from lerobot_dfx.policies.frozen_base import FrozenBase, ObservationHistory
from lerobot_dfx.rl.rollout import final_info_value
from lerobot_dfx.timing import charge
from lerobot_dfx.utils import stream_seed


@dataclass
class Decision:
    """What the selector saw and chose for the agents deciding at one env step (for logging and tests)."""

    agents: np.ndarray
    noises: Tensor  # [n, M, H, A]
    chunks: Tensor  # [n, M, n_act, A]
    is_bcsr: Tensor  # [M]
    chosen: Tensor  # [n]
    terms: object | None = None  # ExplorationTerms, None for vanilla
    q: Tensor | None = None  # [n, M, K]


@dataclass
class CollectorStats:
    env_steps: int = 0
    decisions: int = 0
    episodes: int = 0
    successes: int = 0
    bcsr_chosen: int = 0
    chosen_index_sum: int = 0
    env_faults: int = 0  # episodes ended by an env fault (raised or non-finite step), see envs/faults.py
    norm_candidates: int = 0  # candidates in the normalization sets of every decision, summed (the fleet's)
    norm_sets: int = 0  # decisions (normalization sets)
    held_steps: int = 0  # agent slots spent waiting for the fleet (in step: after an episode ended mid-chunk)
    returns: list = field(default_factory=list)

    def snapshot(self) -> dict:
        return {
            "env_steps": self.env_steps, "decisions": self.decisions, "train_episodes": self.episodes,
            "train_success_rate": self.successes / max(1, self.episodes),
            "bcsr_win_rate": self.bcsr_chosen / max(1, self.decisions),
            "chosen_index_mean": self.chosen_index_sum / max(1, self.decisions),
            "env_faults": self.env_faults,
            "norm_set_mean": self.norm_candidates / max(1, self.norm_sets),  # N x M with fleet normalization
            "held_fraction": self.held_steps / max(1, self.env_steps),
        }


class FleetCollector:
    def __init__(self, venv, base: FrozenBase, agent, exploration: ExplorationConfig, seed: int = 0, explorer=None,
                 ctx=None, in_step: bool = False):
        self.venv, self.base, self.agent, self.cfg = venv, base, agent, exploration
        if in_step and not can_step_some(venv):
            raise TypeError(f"a fleet in step holds agents, which a {type(venv).__name__} cannot: pass a gymnasium "
                            "Sync/AsyncVectorEnv with same-step autoreset, or in_step=False")
        self.in_step = in_step  # an agent whose episode ended mid-chunk waits for the fleet (module docstring)
        # A baseline's models scoring the candidates instead of the ensemble (see lerobot_dfx.exploration.explorers), or None.
        self.explorer = explorer
        # What scores the candidates (None: vanilla, nothing to score). ctx: a shard of a distributed fleet
        # (lerobot_dfx.rl.distributed.DistributedContext), or None: one process. With fleet normalization the shards'
        # statistics are all-reduced at every decision of the fleet, every shard scoring all of its agents.
        self.scorer = make_scorer(exploration, explorer, ctx)
        self.ctx = ctx if ctx is not None and ctx.world_size > 1 else None
        # Every agent scores its candidates whenever any agent decides (see the module docstring).
        self.fleet_wide = self.scorer is not None and exploration.normalization == "fleet"
        self.spec = exploration.spec()
        self.pairs_per_row = getattr(agent, "pairs_per_row", 0)  # N(0, I) pairs the base call makes per row (DSRL-NA)
        # DSRL-NA distill_source='collected': a row's pairs are its decision's candidates, then those N(0, I) pairs.
        self.keeps_candidates = getattr(agent, "keeps_candidate_pairs", False)
        self.row_pairs = agent.row_pairs(self.spec.m) if hasattr(agent, "row_pairs") else self.pairs_per_row
        self.n = venv.num_envs
        self.everyone = np.ones(self.n, dtype=bool)  # out of step every agent steps at every env step
        self.generator = torch.Generator().manual_seed(seed)
        # The stored distillation pairs' w ~ N(0, I) draw from a stream of their own, not the candidates': how many
        # candidates a method draws must not change the pairs its learner is given (one learner for every method).
        self.pair_generator = torch.Generator().manual_seed(stream_seed(seed, "distill_pairs"))
        self.seed = seed
        self.history = ObservationHistory(base.n_obs_steps, keys=tuple(base.observation_keys))
        self.stats = CollectorStats()
        self.last_decision: Decision | None = None
        self.on_decision = None  # optional callback(Decision), e.g. for streaming to Rerun
        self.on_step = None  # optional callback(actions, obs, reward, terminated, truncated, info) after each env step
        self.refresher = None  # DSRL-NA td_bootstrap='refreshed': a NextChunkRefresher riding on the base calls

    def streams(self) -> dict[str, torch.Generator]:
        """The collector's named random streams (saved in checkpoints)."""
        return {"collector": self.generator, "distill_pairs": self.pair_generator}

    def reset(self, seed: int | None = None) -> None:
        """Start every agent's episode (a resumed run passes a new seed: its episodes must not replay the first)."""
        obs, _ = self.venv.reset(seed=self.seed if seed is None else seed)
        self.obs = obs  # the fleet's current raw observations (an explorer may encode keys the base does not use)
        self.history.reset(obs)
        n, chunk = self.n, self.base.n_action_steps
        self.obs_feat = self.base.condition(self.history.get())  # [N, C]; rows are overwritten at each decision
        self.noise = torch.zeros(n, *self.base.noise_shape, device=self.base.device)
        self.chunk = torch.zeros(n, chunk, self.base.action_dim, device=self.base.device)
        self.env_chunk = np.zeros((n, chunk, self.base.action_dim), dtype=np.float32)
        self.step_in_chunk = np.full(n, chunk)  # every agent needs a decision
        # The distillation pairs of each agent's current decision, stored with its row (DSRL-NA, stored pairs).
        p, noise_dim = self.row_pairs, self.noise.shape[1] * self.noise.shape[2]
        dev = self.base.device
        self.pairs = {"distill_noise": torch.zeros(n, p, noise_dim, device=dev),
                      "distill_chunk": torch.zeros(n, p, chunk * self.base.action_dim, device=dev)} if p else {}
        self.reward_acc = np.zeros(n)
        self.episode_return = np.zeros(n)

    # ---- one decision for a subset of agents ------------------------------------------------------------------
    @torch.no_grad()
    def decide(self, agents: np.ndarray, scored: np.ndarray | None = None) -> Decision | None:
        """Decide for `agents` (sorted indices), their candidates normalized together with those of `scored`
        (sorted, a superset of agents; default: agents alone)."""
        cfg, base = self.cfg, self.base
        scored = agents if scored is None else scored
        if len(scored) == 0:
            return None
        s = base.condition({k: v[scored] for k, v in self.history.get().items()})  # [n, C]
        pos = torch.as_tensor(np.searchsorted(scored, agents), dtype=torch.long, device=s.device)  # deciding rows
        noises, chunks, pairs = self._propose(s, pos)
        terms, q = None, None
        if self.scorer is not None:
            terms, q = self._score(scored, s, chunks)
        s, noises, chunks = s[pos], noises[pos], chunks[pos]
        for key, value in self._row_pairs(noises, chunks, pairs).items():  # kept until the decision's row is stored
            self.pairs[key][torch.as_tensor(agents, device=value.device)] = value
        if terms is not None:
            terms, q = terms.rows(pos), q[pos]
            chosen = select_candidates(terms.e, cfg.selection, cfg.temperature, self.generator)
        else:
            chosen = torch.zeros(len(agents), dtype=torch.long, device=s.device)
        return self._execute(agents, s, noises, chunks, chosen, terms, q) if len(agents) else None

    def _propose(self, s: Tensor, pos: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor] | None]:
        """[n, M, H, A] noises and [n, M, n_act, A] chunks, the base called once over n x M (the agent knows how
        its candidates are made: DSRL steers the noise, ResFiT adds a residual to the base's chunk); for an agent
        whose rows carry base chunks (DSRL-NA's distillation pairs, ResFiT's a_base(s)), the deciding rows' too, and
        the refresher's rows (TD bootstrap chunks of replay rows, lerobot_dfx.agents.bootstrap), all in the same
        base call."""
        if not self.pairs_per_row and self.refresher is None:
            return (*self.agent.propose_candidates(s, self.spec, self.base, generator=self.generator), None)
        noises = self.agent.candidate_noises(s, self.spec, generator=self.generator)
        base_chunks, pairs = collection_call(self.base, s, noises, pos, self.pairs_per_row, self.pair_generator,
                                             self.refresher)
        return noises, self.agent.candidate_chunks(s, self.spec, base_chunks, self.generator), pairs

    def _row_pairs(self, noises: Tensor, chunks: Tensor, made: dict[str, Tensor] | None) -> dict[str, Tensor]:
        """The deciding rows' distillation pairs: their candidates (w, pi_dp(s, w)) when the agent keeps them
        (distill_source='collected': pairs the base call computed anyway), then the N(0, I) pairs it made."""
        if not self.keeps_candidates:
            return made or {}
        kept = {"distill_noise": noises.flatten(2), "distill_chunk": chunks.flatten(2)}
        return kept if made is None else {k: torch.cat([kept[k], made[k]], 1) for k in kept}

    def _score(self, scored: np.ndarray, s: Tensor, chunks: Tensor):
        """The ensemble's q [n, M, K] of every candidate (one call) and the scorer's terms, over `scored`."""
        with charge("scoring"):
            return self._score_untimed(scored, s, chunks)

    def _score_untimed(self, scored: np.ndarray, s: Tensor, chunks: Tensor):
        n, m = chunks.shape[:2]
        s_rep = s.unsqueeze(1).expand(-1, m, -1).reshape(n * m, -1)
        q = self.agent.action_values(s_rep, chunks.reshape(n * m, -1)).reshape(n, m, -1)
        # Only the baselines' own models read the raw observations: no copy for the ensemble's scoring.
        raw = {k: v[scored] for k, v in self.obs.items()} if self.explorer is not None else {}
        terms = self.scorer.terms(scored, s, raw, chunks, q)
        # Normalization sets: one over the fleet's candidates (every shard of the cluster), one per agent, or none.
        shards = self.ctx.cluster_size if self.ctx is not None and self.fleet_wide else 1
        self.stats.norm_candidates += n * m * shards
        self.stats.norm_sets += {"fleet": 1, "agent": n}.get(self.cfg.normalization, n * m)
        return terms, q

    def _execute(self, agents, s, noises, chunks, chosen, terms, q) -> Decision:
        """The deciding agents start their chosen chunks."""
        rows, spec, base = torch.arange(len(agents), device=s.device), self.spec, self.base
        self.obs_feat[agents] = s
        self.noise[agents] = noises[rows, chosen]
        self.chunk[agents] = chunks[rows, chosen]
        self.env_chunk[agents] = base.to_env_action(chunks[rows, chosen]).cpu().numpy()
        self.step_in_chunk[agents] = 0
        self.reward_acc[agents] = 0.0
        is_bcsr = spec.bcsr_mask(chosen.device)
        self.stats.decisions += len(agents)
        self.stats.bcsr_chosen += int(is_bcsr[chosen].sum())
        self.stats.chosen_index_sum += int(chosen.sum())
        decision = Decision(agents, noises, chunks, is_bcsr, chosen, terms, q)
        self.last_decision = decision
        if self.on_decision is not None:
            self.on_decision(decision)
        return decision

    def _cluster_sum(self, local: int) -> int:
        """A count summed over every shard of this rank's cluster (the fleet); the count itself in one process."""
        if self.ctx is None:
            return local
        total = self.ctx.all_reduce_sum(torch.tensor([float(local)], dtype=torch.float64, device=self.ctx.device),
                                        group=self.ctx.cluster_group)
        return int(total.item())

    def deciding(self) -> bool:
        """Whether some agent of this process decides at the next env step (in step: the whole fleet, once no agent
        is mid-chunk; one process only: under torchrun the fleet's decision also depends on the other shards)."""
        due = self.step_in_chunk >= self.base.n_action_steps
        return bool(due.all() if self.in_step else due.any())

    def decide_due(self) -> np.ndarray:
        """Decide for the agents due at this env step; returns the agents that step (the others are held)."""
        chunk_len = self.base.n_action_steps
        need = np.flatnonzero(self.step_in_chunk >= chunk_len)
        if self.in_step:  # the fleet decides together once no agent of it is mid-chunk; until then the ended wait
            if self._cluster_sum(self.n - len(need)) == 0:
                self.decide(np.arange(self.n))
            return self.step_in_chunk < chunk_len
        if self.fleet_wide:  # every agent's candidates enter the statistics whenever any agent decides
            if self._cluster_sum(len(need)) > 0:
                self.decide(need, scored=np.arange(self.n))
        elif len(need):
            self.decide(need)
        return self.everyone

    # ---- one env step of the whole fleet ------------------------------------------------------------------------
    def step(self) -> dict[str, Tensor] | None:
        """Advance every agent by one env step; returns the replay rows of the decisions that finished (or None)."""
        return self.advance(self.decide_due())

    def advance(self, active: np.ndarray) -> dict[str, Tensor] | None:
        """The env step after `decide_due` (which returned `active`): the learner may run between the two
        (--overlap_learning), the step itself reads no network of the agent."""
        chunk_len = self.base.n_action_steps
        actions = self.env_chunk[np.arange(self.n), np.minimum(self.step_in_chunk, chunk_len - 1)]
        # A shard whose agents all wait for the other shards' chunks steps none: its observations stay as they are.
        with charge("env"):
            obs, reward, terminated, truncated, info = step_some(self.venv, actions, active)
        self.reward_acc += reward
        self.episode_return += reward
        self.step_in_chunk[active] += 1
        self.stats.env_steps += self.n
        self.stats.held_steps += int(self.n - active.sum())
        if self.on_step is not None:  # before the episode returns of ended agents are reset
            taken = actions if active.all() else np.where(active[:, None], actions, np.nan)  # held: no action
            self.on_step(taken, obs, reward, terminated, truncated, info)
        ended = terminated | truncated
        finished = np.flatnonzero(active & (ended | (self.step_in_chunk >= chunk_len)))

        rows = None
        if len(finished):
            next_obs = obs
            if ended.any():  # the ended agents' next observation is their final one, not the reset one
                next_obs = {k: np.array(v, copy=True) for k, v in obs.items()}
                for i in np.flatnonzero(ended):
                    for k in next_obs:
                        next_obs[k][i] = info["final_obs"][i][k]
            next_hist = self.history.peek(next_obs)
            s_next = self.base.condition({k: v[finished] for k, v in next_hist.items()})
            dev = s_next.device  # the replay rows are the learner's: on the base's device
            rows = {
                "obs": self.obs_feat[finished].clone(),
                "noise": self.noise[finished].flatten(1).clone(),
                "chunk": self.chunk[finished].flatten(1).clone(),
                "reward": torch.as_tensor(self.reward_acc[finished], dtype=torch.float32, device=dev),
                "next_obs": s_next,
                "terminal": torch.as_tensor(terminated[finished], device=dev),
                "truncated": torch.as_tensor(truncated[finished] & ~terminated[finished], device=dev),
                "executed": torch.as_tensor(self.step_in_chunk[finished].copy(), device=dev),
                "nsteps": torch.ones(len(finished), dtype=torch.long, device=dev),  # decisions per row (rl.nstep)
                "agent": torch.as_tensor(finished, device=dev),
                **{k: v[finished] for k, v in self.pairs.items()},
            }
            if self.explorer is not None:
                self.explorer.observe(finished, rows, {k: v[finished] for k, v in next_obs.items()})
        for i in np.flatnonzero(ended):
            self.stats.episodes += 1
            self.stats.successes += bool(final_info_value(info, "is_success", i, default=terminated[i]))
            self.stats.env_faults += bool(final_info_value(info, "env_fault", i, default=False))
            self.stats.returns.append(float(self.episode_return[i]))
            self.episode_return[i] = 0.0
        self.step_in_chunk[ended] = chunk_len  # the rest of the chunk is dropped: decide anew
        if self.explorer is not None and ended.any():
            self.explorer.end_episodes(np.flatnonzero(ended))
        self.obs = obs
        self.history.push(obs, episode_start=ended | ~active)  # a held agent's history stays its episode's first obs
        return rows
