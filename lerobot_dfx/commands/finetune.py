"""`lerobot-dfx finetune`: DSRL-NA (Algorithm 1) or ResFiT (Algorithm 2) finetuning of a frozen base with the
DF-ExpEnse fleet collector.

    repeat:
        every agent whose chunk ended decides: M candidates (p BC-SR), scored by the critic ensemble,
        fleet-normalized, argmax
        step the fleet one env step; finished decisions go to the replay buffer (ResFiT: as n-step rows, per agent)
        per finished fleet decision round: `gradient_steps` updates (DSRL-NA: Q^A TD, Q^W distillation, actor,
        temperature; ResFiT: critic TD, delayed residual actor), ResFiT's batches mixing demo rows in
        every `eval_every` env steps: evaluate the finetuned policy with exploration off

Exploration is used for collection only; evaluation runs the finetuned policy plain.
"""

from __future__ import annotations

import csv
import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from lerobot_dfx.agents.dsrl import DSRLConfig
from lerobot_dfx.agents.resfit import ResFiTConfig
from lerobot_dfx.commands.evaluate import PolicyRef, env_feature_shapes
from lerobot_dfx.commands.pretrain import BUILTIN_DATASET_ROOT, DatasetConfig
from lerobot_dfx.errors import CheckpointError, ConfigError
from lerobot_dfx.exploration.explorers import ExplorerConfig, make_explorer
from lerobot_dfx.rl.buffer import ReplayBuffer
from lerobot_dfx.rl.collector import ExplorationConfig, FleetCollector
from lerobot_dfx.rl.nstep import NStepAccumulator
from lerobot_dfx.utils import seed_everything
from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream, attach_collector

log = logging.getLogger(__name__)

BUILTIN_BASE = "outputs/bases/two_route"
ALGOS = ("dsrl", "resfit")

# Methods as presets of the exploration config (the paper's baselines and ablations).
PRESETS: dict[str, dict] = {
    "vanilla": dict(m=1, p=0),  # plain DSRL: one actor sample, executed
    "maxq": dict(m=3, p=0, alpha=0.0),
    "maxq_bcsr": dict(m=3, p=1, alpha=0.0),
    "dfexpense": dict(m=3, p=1, alpha=0.5, value="min", normalization="fleet"),
    "dfexpense_isolated": dict(m=3, p=1, alpha=0.5, normalization="agent"),
    "dfexpense_nobcsr": dict(m=3, p=0, alpha=0.5),
    "dfexpense_mean": dict(m=3, p=1, alpha=0.5, value="mean"),
    "dfexpense_sample": dict(m=3, p=1, alpha=0.5, selection="sample", temperature=1.0),
    # The other exploration baselines, choosing among DF-ExpEnse's candidates (M=3, p=1) with their own models.
    "e3b_state": dict(m=3, p=1, alpha=0.5, interest="e3b"),
    "e3b_image": dict(m=3, p=1, alpha=0.5, interest="e3b"),  # needs --explorer.encoder=<a frozen image encoder>
    "plan2explore": dict(m=3, p=1, interest="plan2explore"),
}


@dataclass
class ExplorationOverrides:
    """Fields left empty take the preset's value."""

    # Candidates per agent M (BC-SR ones included).
    m: int | None = None
    # BC-SR candidates p (the frozen base fed N(0, I)), 0 <= p <= M.
    p: int | None = None
    # Weight of the critic disagreement: e = v_bar + alpha * d_bar (0: Max-Q).
    alpha: float | None = None
    # 'min' or 'mean' over the K heads for v.
    value: str | None = None
    # 'fleet' (all N x M candidates), 'agent' (each agent's M) or 'none'.
    normalization: str | None = None
    # 'argmax' or 'sample' (softmax over e / temperature).
    selection: str | None = None
    # Softmax temperature of 'sample'.
    temperature: float | None = None
    # 'ensemble' (critic ensemble), 'e3b' or 'plan2explore'.
    interest: str | None = None


