"""`lerobot-dfx demos`: record scripted-expert episodes as a local LeRobotDataset (v3, no videos for state tasks)."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from tqdm import tqdm

from lerobot_dfx.config_types import BUILTIN_DATASET_ROOT
from lerobot_dfx.datasets.lerobot_dataset import quiet_dataset_writes
from lerobot_dfx.envs import get_task, make_env
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import at_least, non_empty, output_folder, recheck

OBS_KEYS = (OBS_STATE, OBS_ENV_STATE)


@dataclass
class DemosConfig:
    # Task to record (see `lerobot_dfx.envs.TASKS`); it must have a scripted expert.
    task: str = "two_route"
    # Number of episodes to record. Failed episodes are kept: the expert's failures are part of its behaviour.
    num_episodes: int = 200
    # Folder the LeRobotDataset is written to.
    output_dir: str = BUILTIN_DATASET_ROOT
    # Dataset name stored in its metadata (the repo id it would have on the Hub).
    repo_id: str = "local/two_route"
    # Seed of the env resets and of the expert's route choices and action noise.
    seed: int = 0
    # Replace an existing dataset in output_dir (otherwise an existing folder is an error and is left untouched).
    overwrite: bool = False

    def __post_init__(self):
        spec = get_task(self.task)
        if spec.expert is None:
            raise ConfigError(f"task {self.task!r} has no scripted expert; import demos instead")
        at_least(self, "num_episodes", 1)
        non_empty(self, "output_dir", "repo_id")
        output_folder(self, "output_dir")
        at_least(self, "seed", 0)

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that was made was checked by __post_init__)."""
        recheck(self)


def dataset_features(env) -> dict:
    feats = {
        key: {"dtype": "float32", "shape": tuple(env.observation_space[key].shape), "names": None}
        for key in OBS_KEYS
        if key in env.observation_space.spaces
    }
    feats["action"] = {"dtype": "float32", "shape": tuple(env.action_space.shape), "names": None}
    feats["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    feats["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    feats["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    return feats


def record_demos(cfg: DemosConfig, progress: bool = True) -> dict:
    """Record `cfg.num_episodes` expert episodes; returns a summary (episodes, frames, expert success rate)."""
    recheck(cfg)  # a config changed after it was made
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(cfg.output_dir)
    if out.exists():
        if not cfg.overwrite:
            raise ConfigError(f"{out} already exists; pass --overwrite=true to replace it or choose another --output_dir")
        shutil.rmtree(out)
    spec = get_task(cfg.task)
    env = make_env(cfg.task)
    rng = np.random.default_rng(cfg.seed)
    expert = spec.expert(rng)
    dataset = LeRobotDataset.create(
        repo_id=cfg.repo_id, fps=spec.fps, features=dataset_features(env), root=out,
        robot_type=spec.robot_type, use_videos=False,
    )
    successes, frames = [], 0
    bar = tqdm(range(cfg.num_episodes), desc=f"demos {cfg.task}", disable=not progress, unit="ep", mininterval=2.0)
    for episode in bar:
        obs, _ = env.reset(seed=cfg.seed * 1_000_003 + episode)
        expert.reset(obs)
        while True:
            action = expert.act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            frame = {key: obs[key] for key in OBS_KEYS if key in obs}
            frame.update(
                {
                    "action": action.astype(np.float32),
                    "next.reward": np.array([reward], dtype=np.float32),
                    "next.success": np.array([bool(info.get("is_success", False))]),
                    "next.done": np.array([done]),
                    "task": spec.description,
                }
            )
            dataset.add_frame(frame)
            frames += 1
            obs = next_obs
            if done:
                break
        with quiet_dataset_writes():  # no datasets `Map:` bar per episode
            dataset.save_episode()
        successes.append(bool(info.get("is_success", False)))
        bar.set_postfix(expert_success=f"{np.mean(successes):.2f}")
    with quiet_dataset_writes():
        dataset.finalize()
    env.close()
    return {
        "dataset": str(out), "episodes": cfg.num_episodes, "frames": frames,
        "expert_success_rate": float(np.mean(successes)),
    }
