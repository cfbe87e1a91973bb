"""`lerobot-dfx import-robomimic`: convert a robomimic `low_dim.hdf5` file into a local LeRobotDataset (v3, no videos).

robomimic's layout (https://robomimic.github.io/docs/datasets/overview.html): group `data` (attrs `total`,
`env_args`: a JSON string with env_name, env_kwargs, type) holding one group `demo_<i>` per demonstration (attr
`num_samples`; datasets `actions` [T, A], `rewards` [T], `dones` [T], `states` [T, S]; groups `obs/` and `next_obs/`),
and an optional top-level `mask/` group whose filter keys (`train`, `valid`, `20_percent`, ...) list demo names as
byte strings. Demos are taken in robomimic's order (sorted by their index).

The mapping matches `lerobot_dfx/envs/robosuite_env.py`, so a policy trained on the import runs in the env:

- `observation.state`: the proprio keys concatenated in the given order (robot0_eef_pos, robot0_eef_quat,
  robot0_gripper_qpos; add the robot1_* keys for two-arm data);
- `observation.environment_state`: `obs/object` (robosuite's `object-state`);
- `action`: `actions`; `next.reward`: `rewards`; `next.success`: rewards > 0 (robomimic's rewards are sparse
  success); `next.done`: the last frame of each demo.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from tqdm import tqdm

from lerobot_dfx.datasets.lerobot_dataset import quiet_dataset_writes
from lerobot_dfx.envs import get_task
from lerobot_dfx.errors import ConfigError, DatasetError
from lerobot_dfx.validation import at_least, non_empty, output_folder, recheck, require

log = logging.getLogger(__name__)

DEFAULT_STATE_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_DEMO_NAME = re.compile(r"^demo_(\d+)$")


@dataclass
class RobomimicImportConfig:
    # robomimic hdf5 file to convert (a low_dim.hdf5 with obs/, actions, rewards, dones per demo).
    hdf5_path: str = "data/robomimic/lift/ph/low_dim.hdf5"
    # Folder the LeRobotDataset is written to.
    output_dir: str = "outputs/demos/robomimic_lift"
    # Dataset name stored in its metadata (the repo id it would have on the Hub).
    repo_id: str = "local/robomimic_lift"
    # lerobot-dfx task the demos belong to (robomimic_lift, robomimic_can, robomimic_square, robomimic_tool_hang, or a
    # two-arm robosuite task); gives fps, robot_type and the task text, and its robosuite env must match env_args.
    task: str = "robomimic_lift"
    # robomimic filter key (a dataset under the file's mask/ group, e.g. train, valid, 20_percent); empty: all demos.
    filter_key: str = ""
    # Import at most this many demos (the first ones in robomimic's order); 0: all selected demos.
    max_demos: int = 0
    # obs/ keys concatenated, in this order, into observation.state. Two-arm data: add robot1_eef_pos,
    # robot1_eef_quat and robot1_gripper_qpos after the robot0 keys.
    state_keys: tuple[str, ...] = DEFAULT_STATE_KEYS
    # obs/ key stored as observation.environment_state (robomimic's object features).
    env_state_key: str = "object"
    # Import even when env_args.env_name differs from the task's robosuite env (a warning instead of an error).
    allow_env_mismatch: bool = False
    # Replace an existing dataset in output_dir (otherwise an existing folder is an error and is left untouched).
    overwrite: bool = False

    def __post_init__(self):
        if not self.hdf5_path:
            raise ConfigError("hdf5_path is empty; pass --hdf5_path=<robomimic low_dim.hdf5>")
        require(self, "hdf5_path", not Path(self.hdf5_path).expanduser().is_dir(),
                "a robomimic low_dim.hdf5 file, not a folder")
        if not self.output_dir:
            raise ConfigError("output_dir is empty; pass --output_dir=<folder for the LeRobotDataset>")
        output_folder(self, "output_dir")
        non_empty(self, "repo_id")
        at_least(self, "max_demos", 0)  # 0: all demos
        if not self.state_keys:
            raise ConfigError(f"state_keys is empty; expected obs keys such as {', '.join(DEFAULT_STATE_KEYS)}")
        if len(set(self.state_keys)) != len(self.state_keys):
            raise ConfigError(f"state_keys lists a key twice: {', '.join(self.state_keys)}")
        if not self.env_state_key:
            raise ConfigError("env_state_key is empty; expected an obs key such as 'object'")
        spec = get_task(self.task)
        if "env_name" not in spec.kwargs:
            raise ConfigError(
                f"task {self.task!r} is not a robosuite task (it has no env_name); expected one such as "
                "robomimic_lift, robomimic_can, robomimic_square or robomimic_tool_hang"
            )

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that was made was checked by __post_init__)."""
        recheck(self)


def _h5py():
    import h5py

    return h5py


