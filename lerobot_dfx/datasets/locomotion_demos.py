""""Medium" demos for the gymnasium locomotion tasks (hopper, walker2d, halfcheetah).

Locomotion has no scripted expert, so one is trained: a stable-baselines3 SAC or TD3 agent on the plain flat
gymnasium env (`gym.make("Hopper-v5")`, an ordinary Box observation) for a limited budget of env steps, not to
convergence -- a "medium" policy in the D4RL sense. It is saved as an SB3 zip under the output folder and then
recorded into a LeRobotDataset through `lerobot_dfx.envs.make_env(task)` (the split observation;
`flat_observation(obs)` is what the SB3 policy sees), in exactly the frame format of `lerobot_dfx.commands.demos`.

Recorded actions are the expert's *deterministic* action plus small Gaussian noise (`action_noise` std, in the
[-1, 1] action units of these tasks, clipped to the action bounds), drawn from a generator seeded with `seed`:
the same rule for SAC and TD3 (TD3 has no stochastic policy), reproducible, and the noise level is explicit.
`action_noise=0` records the deterministic policy. The stored action is the executed (noisy, clipped) one.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from lerobot_dfx.datasets.lerobot_dataset import quiet_dataset_writes
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import at_least, non_empty, non_negative, output_folder, recheck

TASK_ENV_IDS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}
OBS_KEYS = (OBS_STATE, OBS_ENV_STATE)
SUMMARY_NAME = "locomotion_demos_summary.json"
EXPERT_DIR = "expert"


@dataclass
class LocomotionDemosConfig:
    # Locomotion task: hopper, walker2d or halfcheetah.
    task: str = "hopper"
    # SB3 algorithm of the expert: sac or td3.
    algo: str = "sac"
    # Env steps the expert is trained for (the "medium" budget). Ignored with expert_path.
    train_steps: int = 60_000
    # Random-action steps before the first gradient update (rl-baselines3-zoo uses 10000 for these tasks).
    learning_starts: int = 10_000
    # Episodes recorded into the dataset.
    episodes: int = 50
    # Folder the LeRobotDataset is written to; the expert zip goes to <output_dir>/expert/.
    output_dir: str = "outputs/demos/hopper"
    # Dataset name stored in its metadata.
    repo_id: str = "local/hopper"
    # Seed of the expert training, the recording resets and the action noise.
    seed: int = 0
    # Std of the Gaussian noise added to the deterministic expert action when recording (0: deterministic).
    action_noise: float = 0.1
    # Reuse a saved SB3 expert (zip) instead of training one.
    expert_path: str | None = None
    # Replace an existing output_dir.
    overwrite: bool = False
    # Torch device of the SB3 agent.
    device: str = "cpu"
    # Print training progress every this many env steps (0: never).
    log_every: int = 5_000

    def __post_init__(self):
        if self.task not in TASK_ENV_IDS:
            raise ConfigError(f"task must be one of {', '.join(TASK_ENV_IDS)}, got {self.task!r}")
        if self.algo not in ("sac", "td3"):
            raise ConfigError(f"algo must be 'sac' or 'td3', got {self.algo!r}")
        if self.expert_path is None:
            at_least(self, "train_steps", 1)
        at_least(self, "learning_starts", 0)
        at_least(self, "episodes", 1)
        non_empty(self, "output_dir", "repo_id")
        output_folder(self, "output_dir")
        at_least(self, "seed", 0)
        non_negative(self, "action_noise")
        at_least(self, "log_every", 0)  # 0: never
        if self.expert_path is not None and not Path(self.expert_path).is_file():
            raise ConfigError(f"expert_path {self.expert_path} is not a file")

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that was made was checked by __post_init__)."""
        recheck(self)


def _algo_class(algo: str):
    from stable_baselines3 import SAC, TD3

    return {"sac": SAC, "td3": TD3}[algo]


