"""Shared fixtures, session-scoped (built once per run): a few expert demos, tiny bases trained on them and one tiny
finished finetune run; the tiny finetune arguments and the presets as exploration configs."""

from __future__ import annotations

import contextlib
import io
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

# The subprocess tests (torchrun's shards, the sweep's runs, lerobot-eval) each start a Python that imports torch and
# LeRobot again. scripts/setup.sh compiles site-packages' bytecode, which every process reads; where writing bytecode
# is off (PYTHONDONTWRITEBYTECODE=1, as in some sandboxes), the repo's own modules would be compiled anew in each of
# them, so it is turned on for this run, as on a machine with caching on (CI): they go to the git-ignored
# __pycache__ folders beside them. (A PYTHONPYCACHEPREFIX folder, tried before, makes Python ignore site-packages'
# compiled files: each run compiled torch's and LeRobot's sources again, ~15 s of CPU per process that raced.)
if os.environ.pop("PYTHONDONTWRITEBYTECODE", None):
    sys.dont_write_bytecode = False

import torch  # noqa: E402

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach a hub
# Offscreen MuJoCo rendering without a display (scripts/setup.sh installs libosmesa6).
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
torch.set_num_threads(1)

# The longest tests (15-60 s each on 2 cores: whole runs, most of them in subprocesses) start first, so that the two
# pytest-xdist workers do not end with one of them running a long test while the other has nothing left.
RUN_FIRST = (
    "test_the_best_policy_and_a_checkpoints_policy_run_in_lerobot_eval",
    "test_sweep_runs_in_parallel_skips_finished_runs_and_guards_changed_ones",
    "test_lerobot_eval_matches_lerobot_dfx_eval",
    "test_robosuite_warnings_only_with_verbose",
    "test_lerobot_train_checkpoint_is_a_finetune_base",
    "test_lerobot_eval_runs_a_finetuned_pusht_policy",
    "test_a_dead_shard_stops_the_run_and_torchrun_restarts_resume_it",
    "test_every_task_runs_through_finetune_and_eval",
    "test_the_evaluation_size_does_not_change_what_is_learned",
    "test_resfit_runs_every_preset_on_the_builtin_task_and_eval_loads_it",
    "test_resfit_runs_every_preset_on_a_robosuite_task",
    "test_a_finetune_streaming_to_a_viewer_that_never_answers_ends_and_saves_its_policy",
)


def pytest_collection_modifyitems(config, items):
    """RUN_FIRST's tests first, the rest in their usual order (a stable sort: every worker collects the same)."""
    items.sort(key=lambda item: getattr(item, "originalname", item.name) not in RUN_FIRST)


TINY_MODEL = dict(down_dims=(16, 32), diffusion_step_embed_dim=16, n_groups=8)


def presets() -> dict:
    """Every exploration method by name -> its registered ExplorationConfig (what `--exploration.type=<name>`, or
    the alias `--preset=<name>`, gives the finetune command)."""
    from lerobot_dfx.exploration.config import make_exploration, methods

    return {name: make_exploration(name) for name in methods()}


# Replay rows of a tiny run (the default buffer, 1M rows, takes seconds to allocate for a robosuite task).
TINY_BUFFER = 4000


def tiny_args(base_dir, out, preset="dfexpense", steps=160, seed=0):
    """`lerobot-dfx finetune` arguments for a tiny DSRL-NA run on the built-in task (4 agents, tiny networks)."""
    return [
        "finetune", f"--base.path={base_dir}", f"--preset={preset}", f"--output_dir={out}", f"--seed={seed}",
        f"--total_env_steps={steps}", "--eval_every=80", "--eval_episodes=2", "--eval_n_envs=2", "--n_envs=4",
        "--learning_starts=8", "--algorithm.hidden=16", "--algorithm.layers=2", "--algorithm.ensemble_size=3",
        "--algorithm.batch_size=8", "--algorithm.noise_critic_steps=1", "--algorithm.gradient_steps=1",
        f"--buffer_capacity={TINY_BUFFER}",
    ]


# Episodes of 10 steps (2-3 decisions): runs that need episode ends get them, and their evals are short.
SHORT_EPISODES = '--env_kwargs={"max_episode_steps": 10}'


def tiny_pretrain(dataset_root: Path, out: Path, model_type: str = "diffusion", steps: int = 30):
    from lerobot_dfx.commands.pretrain import ModelConfig, PretrainConfig, pretrain
    from lerobot_dfx.config_types import DatasetConfig

    cfg = PretrainConfig(
        dataset=DatasetConfig(repo_id="local/test", root=str(dataset_root)),
        model=ModelConfig(type=model_type, **TINY_MODEL),
        output_dir=str(out), steps=steps, batch_size=32, warmup_steps=5, log_every=10,
    )
    pretrain(cfg, progress=False)
    return out