@dataclass
class FinetuneConfig:
    # The frozen base: a policy folder or Hub id. The built-in default is pretrained on the fly when missing.
    base: PolicyRef = field(default_factory=lambda: PolicyRef(path=BUILTIN_BASE))
    # Task to finetune on (see `lerobot_dfx.envs.TASKS`).
    task: str = "two_route"
    # Keyword arguments for the task's env, as JSON: e.g. '{"max_episode_steps": 100}', or for robosuite tasks
    # '{"terminate_on_success": false}' (the reference's episodes) or '{"cameras": ["agentview"]}'.
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # Exploration method: one of vanilla, maxq, maxq_bcsr, dfexpense, dfexpense_isolated, dfexpense_nobcsr,
    # dfexpense_mean, dfexpense_sample, and the baselines e3b_state, e3b_image, plan2explore.
    preset: str = "dfexpense"
    exploration: ExplorationOverrides = field(default_factory=ExplorationOverrides)
    # Models of the E3B and Plan2Explore baselines (explorer.encoder: 'state' or a frozen image encoder).
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)
    # Finetuning algorithm: 'dsrl' (DSRL-NA noise actor, hyperparameters in agent.*) or 'resfit' (residual actor,
    # hyperparameters in resfit.*).
    algo: str = "dsrl"
    # DSRL-NA hyperparameters (--algo=dsrl).
    agent: DSRLConfig = field(default_factory=DSRLConfig)
    # ResFiT hyperparameters (--algo=resfit).
    resfit: ResFiTConfig = field(default_factory=ResFiTConfig)
    # Demo dataset mixed into ResFiT's batches (resfit.offline_fraction of each batch); the built-in task's demos by
    # default (recorded when its base is pretrained).
    demos: DatasetConfig = field(default_factory=DatasetConfig)
    # Fleet size N (envs collecting in parallel).
    n_envs: int = 4
    # Online budget in env steps (summed over the fleet).
    total_env_steps: int = 24_000
    # Updates start once the buffer holds this many decisions.
    learning_starts: int = 256
    # Replay capacity in decisions (one row per agent decision).
    buffer_capacity: int = 1_000_000
    # Evaluate (exploration off) every this many env steps, over eval_episodes episodes on eval_n_envs envs.
    eval_every: int = 4_000
    # Episodes per evaluation (paper: 100).
    eval_episodes: int = 100
    # Parallel envs of the evaluation vector env.
    eval_n_envs: int = 10
    # DDIM / Euler inference steps of the frozen base during finetuning and its evals (paper: 8 for RoboMimic,
    # 5 for Gym); null keeps the checkpoint's. 4 is the CPU-sized default: the built-in base scores the same with
    # 4 as with 8 (0.450 vs 0.425 over 200 episodes) at half the cost.
    num_inference_steps: int | None = 4
    # Seed of the networks, the env resets, the candidate noises and the replay sampling.
    seed: int = 0
    # Run folder (default: outputs/finetune/<task>_<preset>_s<seed>).
    output_dir: str = ""
    # Replace an existing run folder (otherwise an existing folder is an error and is left untouched).
    overwrite: bool = False
    # Write a checkpoint (actor, critics, targets, optimizers, temperature, replay buffer, RNG states, counters) every
    # this many env steps, at the evaluation at or after it, and at the end; 0: never. Atomic: a crash leaves the
    # previous checkpoint intact (lerobot_dfx/rl/checkpoint.py).
    checkpoint_every: int = 4_000
    # Continue the run in output_dir from its latest checkpoint (the config must match the run's, except
    # total_env_steps, which may grow); without a checkpoint the run starts from scratch. Episodes in flight at
    # the checkpoint restart: envs cannot be checkpointed.
    resume: bool = False
    # Torch device of the base and the agent.
    device: str = "cpu"
    # Under torchrun (a distributed fleet, one shard of n_envs agents per process): processes per fleet-normalization
    # cluster, each cluster normalizing over its own agents only; 0: the whole fleet is one cluster. See
    # docs/distributed.md.
    cluster_size: int = 0
    # CPU threads for torch (0: torch's default). The networks are small, so one thread is faster than two:
    # intra-op parallelism costs more than it saves on kernels this size.
    torch_threads: int = 1
    # Stream the exploration (candidate scores, chosen candidates, paths, episodes, training curves) to Rerun:
    # --rerun.mode=spawn|connect|save (default off), see docs/rerun.md.
    rerun: RerunConfig = field(default_factory=RerunConfig)
    # Push the finetuned policy folder to the Hugging Face Hub at the end (create_repo + upload_folder), as repo_id;
    # the token comes from `hf auth login` or HF_TOKEN and is checked before training starts.
    push_to_hub: bool = False
    repo_id: str = ""
    # Create the Hub repository as private.
    private: bool = False

    def resolved_exploration(self) -> ExplorationConfig:
        if self.preset not in PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        values = dict(PRESETS[self.preset])
        values.update({f.name: getattr(self.exploration, f.name) for f in fields(self.exploration)
                       if getattr(self.exploration, f.name) is not None})
        return ExplorationConfig(**values)

    def validate(self) -> ExplorationConfig:
        from lerobot_dfx.envs import get_task

        get_task(self.task)
        try:
            exploration = self.resolved_exploration()  # ExplorationConfig validates itself
        except ValueError as err:
            raise ConfigError(str(err)) from err
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        if exploration.scored and self.algo_config().ensemble_size < 2:
            raise ConfigError(f"preset {self.preset!r} scores candidates with the ensemble: "
                              f"{'agent' if self.algo == 'dsrl' else 'resfit'}.ensemble_size must be >= 2")
        if exploration.interest != "ensemble" and (problems := self.explorer.validate()):
            raise ConfigError("; ".join(problems))
        if self.preset == "e3b_image" and self.explorer.encoder == "state":
            raise ConfigError("preset e3b_image scores with a frozen image encoder: pass --explorer.encoder="
                              "torchvision:<arch> --explorer.encoder_weights=<file.safetensors> or "
                              "--explorer.encoder=<package.module:factory> (and cameras in --env_kwargs)")
        if self.preset == "e3b_state" and self.explorer.encoder != "state":
            raise ConfigError(f"preset e3b_state learns its state encoder; for --explorer.encoder="
                              f"{self.explorer.encoder} use --preset=e3b_image")
        if self.algo == "resfit" and (problems := self.resfit.validate()):
            raise ConfigError("resfit: " + "; ".join(problems))
        if self.uses_demos() and self.demos.root == BUILTIN_DATASET_ROOT and self.task != "two_route":
            raise ConfigError(f"--algo=resfit mixes demos into its batches: pass --demos.root=<the {self.task} demo "
                              "LeRobotDataset> (and --demos.repo_id), or --resfit.offline_fraction=0 for online only")
        if self.push_to_hub and not self.repo_id:
            raise ConfigError("--push_to_hub=true needs --repo_id=<user or org>/<name>")
        if self.cluster_size < 0:
            raise ConfigError(f"cluster_size must be >= 0 (0: the whole fleet), got {self.cluster_size}")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0 (0: no checkpoints), got {self.checkpoint_every}")
        if self.resume and self.overwrite:
            raise ConfigError("--resume=true continues the run in output_dir, --overwrite=true replaces it: pass one")
        for name in ("n_envs", "total_env_steps", "eval_every", "eval_episodes", "eval_n_envs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.agent.gradient_steps < 0 or self.agent.noise_critic_steps < 0 or self.resfit.gradient_steps < 0:
            raise ConfigError("agent.gradient_steps, agent.noise_critic_steps and resfit.gradient_steps must be >= 0")
        return exploration

    def algo_config(self) -> DSRLConfig | ResFiTConfig:
        return self.agent if self.algo == "dsrl" else self.resfit

    def uses_demos(self) -> bool:
        return self.algo == "resfit" and self.resfit.offline_fraction > 0

    def run_dir(self) -> Path:
        algo = "" if self.algo == "dsrl" else f"{self.algo}_"
        return Path(self.output_dir or f"outputs/finetune/{self.task}_{algo}{self.preset}_s{self.seed}")


def ensure_builtin_base(cfg: FinetuneConfig) -> None:
    if cfg.base.path == BUILTIN_BASE and cfg.task == "two_route" and not Path(BUILTIN_BASE, "model.safetensors").is_file():
        from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain

        log.info("built-in base missing: pretraining it into %s (cached for later runs)", BUILTIN_BASE)
        pretrain(PretrainConfig(output_dir=BUILTIN_BASE, overwrite=True))


def base_reference(path: str, revision: str | None) -> dict:
    p = Path(path).expanduser()
    return {"path": str(p.resolve()) if p.is_dir() else path, "revision": revision}


class MetricsLog:
    """Metrics as JSONL (every row) and CSV (a fixed column set) in the run folder."""

    COLUMNS = ("env_steps", "wall_s", "eval_success_rate", "eval_success_lo", "eval_success_hi", "eval_return",
               "train_success_rate", "q_action_loss", "q_noise_loss", "actor_loss", "temperature", "entropy",
               "q_mean", "q_std_heads", "residual_abs", "bcsr_win_rate", "chosen_index_mean", "env_faults", "eval_env_faults",
               "e3b_dynamics_loss", "e3b_inverse_loss", "p2e_dynamics_loss", "updates")

    def __init__(self, directory: Path, rows: list[dict] | None = None):
        """rows: a resumed run's rows up to its checkpoint; the files are rewritten with them (later rows, written
        after the checkpoint by the run that crashed, are dropped: they are made again)."""
        self.jsonl = (directory / "metrics.jsonl").open("w")
        self.csv_file = (directory / "metrics.csv").open("w", newline="")
        self.csv = csv.DictWriter(self.csv_file, fieldnames=self.COLUMNS, extrasaction="ignore")
        self.csv.writeheader()
        self.rows: list[dict] = []
        for row in rows or []:
            self.write(row)

    def write(self, row: dict) -> None:
        self.rows.append(row)
        self.jsonl.write(json.dumps(row) + "\n")
        self.jsonl.flush()
        self.csv.writerow(row)
        self.csv_file.flush()

    def close(self):
        self.jsonl.close()
        self.csv_file.close()


def evaluate_policy(policy, venv, episodes: int, seed: int) -> dict:
    """Exploration off: the finetuned policy as it would be deployed, on a vector env kept across evaluations."""
    from lerobot_dfx.rl.rollout import run_episodes, summarize

    return summarize(run_episodes(policy, venv, episodes, seed=seed, obs_keys=tuple(policy.base.observation_keys)))


def load_demo_replay(cfg: FinetuneConfig, base):
    """The demo dataset as n-step rows for ResFiT's offline half of each batch."""
    from lerobot_dfx.datasets.lerobot_dataset import check_dataset_fits_base, load_dataset
    from lerobot_dfx.rl.offline import demo_replay

    dataset = load_dataset(cfg.demos.repo_id, cfg.demos.root)
    check_dataset_fits_base(dataset, base, "demo dataset (--demos.root)")
    replay = demo_replay(dataset, base, cfg.resfit.n_step, cfg.resfit.gamma)
    log.info("offline demo rows: %d (%s)", len(replay), cfg.demos.root)
    return replay


def sample_batch(online: ReplayBuffer, offline: ReplayBuffer | None, algo_cfg, generator) -> dict:
    """A training batch: all online, or offline_fraction of it from the demo rows (ResFiT's mixing)."""
    size = algo_cfg.batch_size
    if offline is None:
        return online.sample(size, generator)
    n_off = round(size * algo_cfg.offline_fraction)
    on, off = online.sample(size - n_off, generator), offline.sample(n_off, generator)
    return {k: torch.cat([on[k], off[k]]) for k in on}


def checkpoint_dir(out: Path, ctx) -> Path:
    """Each shard of a distributed fleet checkpoints its own replay buffer and RNGs (the learner is the same)."""
    return out if ctx.world_size == 1 else out / "shards" / f"rank{ctx.rank}"


# Fields a resumed run may change: budgets and where results go, not what is learned or how.
RESUMABLE_CHANGES = ("resume", "overwrite", "total_env_steps", "checkpoint_every", "rerun", "push_to_hub", "repo_id",
                     "private")


@dataclass
class LoopState:
    """The training loop's counters (checkpointed with the learner)."""

    updates: int = 0
    owed_updates: float = 0.0  # fractional gradient steps owed to finished decisions
    next_eval: int = 0
    next_checkpoint: int = 0
    wall_offset: float = 0.0  # seconds spent by the run before it was resumed
    last: dict = field(default_factory=dict)  # the latest update's losses


def prepare_run_dir(cfg: FinetuneConfig, out: Path, ckpt_dir: Path) -> bool:
    """Check the run folder (rank 0 of a distributed fleet); True when an old run there is to be replaced. The
    caller deletes it only once the new run's base, envs and data have loaded: a bad new run keeps the old one."""
    from lerobot_dfx.rl.checkpoint import has_checkpoint

    if cfg.resume and out.is_dir():
        if has_checkpoint(ckpt_dir):
            saved = json.loads((out / "run_config.json").read_text()).get("finetune_config", {})
            now = asdict(cfg)
            changed = sorted(k for k in now if k not in RESUMABLE_CHANGES and json.loads(json.dumps(now[k])) != saved.get(k))
            if changed:
                raise ConfigError(f"--resume: {', '.join(changed)} differ from the run in {out} (only "
                                  f"{', '.join(RESUMABLE_CHANGES[2:])} may change); pass the run's own config")
            return False
        log.info("--resume: no checkpoint in %s, starting the run from scratch", out)
        return True
    if out.exists() and any(out.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(f"{out} already exists; pass --overwrite=true to replace it, --resume=true to continue "
                              "it from its last checkpoint, or choose another --output_dir")
        return True
    return False


def agreed(ctx, ok: bool, what: str) -> None:
    """Every shard learns whether all shards passed a check, so none waits for a shard that gave up."""
    flags = ctx.all_reduce_sum(torch.tensor([float(ok)], dtype=torch.float64))
    if ok and int(flags.item()) < ctx.world_size:
        raise ConfigError(f"rank {ctx.rank}: another shard failed {what}; see rank 0's error")


def stop_cleanly_on_sigterm(ctx) -> None:
    """torchrun stops the surviving shards with SIGTERM when one dies: say so, instead of dying silently."""
    import signal

    from lerobot_dfx.rl.distributed import FleetError

    def handler(signum, frame):
        raise FleetError(f"rank {ctx.rank} of {ctx.world_size} was stopped by its launcher (SIGTERM), as torchrun does "
                         "when another shard died (its 'Root Cause' names it); rerun the same command with "
                         "--resume=true to continue from the last checkpoints (torchrun --max-restarts=N does this)")

    signal.signal(signal.SIGTERM, handler)


def fleet_lost(ctx, err: Exception, steps: int, ckpt_dir: Path) -> Exception:
    """The error a shard raises when a collective fails: another shard died (or the network went)."""
    from lerobot_dfx.rl.checkpoint import has_checkpoint
    from lerobot_dfx.rl.distributed import FleetError

    where = f"its checkpoints are in {ckpt_dir / 'checkpoints'}" if has_checkpoint(ckpt_dir) else "it has no checkpoint yet"
    return FleetError(f"rank {ctx.rank} of {ctx.world_size} lost the fleet at {steps} env steps (another shard died "
                      f"or cannot be reached: {err}); {where}: rerun the same command with --resume=true "
                      "(torchrun --max-restarts=N does this itself)")


def learner_state(agent, explorer, buffer, nstep, collector, policy, generator, loop: LoopState, rows, wall) -> dict:
    """Everything a resumed run needs to continue learning exactly where this one stood (see LoopState)."""
    from lerobot_dfx.rl.checkpoint import agent_state, generator_state, rng_state

    return {
        "agent": agent_state(agent),
        "explorer": None if explorer is None else {**agent_state(explorer), "memory": explorer.memory.state_dict()},
        "buffer": buffer.state_dict(),
        "nstep_pending": [dict(row) for queue in nstep.pending for row in queue],
        "generators": {"update": generator_state(generator), "collector": generator_state(collector.generator),
                       "policy": generator_state(policy.generator)},
        "rng": rng_state(),
        "stats": asdict(collector.stats),
        "loop": {**asdict(loop), "wall_offset": wall},
        "metrics_rows": list(rows),
    }


def restore_learner(state, agent, explorer, buffer, collector, policy, generator) -> LoopState:
    """Load `learner_state` back. N-step windows that were pending enter the buffer as cut windows (fewer than n
    decisions, bootstrapping from their last next_obs): their episodes do not continue after a resume."""
    from lerobot_dfx.rl.checkpoint import load_agent_state, load_buffer_state, set_generator_state, set_rng_state
    from lerobot_dfx.rl.collector import CollectorStats

    load_agent_state(agent, state["agent"])
    if explorer is not None:
        load_agent_state(explorer, state["explorer"])
        explorer.memory.load_state_dict(state["explorer"]["memory"])
    load_buffer_state(buffer, state["buffer"])
    if state["nstep_pending"]:
        pending = state["nstep_pending"]
        buffer.add(**{k: torch.stack([torch.as_tensor(r[k]) for r in pending]) for k in pending[0] if k != "agent"})
    set_generator_state(generator, state["generators"]["update"])
    set_generator_state(collector.generator, state["generators"]["collector"])
    set_generator_state(policy.generator, state["generators"]["policy"])
    set_rng_state(state["rng"])
    collector.stats = CollectorStats(**state["stats"])
    return LoopState(**state["loop"])


def finetune(cfg: FinetuneConfig, progress: bool = True) -> dict:
    exploration = cfg.validate()
    if cfg.push_to_hub:  # fail now, not after training, when there is no token
        from lerobot_dfx.hub.push import resolve_token

        resolve_token()
    cfg.rerun.validate()
    from lerobot_dfx.rl.checkpoint import load_latest_checkpoint
    from lerobot_dfx.rl.distributed import DistributedContext

    try:  # a single process unless launched by torchrun (WORLD_SIZE > 1)
        ctx = DistributedContext.from_env(device=cfg.device, cluster_size=cfg.cluster_size or None)
    except ValueError as err:
        raise ConfigError(f"cluster_size: {err}") from err
    if ctx.world_size > 1:
        stop_cleanly_on_sigterm(ctx)
    if ctx.world_size > 1 and exploration.interest != "ensemble":
        raise ConfigError(f"preset {cfg.preset!r} (a baseline with its own models) runs in one process only")
    out = cfg.run_dir()
    ckpt_dir = checkpoint_dir(out, ctx)
    error, replace = None, False
    if ctx.is_main:
        try:
            replace = prepare_run_dir(cfg, out, ckpt_dir)
            ensure_builtin_base(cfg)
        except ConfigError as err:
            error = err
    agreed(ctx, error is None, "the run folder checks")
    if error is not None:
        raise error
    if ctx.world_size > 1:  # rank 0 decided for the whole fleet whether the old run is replaced
        replace = bool(ctx.all_reduce_sum(torch.tensor([float(replace)], dtype=torch.float64)).item())
    resumed = load_latest_checkpoint(ckpt_dir) if cfg.resume and not replace else None
    if resumed is not None and resumed[0] * ctx.world_size > cfg.total_env_steps:
        raise ConfigError(f"--resume: the checkpoint is at {resumed[0] * ctx.world_size} env steps, past total_env_steps="
                          f"{cfg.total_env_steps}")
    if ctx.world_size > 1:  # every shard must resume from the same point, or the shared learner would diverge
        steps = ctx.all_reduce_sum(torch.tensor([resumed[0] if resumed else -1.0, 1.0], dtype=torch.float64))
        if steps[0].item() != (resumed[0] if resumed else -1.0) * ctx.world_size:
            raise CheckpointError(f"rank {ctx.rank}: the shards' latest checkpoints differ (this one: "
                                  f"{resumed[0] if resumed else None}); remove the newer ones under {out}/shards")
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    seed_everything(cfg.seed)  # the same on every shard: one learner, initialized alike
    shard_seed = cfg.seed + 1000 * ctx.rank  # each shard's own envs, candidate noises and replay sampling

    from lerobot_dfx.envs import get_task, make_vector_env
    from lerobot_dfx.policies.finetuned import FinetunedPolicy, agent_dims, make_agent, save_finetuned
    from lerobot_dfx.policies.frozen_base import FrozenBase
    from lerobot_dfx.rl.checkpoint import save_checkpoint

    base = FrozenBase.from_pretrained(cfg.base.path, num_inference_steps=cfg.num_inference_steps, device=cfg.device,
                                      revision=cfg.base.revision)
    venv = make_vector_env(cfg.task, cfg.n_envs, **cfg.env_kwargs)
    # Made once: heavy envs (robosuite) cost seconds to create in every subprocess.
    eval_venv = make_vector_env(cfg.task, cfg.eval_n_envs, **cfg.env_kwargs) if ctx.is_main else None
    base.check_compatible(*env_feature_shapes(venv))
    dims = agent_dims(base)
    agent = make_agent(cfg.algo, dims, cfg.algo_config())
    algo_cfg = cfg.algo_config()
    buffer = ReplayBuffer(cfg.buffer_capacity, dims["obs_dim"], dims["noise_shape"][0] * dims["noise_shape"][1],
                          dims["chunk_dim"])
    # DSRL-NA learns from one-step rows; ResFiT from n-step rows built per agent.
    nstep = NStepAccumulator(cfg.resfit.n_step if cfg.algo == "resfit" else 1, algo_cfg.gamma, cfg.n_envs)
    offline = load_demo_replay(cfg, base) if cfg.uses_demos() else None
    if replace and ctx.is_main:  # the new run's inputs all loaded: only now is the old run in its folder replaced
        shutil.rmtree(out)
    explorer = make_explorer(exploration.interest, cfg.explorer, dims, cfg.n_envs, venv.single_observation_space)
    if ctx.world_size > 1:  # synchronous data-parallel learning: one agent, averaged gradients (docs/distributed.md)
        from lerobot_dfx.rl.distributed import broadcast_module_, synchronize_optimizer_

        broadcast_module_(agent, ctx)
        for optimizer in (v for v in vars(agent).values() if isinstance(v, torch.optim.Optimizer)):
            synchronize_optimizer_(optimizer, ctx)
    collector = FleetCollector(venv, base, agent, exploration, seed=shard_seed, explorer=explorer, ctx=ctx)
    policy = FinetunedPolicy(base, agent, seed=cfg.seed)
    generator = torch.Generator().manual_seed(shard_seed + 1)
    loop, rows_so_far = LoopState(next_checkpoint=cfg.checkpoint_every), []
    if resumed is not None:
        step, state = resumed
        loop, rows_so_far = restore_learner(state, agent, explorer, buffer, collector, policy, generator), state["metrics_rows"]
        log.info("resumed %s at %d env steps (%d replay rows, %d updates)", out, step * ctx.world_size, len(buffer),
                 loop.updates)
    # A resumed run starts new episodes (envs cannot be checkpointed), seeded by where it resumed.
    collector.reset(seed=None if resumed is None else shard_seed + collector.stats.env_steps)
    if resumed is not None and explorer is not None:
        explorer.end_episodes(np.arange(cfg.n_envs))  # E3B's episodic memory belongs to the episodes that ended
    main = ctx.is_main  # shard 0 evaluates, logs, streams and saves; every shard checkpoints its own state
    stream = RerunStream(cfg.rerun if main else RerunConfig(), run_dir=out, task=cfg.task, env_kwargs=cfg.env_kwargs, n_agents=cfg.n_envs,
                         cameras=tuple(cfg.env_kwargs.get("cameras", ())), recording_name=out.name)
    attach_collector(stream, collector)

    out.mkdir(parents=True, exist_ok=True)
    run_config = {**asdict(cfg), "base": base_reference(cfg.base.path, cfg.base.revision),
                  "exploration_resolved": asdict(exploration), "num_inference_steps": base.num_inference_steps,
                  "offline_rows": len(offline) if offline is not None else 0, "world_size": ctx.world_size,
                  "finetune_config": asdict(cfg)}  # as given, for --resume to check against
    if main:
        (out / "run_config.json").write_text(json.dumps(run_config, indent=2))
    metrics = MetricsLog(out, rows_so_far) if main else None
    t0 = time.time() - loop.wall_offset
    world = ctx.world_size  # env steps and decisions below count the whole fleet: every shard steps in lockstep

    def checkpoint() -> None:
        rows_now = metrics.rows if main else []
        state = learner_state(agent, explorer, buffer, nstep, collector, policy, generator, loop, rows_now,
                              time.time() - t0)
        save_checkpoint(ckpt_dir, collector.stats.env_steps, state)

    bar = tqdm(total=cfg.total_env_steps, initial=collector.stats.env_steps * world, desc=f"finetune {cfg.preset}",
               unit="step", disable=not (progress and main), mininterval=2.0)
    try:
        while True:
            steps = collector.stats.env_steps * world
            if steps >= loop.next_eval or steps >= cfg.total_env_steps:
                if main:
                    agent.eval()
                    ev = evaluate_policy(policy, eval_venv, cfg.eval_episodes, seed=10_000 + cfg.seed)
                    agent.train()
                    row = {"env_steps": steps, "wall_s": round(time.time() - t0, 1),
                           "eval_success_rate": ev["success_rate"], "eval_success_lo": ev["success_ci95"][0],
                           "eval_success_hi": ev["success_ci95"][1], "eval_return": ev["return_mean"],
                           "eval_env_faults": ev["env_faults"], **collector.stats.snapshot(), **loop.last,
                           "updates": loop.updates, "env_steps": steps}
                    metrics.write(row)
                    stream.log_scalars(row)
                    bar.set_postfix(eval_success=f"{ev['success_rate']:.2f}")
                    log.info("env steps %d: eval success %.3f", steps, ev["success_rate"])
                loop.next_eval += cfg.eval_every
                if cfg.checkpoint_every and (steps >= loop.next_checkpoint or steps >= cfg.total_env_steps):
                    while loop.next_checkpoint <= steps:
                        loop.next_checkpoint += cfg.checkpoint_every
                    checkpoint()
                if steps >= cfg.total_env_steps:
                    break
            rows = collector.step()
            bar.update(cfg.n_envs * world)
            decisions = 0 if rows is None else len(rows["reward"])
            if rows is not None and (rows := nstep.add(rows)) is not None:
                buffer.add(**rows)
            buffered = len(buffer)
            if world > 1:  # the fleet's totals: every shard must take the same number of (synchronized) updates
                totals = ctx.all_reduce_sum(torch.tensor([decisions, buffered], dtype=torch.float64))
                decisions, buffered = (int(x) for x in totals)
            if decisions == 0:
                continue
            if buffered >= cfg.learning_starts:
                loop.owed_updates += algo_cfg.gradient_steps * decisions / (cfg.n_envs * world)
                while loop.owed_updates >= 1:
                    loop.last = agent.update(sample_batch(buffer, offline, algo_cfg, generator), base, generator)
                    if explorer is not None:  # the baseline's models learn at the agent's pace
                        loop.last.update(explorer.update(generator))
                    loop.updates += 1
                    loop.owed_updates -= 1
    except RuntimeError as err:  # under torchrun, a collective failing means a shard died or cannot be reached
        if world == 1:
            raise
        raise fleet_lost(ctx, err, collector.stats.env_steps * world, ckpt_dir) from err
    finally:
        bar.close()
        if metrics is not None:
            metrics.close()
        stream.close()
        venv.close()
        if eval_venv is not None:
            eval_venv.close()
    if not main:
        ctx.barrier()  # rank 0 saves the policy; the shared learner is the same on every shard
        return {"output_dir": str(out), "rank": ctx.rank, "env_steps": collector.stats.env_steps * world}
    save_finetuned(out, agent, run_config, dims)
    final = metrics.rows[-1]
    summary = {"output_dir": str(out), "final_eval_success_rate": final["eval_success_rate"],
               "initial_eval_success_rate": metrics.rows[0]["eval_success_rate"],
               "final_eval_return": final["eval_return"], "initial_eval_return": metrics.rows[0]["eval_return"],
               "metric": get_task(cfg.task).metric, "env_steps": final["env_steps"],
               "updates": loop.updates, "wall_s": round(time.time() - t0, 1), "preset": cfg.preset, "algo": cfg.algo,
               "resumed_from": None if resumed is None else resumed[0] * world, "world_size": world}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if world > 1:
        ctx.barrier()
    if cfg.push_to_hub:
        from lerobot_dfx.policies.finetuned import push_to_finetuned

        summary["hub_url"] = push_to_finetuned(out, cfg.repo_id, private=cfg.private)
        log.info("pushed %s to %s", out, summary["hub_url"])
    return summary