def _read_demo_names(f, path: Path, filter_key: str) -> list[str]:
    data = f["data"]
    present = [k for k in data.keys() if isinstance(data[k], _h5py().Group)]
    if filter_key:
        mask = f["mask"] if "mask" in f else (data["mask"] if "mask" in data else None)
        available = sorted(mask.keys()) if mask is not None else []
        if filter_key not in available:
            raise ConfigError(
                f"filter key {filter_key!r} is not in {path}; available filter keys: "
                f"{', '.join(available) if available else 'none (the file has no mask/ group)'}"
            )
        listed = np.asarray(mask[filter_key][:]).reshape(-1)
        names = [n.decode("utf-8") if isinstance(n, bytes) else str(n) for n in listed]
        unknown = [n for n in names if n not in present]
        if unknown:
            raise DatasetError(
                f"filter key {filter_key!r} of {path} lists demos that are not under data/: {', '.join(unknown[:10])}"
            )
    else:
        names = [n for n in present if _DEMO_NAME.match(n)]
    # robomimic's order: by demo index (demo_2 before demo_10).
    return sorted(names, key=lambda n: (0, int(_DEMO_NAME.match(n).group(1))) if _DEMO_NAME.match(n) else (1, n))


def _read_demo(demo, name: str, path: Path, cfg: RobomimicImportConfig) -> dict[str, np.ndarray]:
    where = f"{path}: data/{name}"
    for key in ("actions", "rewards", "obs"):
        if key not in demo:
            hint = (" (a raw robosuite demo.hdf5 has no obs/rewards: extract them with robomimic's "
                    "dataset_states_to_obs.py first)") if key in ("obs", "rewards") else ""
            raise DatasetError(f"{where} has no {key!r}; it has: {', '.join(sorted(demo.keys()))}{hint}")
    obs = demo["obs"]
    missing = [k for k in (*cfg.state_keys, cfg.env_state_key) if k not in obs]
    if missing:
        raise DatasetError(
            f"{where}/obs lacks {', '.join(missing)}; available obs keys: {', '.join(sorted(obs.keys()))} "
            "(choose others with --state_keys=[...] / --env_state_key=...)"
        )
    actions = np.asarray(demo["actions"][:], dtype=np.float32)
    if actions.ndim != 2 or actions.shape[0] == 0:
        raise DatasetError(f"{where}/actions has shape {actions.shape}; expected [T, action_dim] with T >= 1")
    length = actions.shape[0]
    arrays = {"actions": actions, "rewards": np.asarray(demo["rewards"][:], dtype=np.float32).reshape(-1)}
    parts = []
    for key in cfg.state_keys:
        value = np.asarray(obs[key][:], dtype=np.float32)
        parts.append(value.reshape(value.shape[0], -1))
    env_state = np.asarray(obs[cfg.env_state_key][:], dtype=np.float32)
    arrays["env_state"] = env_state.reshape(env_state.shape[0], -1)
    lengths = {"actions": length, "rewards": arrays["rewards"].shape[0]}
    lengths.update({f"obs/{k}": p.shape[0] for k, p in zip(cfg.state_keys, parts)})
    lengths[f"obs/{cfg.env_state_key}"] = arrays["env_state"].shape[0]
    if "dones" in demo:
        lengths["dones"] = np.asarray(demo["dones"][:]).reshape(-1).shape[0]
    if "num_samples" in demo.attrs:
        lengths["num_samples (attr)"] = int(demo.attrs["num_samples"])
    if len(set(lengths.values())) != 1:
        raise DatasetError(
            f"{where} has inconsistent lengths: {', '.join(f'{k}={v}' for k, v in lengths.items())}; "
            f"expected every array to have the {length} steps of actions"
        )
    arrays["state"] = np.concatenate(parts, axis=1)
    for key in ("actions", "rewards", "state", "env_state"):
        if not np.isfinite(arrays[key]).all():
            raise DatasetError(f"{where} holds NaN or infinite values ({key})")
    return arrays


def _open_hdf5(path: Path):
    """The file opened read-only, or a DatasetError naming it: missing, unreadable, not HDF5, truncated."""
    if not path.is_file():
        raise DatasetError(f"robomimic file {path} does not exist; expected a robomimic low_dim.hdf5 file")
    h5py = _h5py()
    try:
        if not h5py.is_hdf5(path):
            raise DatasetError(f"{path} is not an HDF5 file; expected a robomimic low_dim.hdf5 file")
        return h5py.File(path, "r")
    except OSError as err:  # no read permission, or a truncated / corrupted file
        raise DatasetError(f"{path} cannot be read as HDF5 ({err}); expected a complete robomimic low_dim.hdf5 "
                           "file") from err


