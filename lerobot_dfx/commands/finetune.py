"""`lerobot-dfx finetune`: DSRL-NA (Algorithm 1) or ResFiT (Algorithm 2) finetuning of a frozen base with the
DF-ExpEnse fleet collector.

This module is the command: its config (checked field by field when it is made), the run folder (replaced only
once the new run's inputs have loaded; resumed from its checkpoints), the distributed fleet's agreement on both,
then `lerobot_dfx.rl.trainer.Trainer` runs the collect / train loop.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from lerobot_dfx.agents.config import AlgorithmConfig
from lerobot_dfx.agents.dsrl import DSRLConfig
from lerobot_dfx.agents.resfit import ResFiTConfig
from lerobot_dfx.config_types import BUILTIN_BASE, BUILTIN_DATASET_ROOT, POLICY_MODES, DatasetConfig, PolicyRef
from lerobot_dfx.errors import CheckpointError, ConfigError
from lerobot_dfx.exploration.config import DFExpEnseConfig, ExplorationConfig, make_exploration, methods
from lerobot_dfx.exploration.explorers import ExplorerConfig
from lerobot_dfx.rl.tracking import TensorBoardConfig, WandBConfig
from lerobot_dfx.utils import seed_everything
from lerobot_dfx.validation import FieldError, at_least, one_of, output_folder, require
from lerobot_dfx.viz.rerun_stream import RerunConfig

log = logging.getLogger(__name__)
EVAL_ENVS_IN_PROCESS = 100  # eval_n_envs=0: one env per episode up to this many for in-process tasks
EVAL_ENVS_SUBPROCESS = 10  # ... and this many for tasks whose envs run in subprocesses

@dataclass
class FinetuneConfig:
    # The frozen base: a policy folder or Hub id. The built-in default is pretrained on the fly when missing.
    base: PolicyRef = field(default_factory=lambda: PolicyRef(path=BUILTIN_BASE))
    # Task to finetune on (see `lerobot_dfx.envs.TASKS`).
    task: str = "two_route"
    # Keyword arguments for the task's env, as JSON: e.g. '{"max_episode_steps": 100}', or for robosuite tasks
    # '{"terminate_on_success": false}' (the reference's episodes) or '{"cameras": ["agentview"]}'.
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # Exploration method, a registered type with the method's defaults, any field overridable:
    # --exploration.type=dfexpense (default) | vanilla | maxq | maxq_bcsr | dfexpense_isolated | dfexpense_nobcsr |
    # dfexpense_mean | dfexpense_sample | e3b_state | e3b_image | plan2explore, then e.g. --exploration.alpha=1.0
    # (see lerobot_dfx/exploration/config.py).
    exploration: ExplorationConfig = field(default_factory=DFExpEnseConfig)
    # Short alias of --exploration.type (e.g. --preset=maxq); empty: the exploration's own type.
    preset: str = ""
    # Models of the E3B and Plan2Explore baselines (explorer.encoder: 'state' or a frozen image encoder).
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)
    # Finetuning algorithm and its hyperparameters: --algorithm.type=dsrl (DSRL-NA noise actor, default) or
    # resfit (residual actor), then --algorithm.<field>=... (see lerobot_dfx/agents/dsrl.py, resfit.py).
    algorithm: AlgorithmConfig = field(default_factory=DSRLConfig)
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
    # Parallel envs of the evaluation vector env; 0 (the default): one env per episode, up to 100, for tasks that run
    # in-process (their episodes then start together and share every base call: 6.3x faster on the built-in task
    # than 10 envs, scripts/bench_eval.py, whose episodes drift apart so that nearly every env step makes a small base call), 10 for tasks
    # that run in subprocesses (robosuite). See `eval_envs`.
    eval_n_envs: int = 0
    # How each evaluation runs the finetuned policy (exploration off), one evaluation per mode: 'stochastic' (DSRL:
    # a sample of the noise actor, the DSRL reference's metric; ResFiT: the residual with its exploration noise)
    # and/or 'deterministic' (DSRL: w = b tanh(mu(s)); ResFiT: the residual alone, the ResFiT reference's). The
    # first mode is the one reported as eval_success_rate; every mode gets its own eval_<mode>_* columns.
    eval_modes: list[str] = field(default_factory=lambda: ["stochastic", "deterministic"])
    # Write the first this many episodes of each evaluation as mp4 files, <run>/videos/<env_steps>/<mode>/
    # episode_000_success.mp4 (tasks whose env renders a camera, as `lerobot-dfx eval --videos`); 0: none.
    eval_videos: int = 0
    # How the saved LeRobot policy acts: 'best' (the mode with the higher final evaluation, ties to the first of
    # eval_modes), 'stochastic' or 'deterministic'. `lerobot-dfx eval --policy_mode=` can run the other.
    policy_mode: str = "best"
    # Episodes on which the run's kept policies (the final one and the best one, best/) are evaluated once more at
    # the end, other than the evaluations' episodes that chose them: their figures in the summary, the cards and
    # the hub push (lerobot_dfx/rl/keeper.py). null: as many as eval_episodes; 0: none (the figures are then the
    # choosing evaluations', biased upwards).
    final_eval_episodes: int | None = None
    # Which kept policy --push_to_hub uploads: 'best' (best/) or 'final' (the run folder's root).
    push_policy: str = "best"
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
    # Keep the fleet in step: an agent whose episode ended mid-chunk starts its next episode and waits, not stepped,
    # until the other agents' chunks end, so the whole fleet decides together (the DSRL reference's chunk-level
    # vector env): one base call per fleet decision and fleet normalization over all N x M candidates. false: each
    # agent decides when its own chunk ends (lerobot_dfx/rl/collector.py). The env steps count the fleet's slots,
    # held ones included (held_fraction in the metrics).
    fleet_in_step: bool = True
    # Under torchrun (a distributed fleet, one shard of n_envs agents per process): processes per fleet-normalization
    # cluster, each cluster normalizing over its own agents only; 0: the whole fleet is one cluster. See
    # docs/distributed.md.
    cluster_size: int = 0
    # CPU threads for torch (0: torch's default). The collection's and evaluation's base calls are small, so one
    # thread is faster than two there: intra-op parallelism costs more than it saves on kernels this size.
    torch_threads: int = 1
    # CPU threads for torch during the learner's updates (0: OMP_NUM_THREADS where it is set, as lerobot-dfx sweep
    # and torchrun set it for parallel runs, else 2, or 1 on a one-core machine). Two threads took the main job's
    # loop from 214 to 198 s on a 2-core machine (docs/learner.md), but the float rounding, and so the curve,
    # differs from one thread's, on which the defaults were measured: one thread by default.
    learner_threads: int = 1
    # Run the learner's rounds in a thread beside the fleet's env steps, so that on a 2-core machine the envs'
    # subprocesses step while the learner computes (lerobot_dfx/rl/overlap.py): a decision then sees the actor of
    # one round earlier, and rows finished meanwhile enter the buffer at the next decision. One process only, with
    # learner_threads = torch_threads; it pays where envs step in subprocesses (robosuite), not on the built-in task.
    overlap_learning: bool = False
    # Sample the frozen base through torch.compile instead of the traced U-Net: on a GPU (--device=cuda) its calls
    # become CUDA graphs (mode reduce-overhead), batches padded to a few sizes; falls back to the eager U-Net where
    # compiling fails (lerobot_dfx/policies/compiled_base.py). Not for the CPU: inductor made the U-Net slower there.
    compile_base: bool = False
    # Stream the exploration (candidate scores, chosen candidates, paths, episodes, training curves) to Rerun:
    # --rerun.mode=spawn|connect|save (default off), see docs/rerun.md.
    rerun: RerunConfig = field(default_factory=RerunConfig)
    # Log every metrics row (and, to W&B, the run config) to Weights & Biases, LeRobot's fields: --wandb.enable=true
    # --wandb.project= --wandb.entity= --wandb.mode=online|offline|disabled --wandb.run_id= --wandb.notes=; and/or
    # to TensorBoard event files: --tensorboard.enable=true (in <run>/tensorboard). See lerobot_dfx/rl/tracking.py.
    wandb: WandBConfig = field(default_factory=WandBConfig)
    tensorboard: TensorBoardConfig = field(default_factory=TensorBoardConfig)
    # Push the finetuned policy folder to the Hugging Face Hub at the end (create_repo + upload_folder), as repo_id;
    # the token comes from `hf auth login` or HF_TOKEN and is checked before training starts.
    push_to_hub: bool = False
    repo_id: str = ""
    # Create the Hub repository as private.
    private: bool = False

    def __post_init__(self):
        self._resolve_preset()
        for name in ("n_envs", "total_env_steps", "eval_every", "eval_episodes", "buffer_capacity"):
            at_least(self, name, 1)
        for name in ("learning_starts", "seed", "checkpoint_every", "cluster_size", "torch_threads", "learner_threads",
                     "eval_n_envs"):
            at_least(self, name, 0)
        at_least(self, "num_inference_steps", 1, none_ok=True)
        require(self, "eval_modes", bool(self.eval_modes) and set(self.eval_modes) <= set(POLICY_MODES)
                and len(set(self.eval_modes)) == len(self.eval_modes), f"a non-empty list of distinct {POLICY_MODES}")
        one_of(self, "policy_mode", ("best", *POLICY_MODES))
        require(self, "policy_mode", self.policy_mode == "best" or self.policy_mode in self.eval_modes,
                f"'best' or one of eval_modes {self.eval_modes}: a kept policy is chosen by its evaluations")
        at_least(self, "final_eval_episodes", 0, none_ok=True)
        require(self, "overlap_learning", not (self.overlap_learning and self.compile_base),
                "false with --compile_base=true (a compiled base's CUDA graphs are not shared across threads)")
        if self.final_eval_episodes is None:
            self.final_eval_episodes = self.eval_episodes
        one_of(self, "push_policy", ("best", "final"))
        at_least(self, "eval_videos", 0)
        require(self, "eval_videos", self.eval_videos <= self.eval_episodes,
                f"at most eval_episodes ({self.eval_episodes})")
        from lerobot_dfx.envs import get_task

        get_task(self.task)
        self._check_combinations()
        output_folder(self, "output_dir", self.run_dir())  # the default one too

    def _resolve_preset(self) -> None:
        """--preset=X is --exploration.type=X; with other --exploration.* fields, name the type itself."""
        if self.preset and self.preset not in methods():
            raise FieldError("preset", self.preset, "one of " + ", ".join(repr(m) for m in methods()))
        if not self.preset or self.preset == self.exploration.type:
            self.preset = self.exploration.type
            return
        if self.exploration != DFExpEnseConfig():
            raise ConfigError(f"--preset={self.preset} and --exploration (type {self.exploration.type}, "
                              f"{asdict(self.exploration)}) name different methods: pass --exploration.type="
                              f"{self.preset} with its --exploration.<field> overrides instead")
        self.exploration = make_exploration(self.preset)

    def _check_combinations(self) -> None:
        exploration, method = self.exploration, self.method
        if exploration.scored and self.algorithm.ensemble_size < 2:
            raise FieldError("algorithm.ensemble_size", self.algorithm.ensemble_size,
                             f">= 2: exploration {method!r} scores candidates with the ensemble")
        if method == "e3b_image" and self.explorer.encoder == "state":
            raise ConfigError("exploration e3b_image scores with a frozen image encoder: pass --explorer.encoder="
                              "torchvision:<arch> --explorer.encoder_weights=<file.safetensors> or "
                              "--explorer.encoder=<package.module:factory> (and cameras in --env_kwargs)")
        if method == "e3b_state" and self.explorer.encoder != "state":
            raise ConfigError(f"exploration e3b_state learns its state encoder; for --explorer.encoder="
                              f"{self.explorer.encoder} use --exploration.type=e3b_image")
        if self.uses_demos() and self.demos.root == BUILTIN_DATASET_ROOT and self.task != "two_route":
            raise ConfigError(f"--algorithm.type=resfit mixes demos into its batches: pass --demos.root=<the {self.task}"
                              " demo LeRobotDataset> (and --demos.repo_id), or --algorithm.offline_fraction=0")
        if self.push_to_hub and not self.repo_id:
            raise ConfigError("--push_to_hub=true needs --repo_id=<user or org>/<name>")
        if self.resume and self.overwrite:
            raise ConfigError("--resume=true continues the run in output_dir, --overwrite=true replaces it: pass one")

    @property
    def method(self) -> str:
        """The exploration method's name (a registered type, or 'custom')."""
        return self.exploration.type

    @property
    def algo(self) -> str:
        return self.algorithm.type

    def uses_demos(self) -> bool:
        return isinstance(self.algorithm, ResFiTConfig) and self.algorithm.offline_fraction > 0

    def eval_envs(self) -> int:
        """The evaluation's parallel envs: eval_n_envs, or for 0 one env per episode (at most 100) where the task
        runs in-process and 10 where it runs in subprocesses."""
        from lerobot_dfx.envs import get_task

        if self.eval_n_envs:
            return self.eval_n_envs
        return EVAL_ENVS_SUBPROCESS if get_task(self.task).heavy else min(self.eval_episodes, EVAL_ENVS_IN_PROCESS)

    def run_dir(self) -> Path:
        algo = "" if self.algo == "dsrl" else f"{self.algo}_"
        return Path(self.output_dir or f"outputs/finetune/{self.task}_{algo}{self.method}_s{self.seed}")

    def as_dict(self) -> dict:
        """The config as plain data, the choice types with their `type` (draccus can parse it back)."""
        return {**asdict(self), "exploration": {"type": self.method, **asdict(self.exploration)},
                "algorithm": {"type": self.algo, **asdict(self.algorithm)}}

    def run_config(self, base, offline_rows: int, world_size: int) -> dict:
        """run_config.json: the config, the resolved base and method, and `finetune_config` for --resume to check."""
        given = self.as_dict()
        return {**given, "base": base_reference(self.base.path, self.base.revision), "algo": self.algo,
                "exploration_resolved": asdict(self.exploration), "num_inference_steps": base.num_inference_steps,
                "offline_rows": offline_rows, "world_size": world_size, "finetune_config": given}


