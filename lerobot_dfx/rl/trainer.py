"""The training loop of `lerobot-dfx finetune`: DSRL-NA (Algorithm 1) or ResFiT (Algorithm 2) on a frozen base,
collecting with the DF-ExpEnse fleet collector. SB3's shape: `learn` = `collect_step` + `train`, with evaluation
and checkpoints when due.

    repeat until total_env_steps:
        every eval_every env steps: evaluate the finetuned policy with exploration off; checkpoint when due
        collect_step: once every agent's chunk ended, the fleet decides together (M candidates, p BC-SR each,
            scored, fleet-normalized, argmax; an agent whose episode ended mid-chunk waits for it, not stepped;
            --fleet_in_step=false: each agent decides when its own chunk ends); the fleet steps once; finished
            decisions go to the replay buffer (ResFiT: n-step rows)
        train: per finished fleet decision round, `gradient_steps` updates of the agent (and of a baseline's models)

Exploration is used for collection only; evaluation runs the finetuned policy plain. A distributed fleet runs one
Trainer per shard: every shard collects and learns in lockstep (averaged gradients), shard 0 evaluates, logs and
saves, every shard checkpoints its own replay buffer and RNGs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_dfx.rl.buffer import ReplayBuffer
from lerobot_dfx.rl.keeper import BestPolicyKeeper, candidate, candidate_of_row, deployed_mode_of_row
from lerobot_dfx.rl.metrics import MetricsLog
from lerobot_dfx.rl.tracking import run_trackers
from lerobot_dfx.timing import RunTimer, charge, use_timer
from lerobot_dfx.utils import learner_threads, machine_record, stream_seed, torch_threads

BEST_DIR = "best"  # the run's best policy, beside the final one at the run folder's root
SELECTION_EPISODES_SEED = 10_000  # + seed: the periodic evaluations' episodes, which choose the kept policies
HELDOUT_EPISODES_SEED = 90_000  # + seed: the episodes the kept policies are reported on (no overlap below 80k envs)

log = logging.getLogger(__name__)


@dataclass
class LoopState:
    """The training loop's counters (checkpointed with the learner)."""

    updates: int = 0
    owed_updates: float = 0.0  # fractional gradient steps owed to finished decisions
    next_eval: int = 0
    next_checkpoint: int = 0
    wall_offset: float = 0.0  # seconds spent by the run before it was resumed
    last: dict = field(default_factory=dict)  # the latest update's losses
    wandb_run_id: str = ""  # the W&B run this run logs to: a resumed run continues it
    best: dict = field(default_factory=dict)  # the kept best policy's evaluation (rl/keeper.py), saved in best/
    time_s: dict = field(default_factory=dict)  # seconds per phase and part before a resume (lerobot_dfx/timing.py)


def sample_batch(online: ReplayBuffer, offline: ReplayBuffer | None, algo_cfg, generator) -> dict:
    """A training batch: all online, or offline_fraction of it from the demo rows (ResFiT's mixing)."""
    size = algo_cfg.batch_size
    if offline is None:
        return online.sample(size, generator)
    n_off = round(size * algo_cfg.offline_fraction)
    on, off = online.sample(size - n_off, generator), offline.sample(n_off, generator)
    return {k: torch.cat([on[k], off[k]]) for k in on}


def evaluate_policy(policy, venv, episodes: int, seed: int, progress: str | None = None) -> dict:
    """Exploration off: the finetuned policy as it would be deployed, on a vector env kept across evaluations. Its
    base calls do not count towards the switch to the traced U-Net, so the evaluation's size cannot change what the
    run learns (FrozenBase.evaluation_calls)."""
    from lerobot_dfx.rl.rollout import run_episodes, summarize

    obs_keys = tuple(policy.base.observation_keys)
    with policy.base.evaluation_calls():
        return summarize(run_episodes(policy, venv, episodes, seed=seed, obs_keys=obs_keys, progress=progress))