@pytest.fixture(scope="session")
def demo_dataset(tmp_path_factory) -> Path:
    from lerobot_dfx.commands.demos import DemosConfig, record_demos

    root = tmp_path_factory.mktemp("demos") / "two_route"
    record_demos(DemosConfig(num_episodes=6, output_dir=str(root), repo_id="local/test", seed=3), progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_base_dir(demo_dataset, tmp_path_factory) -> Path:
    return tiny_pretrain(demo_dataset, tmp_path_factory.mktemp("bases") / "diffusion")


@pytest.fixture(scope="session")
def tiny_flow_dir(demo_dataset, tmp_path_factory) -> Path:
    return tiny_pretrain(demo_dataset, tmp_path_factory.mktemp("bases") / "flow", model_type="flow")


@pytest.fixture(scope="session")
def tiny_run(tiny_base_dir, tmp_path_factory) -> SimpleNamespace:
    """One finished tiny finetune run (DSRL-NA + dfexpense on the built-in task, 80 env steps, evals at 0, 40, 80,
    episodes of 10 steps, the Rerun stream saved to the run's exploration.rrd), for the tests that read a run folder
    (eval, Rerun, notebook, determinism). `.dir` is shared: copy it before changing anything in it. `.decisions`:
    (env steps, Decision) of every fleet decision as the selector made it; `.stdout`: what the command printed."""
    from lerobot_dfx.cli import main
    from lerobot_dfx.rl.collector import FleetCollector

    out = tmp_path_factory.mktemp("tiny_run") / "run"
    args = tiny_args(tiny_base_dir, out, steps=80) + ["--eval_every=40", "--rerun.mode=save", "--rerun.every=1",
                                                       SHORT_EPISODES]
    decisions, decide = [], FleetCollector.decide

    def recording_decide(self, agents, scored=None):
        steps = self.stats.env_steps
        decision = decide(self, agents, scored)
        decisions.append((steps, decision))
        return decision

    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as patch, contextlib.redirect_stdout(printed):
        patch.setattr(FleetCollector, "decide", recording_decide)
        assert main(args) == 0
    return SimpleNamespace(dir=out, args=args, decisions=decisions, stdout=printed.getvalue())


@pytest.fixture()
def tiny_base(tiny_base_dir):
    from lerobot_dfx.policies.frozen_base import FrozenBase

    return FrozenBase.from_pretrained(tiny_base_dir)


def random_history(base, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(batch, base.n_obs_steps, *base.feature_shapes()[k], generator=g) for k in base.observation_keys}


def untrained_base(task: str, out: Path, stats_steps: int = 48, seed: int = 0, **env_kwargs) -> Path:
    """A tiny, untrained diffusion base shaped for `task` (cameras included), saved as a LeRobot policy folder.

    Normalization statistics come from `stats_steps` random-action steps of the env, so the processors are the
    real LeRobot ones; the weights are the initialisation. For smoke runs of finetune/eval on every task.
    """
    import numpy as np
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.processor import make_default_pre_post_processors

    from lerobot_dfx.commands.pretrain import ModelConfig, PretrainConfig, build_policy_config
    from lerobot_dfx.envs import make_env

    env = make_env(task, **env_kwargs)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    samples = {k: [v] for k, v in obs.items()}
    samples["action"] = []
    for _ in range(stats_steps):
        action = env.action_space.sample()
        obs, _, terminated, truncated, _ = env.step(action)
        samples["action"].append(action)
        for k, v in obs.items():
            samples[k].append(v)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    features, stats = {}, {}
    for key, values in samples.items():
        x = np.stack(values).astype(np.float32)
        image = key.startswith("observation.image")
        # Images get per-channel statistics of shape (3, 1, 1), as LeRobotDataset computes them.
        reduce = (lambda f: f(x, axis=(0, 2, 3))[:, None, None]) if image else (lambda f: f(x, axis=0))
        stats[key] = {"mean": reduce(np.mean), "std": reduce(np.std) + 1e-3, "min": reduce(np.min),
                      "max": reduce(np.max) + 1e-3}
        features[key] = {"dtype": "image" if image else "float32", "shape": x.shape[1:],
                         "names": ["channels", "height", "width"] if image else None}
    cfg = PretrainConfig(model=ModelConfig(**TINY_MODEL))
    policy_cfg = build_policy_config(cfg, features)
    if policy_cfg.image_features:
        h, w = next(iter(policy_cfg.image_features.values())).shape[1:]
        policy_cfg.crop_shape = (min(84, h), min(84, w))
    torch.manual_seed(seed)
    policy = DiffusionPolicy(policy_cfg)
    pre, post = make_default_pre_post_processors(policy_cfg, dataset_stats=stats)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out