def ensure_builtin_base(cfg: FinetuneConfig) -> None:
    """The built-in base, when it is the one asked for and missing: the package's copy (lerobot_dfx/bases), else
    (an install without it) made by demos + pretraining with their defaults, as that copy was."""
    if cfg.base.path != BUILTIN_BASE or cfg.task != "two_route" or Path(BUILTIN_BASE, "model.safetensors").is_file():
        return
    from lerobot_dfx.bases import install_shipped_base

    if install_shipped_base(BUILTIN_BASE):
        log.info("built-in base missing: copied the package's into %s (`lerobot-dfx pretrain --overwrite=true` "
                 "re-makes it from demos)", BUILTIN_BASE)
        return
    from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain

    log.info("built-in base missing: pretraining it into %s (cached for later runs)", BUILTIN_BASE)
    pretrain(PretrainConfig(output_dir=BUILTIN_BASE, overwrite=True))


def base_reference(path: str, revision: str | None) -> dict:
    p = Path(path).expanduser()
    return {"path": str(p.resolve()) if p.is_dir() else path, "revision": revision}


def checkpoint_dir(out: Path, ctx) -> Path:
    """Each shard of a distributed fleet checkpoints its own replay buffer and RNGs (the learner is the same)."""
    return out if ctx.world_size == 1 else out / "shards" / f"rank{ctx.rank}"