def load_demo_replay(cfg, base):
    """The demo dataset as n-step rows for ResFiT's offline half of each batch."""
    from lerobot_dfx.datasets.lerobot_dataset import check_dataset_fits_base, load_dataset
    from lerobot_dfx.rl.offline import demo_replay

    dataset = load_dataset(cfg.demos.repo_id, cfg.demos.root)
    check_dataset_fits_base(dataset, base, "demo dataset (--demos.root)")
    # ResFiT's base_chunks='stored': the demo rows' own a_base(s), a_base(s') drawn once, from a stream of their own.
    stored = getattr(cfg.algorithm, "base_chunks", "fresh") == "stored"
    generator = torch.Generator().manual_seed(stream_seed(cfg.seed, "demo_base_chunks"))
    replay = demo_replay(dataset, base, cfg.algorithm.n_step, cfg.algorithm.gamma, base_chunks=stored,
                         generator=generator)
    log.info("offline demo rows: %d (%s)", len(replay), cfg.demos.root)
    return replay


class Trainer:
    """One finetune run (one shard of it under torchrun). Built in three steps: the inputs (base, envs, demos),
    then, once they have all loaded, the run folder is replaced if asked (a bad new run keeps the old one), then
    the learner and the outputs."""

    def __init__(self, cfg, ctx, out: Path, ckpt_dir: Path, resumed=None, replace: bool = False,
                 progress: bool = True):
        self.cfg, self.ctx, self.out, self.ckpt_dir, self.resumed = cfg, ctx, out, ckpt_dir, resumed
        self.world, self.main, self.progress = ctx.world_size, ctx.is_main, progress
        self.learner_threads = learner_threads(cfg.learner_threads)  # the updates' CPU threads (collection: torch_threads)
        self.shard_seed = cfg.seed + 1000 * ctx.rank  # each shard's own envs, candidate noises and replay sampling
        from lerobot_dfx.envs import get_task

        self.metric = get_task(cfg.task).metric  # 'success' or 'return': what the kept policies are chosen by
        # --overlap_learning: the learner's rounds run in a thread beside the env steps (rl/overlap.py), with the
        # rows finished meanwhile waiting for the round (queued) and its updates counted when it is joined.
        self.background, self.queued, self.running_steps, self.explorer_losses = None, [], 0, {}
        self.lag: list[int] = []  # per overlapped decision: the updates owed but not yet run (policy lag)
        if cfg.overlap_learning:
            from lerobot_dfx.rl.overlap import BackgroundRound, check_overlap

            check_overlap(self.world, self.learner_threads, cfg.torch_threads)
            self.background = BackgroundRound()
        self._load_inputs()
        if replace and self.main:
            shutil.rmtree(out)
        self._make_learner()
        self.loop = LoopState(next_checkpoint=cfg.checkpoint_every)
        rows = self._restore() if resumed is not None else []
        self.keeper = BestPolicyKeeper(self.modes_to_keep(), self.loop.best)
        self.timer = RunTimer(self.loop.time_s)
        self._open_outputs(rows)

    # ---- setup ---------------------------------------------------------------------------------------------------
    def _load_inputs(self) -> None:
        from lerobot_dfx.agents.config import make_agent
        from lerobot_dfx.envs import env_feature_shapes, make_vector_env
        from lerobot_dfx.policies.finetuned import agent_dims
        from lerobot_dfx.policies.frozen_base import FrozenBase
        from lerobot_dfx.rl.nstep import NStepAccumulator

        cfg = self.cfg
        self.base = FrozenBase.from_pretrained(cfg.base.path, num_inference_steps=cfg.num_inference_steps,
                                               device=cfg.device, revision=cfg.base.revision,
                                               compile_backend="inductor" if cfg.compile_base else None)
        self.venv = make_vector_env(cfg.task, cfg.n_envs, **cfg.env_kwargs)
        # Made once: heavy envs (robosuite) cost seconds to create in every subprocess.
        self.eval_venv = self._make_eval_venv() if self.main else None
        self.base.check_compatible(*env_feature_shapes(self.venv))
        self.dims = dims = agent_dims(self.base)
        self.agent = make_agent(cfg.algorithm, dims, device=self.base.device)  # the learner lives on --device
        # DSRL-NA's distill_source 'stored' / 'collected': each row carries the distillation pairs of its decision's
        # base call (made for it, or its candidates too).
        pairs = self.agent.row_pairs(cfg.exploration.spec().m) if hasattr(self.agent, "row_pairs") else 0
        self.buffer = ReplayBuffer(cfg.buffer_capacity, dims["obs_dim"], dims["noise_shape"][0] * dims["noise_shape"][1],
                                   dims["chunk_dim"], distill_pairs=pairs,
                                   device=self.base.device, next_chunks=getattr(self.agent, "refresh_rows", 0) > 0,
                                   next_chunk_updates=getattr(cfg.algorithm, "refresh_max_age", 0) > 0)
        # DSRL-NA learns from one-step rows; ResFiT from n-step rows built per agent.
        self.nstep = NStepAccumulator(getattr(cfg.algorithm, "n_step", 1), cfg.algorithm.gamma, cfg.n_envs)
        self.offline = load_demo_replay(cfg, self.base) if cfg.uses_demos() else None

    def _make_learner(self) -> None:
        from lerobot_dfx.exploration.explorers import make_explorer
        from lerobot_dfx.policies.finetuned import FinetunedPolicy
        from lerobot_dfx.rl.collector import FleetCollector

        cfg = self.cfg
        # A baseline's models are made and trained from streams of their own: the learner's initial networks, its
        # replay sampling and the evaluation's noise are then the same for every method of a seed (paired seeds).
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(stream_seed(cfg.seed, "explorer_init"))  # alike on every shard
            self.explorer = make_explorer(cfg.exploration.interest, cfg.explorer, self.dims, cfg.n_envs,
                                          self.venv.single_observation_space, device=self.base.device)
        if self.world > 1:  # synchronous data-parallel learning: one agent, averaged gradients (docs/distributed.md)
            from lerobot_dfx.rl.distributed import share_learner_

            share_learner_(self.agent, self.ctx)
        self.collector = FleetCollector(self.venv, self.base, self.agent, cfg.exploration, seed=self.shard_seed,
                                        explorer=self.explorer, ctx=self.ctx, in_step=cfg.fleet_in_step)
        self.generator = torch.Generator().manual_seed(self.shard_seed + 1)
        # The run's named random streams, each checkpointed: the updates' (replay sampling) is theirs alone.
        self.streams = {"update": self.generator, **self.collector.streams()}
        if self.explorer is not None:
            self.streams["explorer"] = torch.Generator().manual_seed(stream_seed(self.shard_seed, "explorer"))
        if self.buffer.next_chunks:  # td_bootstrap='refreshed': the rows' a' ride on the collection's base calls
            from lerobot_dfx.agents.bootstrap import NextChunkRefresher

            self.streams["td_bootstrap"] = torch.Generator().manual_seed(stream_seed(self.shard_seed, "td_bootstrap"))
            self.collector.refresher = NextChunkRefresher(self.agent, self.buffer, self.agent.refresh_rows,
                                                          self.streams["td_bootstrap"], clock=lambda: self.loop.updates)
        # One evaluation policy per mode. Each evaluation restarts its noise from this seed (the same for every mode
        # and method), so the policies' streams need no checkpoint.
        self.eval_noise_seed = stream_seed(cfg.seed, "eval_noise")
        self.policies = {mode: FinetunedPolicy(self.base, self.agent, seed=self.eval_noise_seed, mode=mode)
                         for mode in cfg.eval_modes}

    def _restore(self) -> list[dict]:
        from lerobot_dfx.rl.checkpoint import restore_learner

        step, state = self.resumed
        self.loop = LoopState(**restore_learner(state, self.agent, self.explorer, self.buffer, self.collector,
                                                self.streams))
        log.info("resumed %s at %d env steps (%d replay rows, %d updates)", self.out, step * self.world,
                 len(self.buffer), self.loop.updates)
        return state["metrics_rows"]

    def _open_outputs(self, rows: list[dict]) -> None:
        from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream, attach_collector

        cfg, resumed = self.cfg, self.resumed is not None
        # A resumed run starts new episodes (envs cannot be checkpointed), seeded by where it resumed.
        self.collector.reset(seed=self.shard_seed + self.collector.stats.env_steps if resumed else None)
        if resumed and self.explorer is not None:
            self.explorer.end_episodes(np.arange(cfg.n_envs))  # E3B's episodic memory belongs to the ended episodes
        self.stream = RerunStream(cfg.rerun if self.main else RerunConfig(), run_dir=self.out, task=cfg.task,
                                  env_kwargs=cfg.env_kwargs, n_agents=cfg.n_envs,
                                  cameras=tuple(cfg.env_kwargs.get("cameras", ())), recording_name=self.out.name,
                                  candidates=self.collector.spec.m)
        attach_collector(self.stream, self.collector)
        self.out.mkdir(parents=True, exist_ok=True)
        self.run_config = cfg.run_config(self.base, len(self.offline) if self.offline is not None else 0, self.world)
        if self.main:
            (self.out / "run_config.json").write_text(json.dumps(self.run_config, indent=2))
        self.metrics = MetricsLog(self.out, rows) if self.main else None
        self.trackers = run_trackers(cfg, self.out, self.run_config, rows, self.loop.wandb_run_id) if self.main else None
        if self.trackers is not None:
            self.loop.wandb_run_id = self.trackers.wandb_run_id or ""
        self.t0 = time.time() - self.loop.wall_offset
        self.bar = tqdm(total=cfg.total_env_steps, initial=self.env_steps, desc=f"finetune {cfg.method}",
                        unit="step", disable=not (self.progress and self.main), mininterval=2.0)

    # ---- the loop ------------------------------------------------------------------------------------------------
    @property
    def env_steps(self) -> int:
        """Env steps of the whole fleet: every shard steps in lockstep."""
        return self.collector.stats.env_steps * self.world

    def learn(self) -> dict:
        """The loop, then the policies, cards and summary saved (and pushed) before streams and trackers close: a
        viewer or tracker that cannot be reached costs a bounded wait at the end, never the run's results."""
        with use_timer(self.timer):
            try:
                self.run_loop()
                return self.finish()
            except RuntimeError as err:  # under torchrun, a collective failing means a shard died or cannot be reached
                if self.world == 1:
                    raise
                from lerobot_dfx.rl.distributed import fleet_lost

                raise fleet_lost(self.ctx, err, self.env_steps, self.ckpt_dir) from err
            finally:
                self.close()

    def run_loop(self) -> None:
        cfg = self.cfg
        step = self.sequential_step if self.background is None else self.overlapped_step
        while True:
            steps = self.env_steps
            if steps >= self.loop.next_eval or steps >= cfg.total_env_steps:
                self.settle_learner()
                self.evaluate_and_checkpoint(steps)
                if steps >= cfg.total_env_steps:
                    return
            step()

    def sequential_step(self) -> None:
        """One env step of the fleet, then the updates its finished decisions owe."""
        with self.timer.phase("collect"):
            decisions, buffered, shards_without_rows = self.collect_step()
        if self.learning(decisions, buffered, shards_without_rows):
            with self.timer.phase("learn"):
                self.train(decisions)

    def learning(self, decisions: int, buffered: int, shards_without_rows: int) -> bool:
        """Whether the decisions just finished owe updates: once the buffer holds learning_starts rows and every
        shard has rows the learner can sample."""
        return bool(decisions) and buffered >= self.cfg.learning_starts and not shards_without_rows

    def overlapped_step(self) -> None:
        """One env step of the fleet with the learner's round beside it (rl/overlap.py): a due decision first waits
        for the running round, then the round owed so far starts, then the fleet steps."""
        with self.timer.phase("collect"):
            if self.collector.deciding():
                self.join_round()
                self.lag.append(int(self.loop.owed_updates))  # the updates this decision's actor has not had
            active = self.collector.decide_due()
            self.start_round()
            rows = self.collector.advance(active)
            self.bar.update(self.cfg.n_envs)
            if rows is not None:
                self.queued.append(rows)
            if not self.background.running:
                self.buffer_queued()

    def join_round(self) -> None:
        """Wait for the running round (part learner_wait), count its updates, and buffer the rows that waited."""
        with charge("learner_wait"):
            if self.background.join():
                self.loop.updates += self.running_steps
                self.loop.last.update(self.explorer_losses)
                self.running_steps, self.explorer_losses = 0, {}
        self.buffer_queued()

    def buffer_queued(self) -> None:
        """The rows that finished meanwhile into the buffer, in order, each step's owing its updates."""
        for rows in self.queued:
            decisions = self.buffer_rows(rows)
            if self.learning(decisions, len(self.buffer), int(self.no_sampleable_rows())):
                self.owe(decisions)
        self.queued = []

    def buffer_rows(self, rows: dict) -> int:
        """One env step's finished decisions into the buffer (ResFiT: as n-step rows); returns how many."""
        decisions = len(rows["reward"])
        if (rows := self.nstep.add(rows)) is not None:
            self.buffer.add(**rows)
        return decisions

    def no_sampleable_rows(self) -> bool:
        """Before the first update: whether no row can be sampled yet (once learning has started every shard has
        sampleable rows for good: no O(rows) count per env step after)."""
        return self.loop.updates == 0 and self.buffer.sampleable() == 0

    def start_round(self) -> None:
        """The whole updates owed so far as one round in the background (the baseline's models learn here)."""
        steps = int(self.loop.owed_updates)
        if steps == 0 or self.background.running:
            return
        self.loop.owed_updates -= steps
        self.running_steps = steps
        updates_done = self.loop.updates

        def round_() -> None:
            with self.timer.phase("learn"):
                self.loop.last = self.agent_round(steps, updates_done)

        self.background.start(round_)
        self.explorer_round(steps, self.explorer_losses)  # beside the round, in this thread (it observes here)

    def settle_learner(self) -> None:
        """Before an evaluation or a checkpoint: the running round joined, the waiting rows buffered and the
        updates they owe run, as the sequential loop would have (a no-op there)."""
        if self.background is None:
            return
        with self.timer.phase("collect"):
            self.join_round()
        with self.timer.phase("learn"):
            self.learn_owed()

    def collect_step(self) -> tuple[int, int, int]:
        """One env step of the fleet; the finished decisions' rows into the buffer. Returns the fleet's number of
        finished decisions, of buffered rows and of shards with no row the learner can sample yet before its first
        update (a row whose kept a' is not made cannot be), all summed over the shards: every shard takes the same
        updates."""
        rows = self.collector.step()
        self.bar.update(self.cfg.n_envs * self.world)
        decisions = 0 if rows is None else self.buffer_rows(rows)
        counts = (decisions, len(self.buffer), int(self.no_sampleable_rows()))
        if self.world > 1:
            totals = self.ctx.all_reduce_sum(torch.tensor(counts, dtype=torch.float64, device=self.ctx.device))
            counts = tuple(int(x) for x in totals)
        return counts

    def train(self, decisions: int) -> None:
        """`gradient_steps` updates per finished fleet decision round (fractional rounds owed to later steps), as
        one training call of the agent: DSRL-NA's `train_round` (its gradient steps, then the noise critic's
        distillation once, as the reference), ResFiT's updates one by one."""
        self.owe(decisions)
        self.learn_owed()

    def owe(self, decisions: int) -> None:
        self.loop.owed_updates += self.cfg.algorithm.gradient_steps * decisions / (self.cfg.n_envs * self.world)

    def learn_owed(self) -> None:
        """The whole updates owed, now, in this thread."""
        loop = self.loop
        steps = int(loop.owed_updates)
        if steps == 0:
            return
        loop.last = self.agent_round(steps, loop.updates)
        self.explorer_round(steps, loop.last)
        loop.updates += steps
        loop.owed_updates -= steps

    def agent_round(self, steps: int, updates_done: int) -> dict:
        """`steps` updates of the agent; returns the last update's losses."""
        algo_cfg = self.cfg.algorithm
        sample = lambda: sample_batch(self.buffer, self.offline, algo_cfg, self.generator)  # noqa: E731
        with torch_threads(self.learner_threads):
            if hasattr(self.agent, "train_round"):
                return self.agent.train_round(sample, self.base, self.generator, gradient_steps=steps,
                                              updates_done=updates_done)
            for _ in range(steps):
                last = self.agent.update(sample(), self.base, self.generator)
            return last

    def explorer_round(self, steps: int, losses: dict) -> None:
        """The baseline's models learn at the agent's pace (`steps` updates), their losses added to `losses`."""
        if self.explorer is None:
            return
        with torch_threads(self.learner_threads):
            for _ in range(steps):
                losses.update(self.explorer.update(self.streams["explorer"]))

    # ---- evaluation, checkpoints ---------------------------------------------------------------------------------
    def _make_eval_venv(self):
        """The evaluation vector env; with --eval_videos, wrapped to record its first episodes (rl/videos.py)."""
        from lerobot_dfx.envs import get_task, make_vector_env
        from lerobot_dfx.rl.videos import EpisodeVideoRecorder

        cfg = self.cfg
        venv = make_vector_env(cfg.task, cfg.eval_envs(), render_frames=cfg.eval_videos > 0, **cfg.env_kwargs)
        if not cfg.eval_videos:
            return venv
        return EpisodeVideoRecorder(venv, self.out / "videos", cfg.eval_videos, cfg.eval_episodes,
                                    fps=get_task(cfg.task).fps, task=cfg.task)

    def evaluate_and_checkpoint(self, steps: int) -> None:
        cfg = self.cfg
        if self.main:
            with self.timer.phase("eval"):
                self.evaluate(steps)
        self.loop.next_eval += cfg.eval_every
        if cfg.checkpoint_every and (steps >= self.loop.next_checkpoint or steps >= cfg.total_env_steps):
            while self.loop.next_checkpoint <= steps:
                self.loop.next_checkpoint += cfg.checkpoint_every
            with self.timer.phase("checkpoint"):
                self.checkpoint()

    def evaluate(self, steps: int) -> dict:
        """One evaluation per mode of cfg.eval_modes; the first mode's figures are the row's eval_success_rate."""
        cfg, per_mode, candidates = self.cfg, {}, []
        self.agent.eval()
        for mode, policy in self.policies.items():
            if cfg.eval_videos:  # the recorder writes this evaluation's videos here
                self.eval_venv.folder = self.out / "videos" / str(steps) / mode
            # Every evaluation of every method of a seed runs the same episodes: the same env seeds and the same
            # noise stream from its start (common random numbers: differences are the policies', not the draws').
            policy.generator.manual_seed(self.eval_noise_seed)
            ev = evaluate_policy(policy, self.eval_venv, cfg.eval_episodes, seed=SELECTION_EPISODES_SEED + cfg.seed,
                                 progress=f"eval {mode} at {steps}" if self.progress else None)
            per_mode.update({f"eval_{mode}_success_rate": ev["success_rate"], f"eval_{mode}_success_lo": ev["success_ci95"][0],
                        f"eval_{mode}_success_hi": ev["success_ci95"][1], f"eval_{mode}_return": ev["return_mean"],
                        f"eval_{mode}_env_faults": ev["env_faults"], f"eval_{mode}_return_std": ev["return_std"]})
            if mode in self.keeper.modes:
                candidates.append(candidate(steps, mode, ev, self.metric))
        self.agent.train()
        first = cfg.eval_modes[0]
        headline = {f"eval_{k}": per_mode[f"eval_{first}_{k}"]
                    for k in ("success_rate", "success_lo", "success_hi", "return", "env_faults")}
        wall = time.time() - self.t0
        row = {"env_steps": steps, "wall_s": round(wall, 1), **headline, "eval_episodes": cfg.eval_episodes, **per_mode,
               **self.collector.stats.snapshot(), **self.loop.last, "updates": self.loop.updates,
               **self.timer.snapshot(wall)}
        # How far the TD target's kept a' lag the actor, in refreshes (DSRL-NA's; ResFiT's stored a_base(s') do not
        # depend on the learner, so they have no lag to report).
        if self.collector.refresher is not None and self.agent.bootstrap_goes_stale:
            row["next_chunk_age"] = self.collector.refresher.mean_age()
            if self.buffer.next_chunk_updates:  # and in learner updates (refresh_max_age caps what the TD target uses)
                row["next_chunk_age_updates"] = self.collector.refresher.mean_age_updates()
        if self.background is not None:  # the policy lag of the decisions since the last evaluation, in updates
            row["learner_lag_updates"] = float(np.mean(self.lag)) if self.lag else 0.0
            self.lag = []
        row["env_steps"] = steps  # the collector's snapshot counts this shard's steps only
        self.keep_if_best(candidates)
        row["best_env_steps"] = self.keeper.best.env_steps
        self.metrics.write(row)
        self.stream.log_scalars(row)
        self.trackers.log(row)
        self.bar.set_postfix(eval_success=f"{row['eval_success_rate']:.2f}", **self.time_postfix(row))
        log.info("env steps %d: eval success %s", steps,
                 ", ".join(f"{m} {row[f'eval_{m}_success_rate']:.3f}" for m in cfg.eval_modes))
        return row

    def modes_to_keep(self) -> list[str]:
        """The modes a kept policy may act in: every evaluated mode under policy_mode=best, else the one asked."""
        return list(self.cfg.eval_modes) if self.cfg.policy_mode == "best" else [self.cfg.policy_mode]

    def keep_if_best(self, candidates) -> None:
        """Save the evaluated policy to best/ when it beats the kept one (rl/keeper.py)."""
        from lerobot_dfx.policies.finetuned import save_finetuned

        won = self.keeper.offer(candidates)
        if won is None:
            return
        with self.timer.phase("save"):
            save_finetuned(self.out / BEST_DIR, self.agent, self.policy_config(won.mode, "best", won), self.dims,
                           rows=[])
        log.info("best policy so far: %s mode at %d env steps (%.3f, lower 95%% bound %.3f), saved in %s",
                 won.mode, won.env_steps, won.score, won.lower, self.out / BEST_DIR)

    def policy_config(self, mode: str, which: str, kept, heldout: dict | None = None) -> dict:
        """run_config of a saved policy: how it acts, and which of the run's policies it is with its figures."""
        return {**self.run_config, "policy_mode_deployed": mode,
                "kept_policy": {"which": which, "mode": mode, "selection": asdict(kept) if kept else None,
                                "heldout": heldout}}

    @staticmethod
    def time_postfix(row: dict) -> dict:
        """The progress bar's shares of the wall time so far (LeRobot's trainers show data_s / updt_s)."""
        names = {"collect": "data", "learn": "updt", "eval": "eval"}
        return {f"{short}%": f"{100 * row.get(f'time_{phase}_frac', 0.0):.0f}" for phase, short in names.items()}

    def checkpoint(self) -> None:
        from lerobot_dfx.rl.checkpoint import learner_state, save_checkpoint

        self.loop.best, self.loop.time_s = self.keeper.state(), self.timer.totals()
        rows = self.metrics.rows if self.main else []
        state = learner_state(self.agent, self.explorer, self.buffer, self.nstep, self.collector, self.streams,
                              {**asdict(self.loop), "wall_offset": time.time() - self.t0}, rows)
        save_checkpoint(self.ckpt_dir, self.collector.stats.env_steps, state,
                        extra=self.write_pretrained_model if self.main else None)

    def write_pretrained_model(self, folder: Path) -> None:
        """The policy as it stands, in a checkpoint's pretrained_model/ (LeRobot's layout, lerobot-eval loads it)."""
        from lerobot_dfx.policies.finetuned import save_finetuned

        mode = self.deployed_mode()
        save_finetuned(folder / "pretrained_model", self.agent,
                       self.policy_config(mode, "checkpoint", candidate_of_row(self.metrics.rows[-1], mode,
                                                                              self.metric)),
                       self.dims, card=False)

    # ---- the end -------------------------------------------------------------------------------------------------
    def close(self) -> None:
        if self.background is not None and self.background.running:  # a run stopped by an error mid-round
            with contextlib.suppress(BaseException):
                self.background.join()
        self.bar.close()
        if self.metrics is not None:
            self.metrics.close()
        if self.trackers is not None:  # called from learn's `finally`: an exception in flight marks the W&B run failed
            self.trackers.close(failed=sys.exc_info()[0] is not None)
        self.stream.close()
        self.venv.close()
        if self.eval_venv is not None:
            self.eval_venv.close()

    def finish(self) -> dict:
        """Shard 0 saves the final policy (the run folder's root), evaluates it and the best one (best/) on episodes
        of their own, writes both cards and the summary, and pushes `push_policy`; the other shards wait for it."""
        if not self.main:
            self.ctx.barrier()  # the shared learner is the same on every shard
            return {"output_dir": str(self.out), "rank": self.ctx.rank, "env_steps": self.env_steps}
        final_mode, best = self.deployed_mode(), self.keeper.best
        final = candidate_of_row(self.metrics.rows[-1], final_mode, self.metric)
        with self.timer.phase("eval"):
            final_heldout = self.heldout_eval(final_mode, "final")
            same = (best.env_steps, best.mode) == (final.env_steps, final.mode)
            best_heldout = final_heldout if same else self.heldout_eval(best.mode, "best", self.out / BEST_DIR)
        with self.timer.phase("save"):
            self.save_policies(final, final_heldout, best, best_heldout)
        summary = self.summary(final_heldout, best_heldout)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        if self.world > 1:
            self.ctx.barrier()
        if self.cfg.push_to_hub:
            from lerobot_dfx.policies.finetuned import push_to_finetuned

            folder = self.out / BEST_DIR if self.cfg.push_policy == "best" else self.out
            summary["hub_url"] = push_to_finetuned(folder, self.cfg.repo_id, private=self.cfg.private)
            log.info("pushed the %s policy (%s) to %s", self.cfg.push_policy, folder, summary["hub_url"])
        return summary

    def save_policies(self, final, final_heldout, best, best_heldout) -> None:
        """The final policy at the run folder's root, the best one's card with its held-out figure in best/."""
        from lerobot_dfx.policies.finetuned import save_finetuned, write_card_of

        self.run_config["policy_mode_deployed"] = final.mode
        (self.out / "run_config.json").write_text(json.dumps(self.run_config, indent=2))
        save_finetuned(self.out, self.agent, self.policy_config(final.mode, "final", final, final_heldout), self.dims)
        write_card_of(self.out / BEST_DIR, self.policy_config(best.mode, "best", best, best_heldout),
                      rows=self.metrics.rows)

    def heldout_eval(self, mode: str, which: str, weights: Path | None = None) -> dict | None:
        """The policy (the agent as it is, or the weights of a saved policy folder) in `mode` on final_eval_episodes
        episodes other than the selection ones, with a noise stream of their own; None when final_eval_episodes=0."""
        from lerobot_dfx.policies.finetuned import FinetunedPolicy, load_agent_weights

        cfg = self.cfg
        if not cfg.final_eval_episodes:
            return None
        agent = self.agent if weights is None else load_agent_weights(self.agent, weights)
        policy = FinetunedPolicy(self.base, agent.eval(), seed=stream_seed(cfg.seed, "heldout_noise"), mode=mode)
        if cfg.eval_videos:
            self.eval_venv.expect(self.out / "videos" / "heldout" / which, cfg.final_eval_episodes)
        ev = evaluate_policy(policy, self.eval_venv, cfg.final_eval_episodes, seed=HELDOUT_EPISODES_SEED + cfg.seed,
                             progress=f"held-out eval of the {which} policy" if self.progress else None)
        self.agent.train()
        lo, hi = ev["success_ci95"]
        log.info("%s policy (%s) on %d held-out episodes: success %.3f (%.3f-%.3f), return %.3f", which, mode,
                 ev["episodes"], ev["success_rate"], lo, hi, ev["return_mean"])
        return {"episodes": ev["episodes"], "success_rate": ev["success_rate"], "success_lo": lo, "success_hi": hi,
                "return_mean": ev["return_mean"], "return_std": ev["return_std"]}

    def deployed_mode(self) -> str:
        """How the saved policy acts: cfg.policy_mode, or for 'best' the mode with the higher final evaluation
        (success, or return for tasks scored by return; ties go to the first of eval_modes)."""
        return deployed_mode_of_row(self.metrics.rows[-1], self.cfg.policy_mode, self.cfg.eval_modes, self.metric)

    def summary(self, final_heldout: dict | None = None, best_heldout: dict | None = None) -> dict:
        """summary.json: the curve's ends (the first eval mode, selection episodes), each kept policy with its own
        mode and figures, and where the run's time went."""
        cfg, rows = self.cfg, self.metrics.rows
        first, final = rows[0], rows[-1]
        wall = time.time() - self.t0
        final_mode = self.run_config["policy_mode_deployed"]
        policies = {"final": {"folder": ".", **policy_figures(candidate_of_row(final, final_mode, self.metric),
                                                              final_heldout)},
                    "best": {"folder": BEST_DIR, **policy_figures(self.keeper.best, best_heldout)}}
        return {"output_dir": str(self.out), "final_eval_success_rate": final["eval_success_rate"],
                "initial_eval_success_rate": first["eval_success_rate"],
                "final_eval_return": final["eval_return"], "initial_eval_return": first["eval_return"],
                "metric": self.metric, "env_steps": final["env_steps"],
                "updates": self.loop.updates, "wall_s": round(wall, 1), "preset": cfg.method,
                "algo": cfg.algo, "resumed_from": None if self.resumed is None else self.resumed[0] * self.world,
                "world_size": self.world, "policy_mode": final_mode, "policies": policies,
                "pushed_policy": cfg.push_policy if cfg.push_to_hub else None, "time": self.timer.snapshot(wall),
                "machine": machine_record(),
                **{f"final_eval_{m}_success_rate": final[f"eval_{m}_success_rate"] for m in cfg.eval_modes},
                **{f"initial_eval_{m}_success_rate": first[f"eval_{m}_success_rate"] for m in cfg.eval_modes}}


def policy_figures(kept, heldout: dict | None) -> dict:
    """A kept policy's summary entry: its mode and step, its selection figure, and its held-out one."""
    entry = {"mode": kept.mode, "env_steps": kept.env_steps, "selection": asdict(kept), "heldout": heldout}
    entry["success_rate"] = (heldout or {}).get("success_rate", kept.success_rate)
    entry["figure_from"] = "held-out episodes" if heldout else "selection episodes (biased upwards)"
    return entry
