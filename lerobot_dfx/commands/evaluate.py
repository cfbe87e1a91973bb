"""`lerobot-dfx eval`: success rate (95% Wilson interval) and return of a policy on a vector env."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lerobot_dfx.config_types import POLICY_MODES, PolicyRef
from lerobot_dfx.validation import at_least, one_of, output_file, recheck, require
from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream


@dataclass
class EvalConfig:
    policy: PolicyRef = field(default_factory=PolicyRef)
    # Task to evaluate on (see `lerobot_dfx.envs.TASKS`).
    task: str = "two_route"
    # Keyword arguments for the task's env, as JSON (e.g. '{"max_episode_steps": 100}').
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # Number of episodes; each of the n_envs envs runs a fixed share of them.
    episodes: int = 200
    # Parallel envs in the vector env.
    n_envs: int = 8
    # Override the checkpoint's number of DDIM / Euler inference steps.
    num_inference_steps: int | None = None
    # Seed of the env resets and of the sampling noise.
    seed: int = 1000
    # Where the JSON report is written (empty: do not write one).
    output: str = "outputs/eval/eval.json"
    # Torch device.
    device: str = "cpu"
    # How a finetuned policy acts: 'stochastic' or 'deterministic' (see `lerobot-dfx finetune --eval_modes`);
    # empty: the mode it was saved with. Ignored for a plain base (always fed N(0, I) noise).
    policy_mode: str = ""
    # Stream the executed chunks and episode results to Rerun (--rerun.mode=spawn|connect|save), see docs/rerun.md.
    rerun: RerunConfig = field(default_factory=RerunConfig)
    # Write the first this many episodes as mp4 files, <output's folder>/videos/episode_003_success.mp4 (tasks
    # whose env renders a camera: TwoRoute's "top", robosuite's "agentview"); 0: none.
    videos: int = 0

    def __post_init__(self):
        from lerobot_dfx.envs import get_task
        from lerobot_dfx.policies.frozen_base import check_device

        get_task(self.task)
        at_least(self, "episodes", 1)
        at_least(self, "n_envs", 1)
        at_least(self, "num_inference_steps", 1, none_ok=True)  # null: the checkpoint's own
        at_least(self, "seed", 0)
        # found now, not after the episodes have run
        require(self, "output", not (self.output and Path(self.output).expanduser().is_dir()),
                f"the path of the JSON report file to write, not an existing folder (e.g. "
                f"--output={Path(self.output or '.') / 'eval.json'})")
        output_file(self, "output")  # its folder can be made: the videos go there too
        check_device(self.device)
        one_of(self, "policy_mode", ("", *POLICY_MODES))
        at_least(self, "videos", 0)
        require(self, "videos", self.videos <= self.episodes, f"at most the number of episodes ({self.episodes})")
        require(self, "videos", self.videos == 0 or bool(self.output),
                "0 when --output is empty (the videos go to <output's folder>/videos)")

    def video_folder(self) -> Path:
        return Path(self.output).expanduser().parent / "videos"

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that was made was checked by __post_init__)."""
        recheck(self)


def evaluate(cfg: EvalConfig) -> dict:
    recheck(cfg)  # a config changed after it was made
    from lerobot_dfx.envs import env_feature_shapes, make_vector_env
    from lerobot_dfx.policies.finetuned import is_finetuned_dir, load_finetuned
    from lerobot_dfx.policies.frozen_base import FrozenBase
    from lerobot_dfx.rl.rollout import BasePolicy, run_episodes, summarize

    if is_finetuned_dir(cfg.policy.path):  # a `lerobot-dfx finetune` run: actor -> base, exploration off
        policy = load_finetuned(cfg.policy.path, device=cfg.device, num_inference_steps=cfg.num_inference_steps,
                                seed=cfg.seed, revision=cfg.policy.revision, mode=cfg.policy_mode or None)
        base = policy.base
    else:  # a plain pretrained base fed N(0, I) noise
        base = FrozenBase.from_pretrained(
            cfg.policy.path, num_inference_steps=cfg.num_inference_steps, device=cfg.device, revision=cfg.policy.revision
        )
        policy = BasePolicy(base, seed=cfg.seed)
    venv = make_vector_env(cfg.task, cfg.n_envs, render_frames=cfg.videos > 0, **cfg.env_kwargs)
    if cfg.videos:
        from lerobot_dfx.envs import get_task
        from lerobot_dfx.rl.videos import EpisodeVideoRecorder

        venv = EpisodeVideoRecorder(venv, cfg.video_folder(), cfg.videos, cfg.episodes, fps=get_task(cfg.task).fps,
                                    task=cfg.task)
    stream = RerunStream(cfg.rerun, run_dir=Path(cfg.output).parent if cfg.output else None, task=cfg.task,
                         env_kwargs=cfg.env_kwargs, n_agents=cfg.n_envs, recording_name="eval", section="eval")
    try:
        base.check_compatible(*env_feature_shapes(venv))
        results = run_episodes(stream.wrap_policy(policy), venv, cfg.episodes, seed=cfg.seed,
                               obs_keys=tuple(base.observation_keys), progress=f"eval {cfg.task}")
        stream.log_eval_results(results)
    finally:
        stream.close()
        venv.close()
    report = {"task": cfg.task, "policy": cfg.policy.path, "num_inference_steps": base.num_inference_steps,
              "policy_mode": getattr(policy, "mode", "base"),
              **summarize(results), "config": asdict(cfg)}
    if cfg.videos:
        report["videos"] = venv.written
    if cfg.output:
        Path(cfg.output).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.output).write_text(json.dumps(report, indent=2))
    return report


def format_report(report: dict) -> str:
    lo, hi = report["success_ci95"]
    return (
        f"{report['task']}: success {report['success_rate']:.3f} (95% CI {lo:.3f}-{hi:.3f}) over "
        f"{report['episodes']} episodes, return {report['return_mean']:.3f} ± {report['return_std']:.3f}, "
        f"mean length {report['length_mean']:.1f} ({report.get('policy_mode', 'base')} policy)"
    )