# Fields a resumed run may change: budgets and where results go, not what is learned or how.
RESUMABLE_CHANGES = ("resume", "overwrite", "total_env_steps", "checkpoint_every", "rerun", "push_to_hub", "repo_id",
                     "private", "push_policy", "final_eval_episodes", "eval_videos", "wandb", "tensorboard")


def prepare_run_dir(cfg: FinetuneConfig, out: Path, ckpt_dir: Path) -> bool:
    """Check the run folder (rank 0 of a distributed fleet); True when an old run there is to be replaced. The
    caller deletes it only once the new run's base, envs and data have loaded: a bad new run keeps the old one."""
    from lerobot_dfx.rl.checkpoint import has_checkpoint

    if cfg.resume and out.is_dir():
        if has_checkpoint(ckpt_dir):
            from lerobot_dfx.rl.checkpoint import read_run_config

            saved = read_run_config(out).get("finetune_config", {})
            now = cfg.as_dict()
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


def open_fleet(cfg: FinetuneConfig):
    """The distributed context (one process unless launched by torchrun with WORLD_SIZE > 1)."""
    from lerobot_dfx.rl.distributed import DistributedContext, stop_cleanly_on_sigterm

    try:
        ctx = DistributedContext.from_env(device=cfg.device, cluster_size=cfg.cluster_size or None)
    except ValueError as err:
        raise ConfigError(f"cluster_size: {err}") from err
    if ctx.world_size > 1:
        stop_cleanly_on_sigterm(ctx)
        if cfg.exploration.interest != "ensemble":
            raise ConfigError(f"exploration {cfg.method!r} (a baseline with its own models) runs in one process only")
    return ctx