def _read_file(cfg: RobomimicImportConfig, expected_env: str) -> tuple[list[str], list[dict], dict]:
    path = Path(cfg.hdf5_path)
    h5py = _h5py()
    with _open_hdf5(path) as f:
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise DatasetError(f"{path} has no 'data' group (top-level keys: {', '.join(sorted(f.keys())) or 'none'}); "
                               "expected robomimic's layout data/demo_<i>/...")
        env_args = {}
        if "env_args" in f["data"].attrs:
            raw = f["data"].attrs["env_args"]
            try:
                env_args = json.loads(raw.decode("utf-8") if isinstance(raw, bytes) else str(raw))
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise DatasetError(f"{path}: data.attrs['env_args'] is not valid JSON ({err})") from err
        env_name = env_args.get("env_name") if isinstance(env_args, dict) else None
        if env_name is None:
            log.warning("%s has no data.attrs['env_args'].env_name; cannot check it is %s data", path, expected_env)
        elif env_name != expected_env:
            msg = (f"{path} holds {env_name!r} demos (env_args.env_name) but task {cfg.task!r} runs robosuite's "
                   f"{expected_env!r}; choose the matching --task")
            if not cfg.allow_env_mismatch:
                raise ConfigError(msg + " or pass --allow_env_mismatch=true")
            log.warning(msg)
        names = _read_demo_names(f, path, cfg.filter_key)
        if cfg.max_demos:
            names = names[: cfg.max_demos]
        if not names:
            which = f"filter key {cfg.filter_key!r}" if cfg.filter_key else "data/"
            raise DatasetError(f"{path}: {which} holds no demos (expected groups named demo_<i>)")
        demos = [_read_demo(f["data"][n], n, path, cfg) for n in names]
    dims = {"state": demos[0]["state"].shape[1], "env_state": demos[0]["env_state"].shape[1],
            "actions": demos[0]["actions"].shape[1]}
    for name, demo in zip(names, demos):
        for key, dim in dims.items():
            if demo[key].shape[1] != dim:
                raise DatasetError(
                    f"{path}: data/{name} has {key} of width {demo[key].shape[1]}, but data/{names[0]} has {dim}; "
                    "expected every demo to have the same dimensions"
                )
    return names, demos, {"env_name": env_name, **dims}


def robomimic_features(state_dim: int, env_state_dim: int, action_dim: int) -> dict:
    """LeRobot features of an import (the same keys and dtypes as `lerobot_dfx.commands.demos.dataset_features`)."""
    return {
        OBS_STATE: {"dtype": "float32", "shape": (state_dim,), "names": None},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (env_state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }


def import_robomimic(cfg: RobomimicImportConfig, progress: bool = True) -> dict:
    """Convert `cfg.hdf5_path` into a LeRobotDataset in `cfg.output_dir`; returns a summary (demos, frames, ...)."""
    recheck(cfg)  # a config changed after it was made
    spec = get_task(cfg.task)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(cfg.output_dir)
    if out.exists() and not cfg.overwrite:
        raise ConfigError(f"{out} already exists; pass --overwrite=true to replace it or choose another --output_dir")
    expected_env = spec.kwargs["env_name"]
    n_arms = len(spec.kwargs.get("robots", ("Panda",)))
    arms = {m.group(1) for k in cfg.state_keys if (m := re.match(r"^robot(\d+)_", k))}
    if len(arms) < n_arms:
        log.warning("task %s has %d arms but state_keys %s cover %d; add the robot1_* keys for two-arm data",
                    cfg.task, n_arms, list(cfg.state_keys), len(arms))
    # Read and check the whole file before touching the output folder: a bad file leaves it as it was.
    names, demos, dims = _read_file(cfg, expected_env)
    if out.exists():
        shutil.rmtree(out)
    try:
        dataset = LeRobotDataset.create(
            repo_id=cfg.repo_id, fps=spec.fps, root=out, robot_type=spec.robot_type, use_videos=False,
            features=robomimic_features(dims["state"], dims["env_state"], dims["actions"]),
        )
        frames = 0
        for demo in tqdm(demos, desc=f"import {cfg.task}", disable=not progress, unit="demo", mininterval=2.0):
            length = demo["actions"].shape[0]
            for t in range(length):
                dataset.add_frame({
                    OBS_STATE: demo["state"][t],
                    OBS_ENV_STATE: demo["env_state"][t],
                    "action": demo["actions"][t],
                    "next.reward": demo["rewards"][t : t + 1],
                    "next.success": demo["rewards"][t : t + 1] > 0,
                    "next.done": np.array([t == length - 1]),
                    "task": spec.description,
                })
            with quiet_dataset_writes():  # no datasets `Map:` bar per episode
                dataset.save_episode()
            frames += length
        with quiet_dataset_writes():
            dataset.finalize()
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # no half-written dataset
        raise
    return {
        "dataset": str(out), "source": str(cfg.hdf5_path), "task": cfg.task, "env_name": dims["env_name"],
        "filter_key": cfg.filter_key or None, "episodes": len(demos), "frames": frames,
        "state_dim": dims["state"], "env_state_dim": dims["env_state"], "action_dim": dims["actions"],
        "demo_success_rate": float(np.mean([bool((d["rewards"] > 0).any()) for d in demos])),
        "demos": names,
    }