def train_expert(cfg: LocomotionDemosConfig, verbose: bool = True):
    """Train an SB3 expert on the flat gymnasium env for cfg.train_steps env steps; returns (model, seconds)."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    class _Progress(BaseCallback):
        def __init__(self, every: int):
            super().__init__()
            self.every, self.t0 = every, time.time()

        def _on_step(self) -> bool:
            if self.every and self.num_timesteps % self.every == 0:
                returns = [ep["r"] for ep in self.model.ep_info_buffer]
                mean = f"{np.mean(returns):.1f}" if returns else "n/a"
                dt = time.time() - self.t0
                print(f"[train {cfg.algo} {cfg.task}] step {self.num_timesteps}/{cfg.train_steps} "
                      f"{dt:.0f}s ({self.num_timesteps / dt:.1f} steps/s) recent ep return {mean}", flush=True)
            return True

    env = gym.make(TASK_ENV_IDS[cfg.task])
    kwargs = dict(learning_starts=cfg.learning_starts, seed=cfg.seed, device=cfg.device, verbose=0)
    if cfg.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        n = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), 0.1 * np.ones(n))
    model = _algo_class(cfg.algo)("MlpPolicy", env, **kwargs)
    # SB3's learn() otherwise configures a logger with a folder of its own: an empty SB3-<time> dir in the temp dir
    # at every training. The progress is ours (_Progress); SB3's logger writes nowhere.
    model.set_logger(Logger(folder=None, output_formats=[]))
    t0 = time.time()
    model.learn(cfg.train_steps, callback=_Progress(cfg.log_every if verbose else 0))
    seconds = time.time() - t0
    env.close()
    return model, seconds


def load_expert(path: str, algo: str, device: str = "cpu"):
    return _algo_class(algo).load(path, device=device)


def record_expert(model, cfg: LocomotionDemosConfig, out: Path) -> dict:
    """Record cfg.episodes episodes of the expert into a new LeRobotDataset at `out`; returns per-episode stats."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_dfx.commands.demos import dataset_features
    from lerobot_dfx.envs import get_task, make_env
    from lerobot_dfx.envs.locomotion import flat_observation

    spec = get_task(cfg.task)
    env = make_env(cfg.task)
    dataset = LeRobotDataset.create(
        repo_id=cfg.repo_id, fps=spec.fps, features=dataset_features(env), root=out,
        robot_type=spec.robot_type, use_videos=False,
    )
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(cfg.seed)
    returns, lengths, first_actions = [], [], []
    for episode in range(cfg.episodes):
        obs, _ = env.reset(seed=cfg.seed * 1_000_003 + episode)
        ep_return, ep_len = 0.0, 0
        while True:
            action, _ = model.predict(flat_observation(obs), deterministic=True)
            if cfg.action_noise > 0:
                action = action + rng.normal(0.0, cfg.action_noise, size=action.shape)
            action = np.clip(action, low, high).astype(np.float32)
            if ep_len == 0:
                first_actions.append(action.tolist())
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            frame = {key: obs[key] for key in OBS_KEYS if key in obs}
            frame.update(
                {
                    "action": action,
                    "next.reward": np.array([reward], dtype=np.float32),
                    "next.success": np.array([bool(info.get("is_success", False))]),
                    "next.done": np.array([done]),
                    "task": spec.description,
                }
            )
            dataset.add_frame(frame)
            ep_return += float(np.float32(reward))
            ep_len += 1
            obs = next_obs
            if done:
                break
        with quiet_dataset_writes():  # no datasets `Map:` bar per episode
            dataset.save_episode()
        returns.append(ep_return)
        lengths.append(ep_len)
    with quiet_dataset_writes():
        dataset.finalize()
    env.close()
    return {"returns": returns, "lengths": lengths, "first_actions": first_actions}


def make_locomotion_demos(cfg: LocomotionDemosConfig, verbose: bool = True) -> dict:
    """Train (or load) a medium expert, save it under output_dir/expert/, record demos; returns the summary."""
    recheck(cfg)  # a config changed after it was made
    out = Path(cfg.output_dir)
    if out.exists() and not cfg.overwrite:
        raise ConfigError(f"{out} already exists; pass --overwrite to replace it or choose another --output_dir")
    if cfg.expert_path is not None:
        model, train_seconds = load_expert(cfg.expert_path, cfg.algo, cfg.device), None  # loaded before any rmtree
        train_steps = int(model.num_timesteps)
    else:
        model, train_seconds = train_expert(cfg, verbose=verbose)
        train_steps = cfg.train_steps
    if out.exists():
        shutil.rmtree(out)
    t0 = time.time()
    stats = record_expert(model, cfg, out)
    record_seconds = time.time() - t0
    expert_zip = out / EXPERT_DIR / f"{cfg.algo}_{cfg.task}.zip"
    expert_zip.parent.mkdir(parents=True, exist_ok=True)
    model.save(expert_zip)
    returns = np.asarray(stats["returns"])
    summary = {
        "task": cfg.task, "env_id": TASK_ENV_IDS[cfg.task], "algo": cfg.algo,
        "train_steps": train_steps, "train_seconds": train_seconds,
        "train_steps_per_second": (train_steps / train_seconds) if train_seconds else None,
        "expert_path": str(expert_zip), "expert_loaded_from": cfg.expert_path,
        "recording": "deterministic expert action + N(0, action_noise^2) noise, clipped to the action bounds",
        "action_noise": cfg.action_noise,
        "dataset": str(out), "repo_id": cfg.repo_id, "episodes": cfg.episodes, "frames": int(sum(stats["lengths"])),
        "record_seconds": record_seconds,
        "expert_return_mean": float(returns.mean()), "expert_return_std": float(returns.std()),
        "episode_returns": stats["returns"], "episode_lengths": stats["lengths"],
        "first_actions": stats["first_actions"],
        "config": asdict(cfg),
    }
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2))
    return summary