def claim_run_dir(cfg: FinetuneConfig, ctx, out: Path, ckpt_dir: Path) -> bool:
    """Rank 0 checks the run folder (and makes the built-in base); every shard learns the verdict. True: replace."""
    from lerobot_dfx.rl.distributed import agreed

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
    return replace


def latest_checkpoint(cfg: FinetuneConfig, ctx, ckpt_dir: Path, replace: bool):
    """(step, state) of the checkpoint to resume from, or None; every shard must resume from the same step."""
    from lerobot_dfx.rl.checkpoint import load_latest_checkpoint

    resumed = load_latest_checkpoint(ckpt_dir) if cfg.resume and not replace else None
    step = resumed[0] if resumed else -1.0
    if resumed is not None and step * ctx.world_size > cfg.total_env_steps:
        raise ConfigError(f"--resume: the checkpoint is at {step * ctx.world_size} env steps, past total_env_steps="
                          f"{cfg.total_env_steps}")
    if ctx.world_size > 1:  # the shared learner would diverge otherwise
        steps = ctx.all_reduce_sum(torch.tensor([step, 1.0], dtype=torch.float64))
        if steps[0].item() != step * ctx.world_size:
            raise CheckpointError(f"rank {ctx.rank}: the shards' latest checkpoints differ (this one: "
                                  f"{resumed[0] if resumed else None}); remove the newer ones under "
                                  f"{cfg.run_dir()}/shards")
    return resumed


def finetune(cfg: FinetuneConfig, progress: bool = True) -> dict:
    if cfg.push_to_hub:  # fail now, not after training, when there is no token
        from lerobot_dfx.hub.push import resolve_token

        resolve_token()
    if cfg.wandb.enable:  # and now, not minutes into wandb.init, when its server cannot be reached
        from lerobot_dfx.rl.tracking import check_wandb_server, wandb_online

        if wandb_online(cfg.wandb):
            check_wandb_server()
    from lerobot_dfx.rl.trainer import Trainer

    ctx = open_fleet(cfg)
    out = cfg.run_dir()
    ckpt_dir = checkpoint_dir(out, ctx)
    replace = claim_run_dir(cfg, ctx, out, ckpt_dir)
    resumed = latest_checkpoint(cfg, ctx, ckpt_dir, replace)
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    seed_everything(cfg.seed)  # the same on every shard: one learner, initialized alike
    trainer = Trainer(cfg, ctx, out, ckpt_dir, resumed=resumed, replace=replace, progress=progress)
    return trainer.learn()
