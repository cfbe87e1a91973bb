"""Every committed config file parses into its command's dataclass; the paper configs hold the paper's values."""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest

from lerobot_dfx.agents.resfit import ResFiTConfig
from lerobot_dfx.commands.demos import DemosConfig
from lerobot_dfx.commands.evaluate import EvalConfig
from lerobot_dfx.commands.finetune import FinetuneConfig
from lerobot_dfx.commands.pretrain import PretrainConfig
from lerobot_dfx.config_types import PolicyRef
from lerobot_dfx.envs import TASKS
from lerobot_dfx.validation import FieldError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
KINDS = {"demos": DemosConfig, "pretrain": PretrainConfig, "eval": EvalConfig, "finetune": FinetuneConfig}


def config_class(path: Path):
    if path.parent.name in ("dsrl", "resfit"):
        return FinetuneConfig
    kind = next((k for k in KINDS if path.stem.startswith(k)), None)
    assert kind is not None, f"{path.name} does not name a command (demos*, pretrain*, eval*, finetune*)"
    return KINDS[kind]


def check_experiment_runs(path: Path) -> None:
    """Every run of a sweep parses and validates as the finetune it launches: each (task, label) once, with its
    first seed (every field is checked when the config is made; a parse costs ~30 ms), and its other seeds' runs
    differ from that one in the seed (an integer >= 0) and the run folder alone."""
    from lerobot_dfx.commands.sweep import SweepConfig, expand, load_experiment

    SweepConfig(experiment=str(path))
    runs = expand(load_experiment(path))
    assert runs
    first = {}
    for run in runs:
        fields = dict(arg[2:].split("=", 1) for arg in run.args[1:])
        seed, _ = int(fields.pop("seed")), fields.pop("output_dir")
        assert seed >= 0, run.args
        if (run.task, run.label) not in first:
            first[(run.task, run.label)] = fields
            assert draccus.parse(FinetuneConfig, args=run.args[1:])
        assert fields == first[(run.task, run.label)], run.args


@pytest.mark.parametrize("path", sorted(CONFIGS.rglob("*.yaml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_config_file_parses(path):
    if path.parent.name == "experiments":  # a sweep: every one of its runs, as the finetune it launches
        check_experiment_runs(path)
        return
    if path.name == "claims.yaml":  # the paper's claims, read by `lerobot-dfx claims`
        from lerobot_dfx.commands.claims import load_spec

        assert load_spec(path)
        return
    cfg = draccus.parse(config_class(path), config_path=str(path), args=[])
    if getattr(cfg, "task", "two_route") in TASKS and hasattr(cfg, "validate"):
        cfg.validate()


# (hidden, gradient steps per update, gamma, action magnitude b, ensemble K, inference steps): the paper's tables.
PAPER = {
    "lift": (2048, 30, 0.99, 1.5, 10, 8), "can": (2048, 20, 0.99, 1.5, 10, 8), "square": (2048, 20, 0.999, 1.5, 10, 8),
    "tool_hang": (2048, 20, 0.99, 1.0, 10, 10), "hopper": (2048, 20, 0.99, 1.5, 10, 5),
    "walker2d": (2048, 20, 0.99, 2.5, 2, 5), "halfcheetah": (1024, 20, 0.99, 1.5, 10, 5),
}


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_configs_hold_the_papers_hyperparameters(name):
    cfg = draccus.parse(FinetuneConfig, config_path=str(CONFIGS / "dsrl" / f"{name}.yaml"), args=[])
    a = cfg.algorithm
    assert (a.hidden, a.gradient_steps, a.gamma, a.action_magnitude, a.ensemble_size, cfg.num_inference_steps) == PAPER[name]
    assert (a.lr, a.batch_size, a.layers, a.activation, a.target_entropy, a.tau, a.noise_critic_steps, cfg.n_envs) == (
        3e-4, 256, 3, "tanh", 0.0, 0.005, 10, 4)
    assert a.backup_entropy and a.target_heads == 0  # the paper's soft TD target, the min over all K heads
    assert cfg.preset == "dfexpense" and cfg.exploration.m == 3 and cfg.exploration.p == 1


def test_builtin_finetune_config_equals_the_defaults():
    from_file = draccus.parse(FinetuneConfig, config_path=str(CONFIGS / "builtin" / "finetune.yaml"), args=[])
    assert from_file == FinetuneConfig()


def test_builtin_resfit_config_equals_the_resfit_defaults():
    from_file = draccus.parse(FinetuneConfig, config_path=str(CONFIGS / "resfit" / "builtin.yaml"), args=[])
    assert from_file == FinetuneConfig(algorithm=ResFiTConfig())


@pytest.mark.parametrize("task", ["two_arm_lift", "two_arm_handover", "two_arm_transport"])
def test_bimanual_resfit_configs_hold_the_references_values(task):
    cfg = draccus.parse(FinetuneConfig, config_path=str(CONFIGS / "resfit" / f"{task}.yaml"), args=[])
    r = cfg.algorithm
    assert cfg.algo == "resfit" and cfg.task == task and r.action_scale == 0.2 and r.ensemble_size == 10
    assert (r.critic_lr, r.offline_fraction, r.grad_clip, r.batch_size, r.tau) == (1e-4, 0.5, 1.0, 256, 0.005)
    assert 1e-6 <= r.actor_lr <= 5e-6 and r.exploration_std == 0.05 and r.target_noise_clip == 0.3
    # The reference counts per env step, we per decision of c = 4 env steps and per round of N = 4 decisions
    # (docs/resfit_units.md): gamma 0.99 per step, n-step 3 steps, UTD 4 per step, warm-up 10k steps, replay 200k.
    c, n = 4, cfg.n_envs
    assert n == 4 and abs(r.gamma - 0.99**c) < 1e-4 and r.n_step == max(1, round(3 / c))
    assert r.gradient_steps == 4 * c * n and r.actor_delay == 4
    assert (cfg.learning_starts, cfg.buffer_capacity) == (10_000 // c, 200_000 // c)


def test_eval_envs_default_is_one_env_per_episode_in_process_and_ten_in_subprocesses():
    assert FinetuneConfig().eval_envs() == 100  # the built-in task: 100 episodes, one env each
    assert FinetuneConfig(eval_episodes=30).eval_envs() == 30
    assert FinetuneConfig(eval_episodes=500).eval_envs() == 100
    assert FinetuneConfig(task="robomimic_lift", base=PolicyRef(path="x")).eval_envs() == 10  # robosuite: subprocesses
    assert FinetuneConfig(eval_n_envs=7).eval_envs() == 7
    with pytest.raises(FieldError, match="eval_n_envs"):
        FinetuneConfig(eval_n_envs=-1)
