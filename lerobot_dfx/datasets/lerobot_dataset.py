"""Loading LeRobotDatasets for BC pretraining, with clear errors, and in-memory training windows.

`ChunkWindows` reproduces what LeRobot's `delta_timestamps` give a diffusion policy (observations at
t-(n_obs-1)..t, actions at t-(n_obs-1)..t-(n_obs-1)+horizon-1, indices clamped to the episode with an
`action_is_pad` mask) but gathers whole batches with tensor indexing: per-item `__getitem__` calls would cost
more than the small U-Net's training step on a CPU.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import torch
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor

from lerobot_dfx.errors import DatasetError, FeatureMismatchError


@contextmanager
def quiet_dataset_writes():
    """The datasets library draws a `Map:` progress bar at every LeRobotDataset.save_episode: off while a dataset
    is written under a lerobot-dfx command without --verbose, as it was afterwards."""
    import datasets

    from lerobot_dfx.cli import console_is_quiet

    if not console_is_quiet() or datasets.utils.are_progress_bars_disabled():
        yield
        return
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        datasets.enable_progress_bars()


def load_dataset(repo_id: str, root: str | None):
    """A LeRobotDataset from a local folder (root) or the Hub/cache (root None), validated for BC."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if root is not None:
        info = Path(root) / "meta" / "info.json"
        if not Path(root).is_dir():
            raise DatasetError(f"dataset folder {root} does not exist; record one with `lerobot-dfx demos`")
        if not info.is_file():
            raise DatasetError(f"{root} is not a LeRobotDataset (v3): {info} is missing")
    try:
        dataset = LeRobotDataset(repo_id, root=root)
    except DatasetError:
        raise
    except Exception as err:
        where = root if root is not None else f"the Hub id {repo_id!r} (offline: pass --dataset.root=<local folder>)"
        raise DatasetError(f"could not load the LeRobotDataset at {where}: {type(err).__name__}: {err}") from err
    validate_dataset(dataset)
    return dataset


def validate_dataset(dataset) -> None:
    features = dataset.meta.features
    if dataset.meta.total_episodes == 0 or dataset.meta.total_frames == 0 or len(dataset.hf_dataset) == 0:
        raise DatasetError(f"dataset {dataset.root} is empty (0 episodes); record demos first")
    missing = [k for k in (OBS_STATE, ACTION) if k not in features]
    has_images = any(k.startswith("observation.image") for k in features)
    if OBS_ENV_STATE not in features and not has_images:
        missing.append(f"{OBS_ENV_STATE} (or an observation.images.* camera)")
    if missing:
        raise DatasetError(
            f"dataset {dataset.root} lacks the features a diffusion policy needs: {', '.join(missing)}; "
            f"it has: {', '.join(sorted(features))}"
        )
    for key in (OBS_STATE, OBS_ENV_STATE, ACTION):
        if key in features and key not in dataset.meta.stats:
            raise DatasetError(f"dataset {dataset.root} has no statistics for {key} (meta/stats.json is malformed)")


def check_dataset_fits_base(dataset, base, what: str = "demo dataset") -> None:
    """FeatureMismatchError naming the dataset when its observation/action features are not the base's.

    `base` is a `FrozenBase`; `what` names the dataset in the message (e.g. "demo dataset (--demos.root)").
    """
    features, problems = dataset.meta.features, []
    for key, expected in base.feature_shapes().items():
        if key not in features:
            problems.append(f"{key}: the base expects {expected}, the dataset has no such feature")
        elif len(expected) == 1 and tuple(features[key]["shape"]) != tuple(expected):  # images: stored HWC or CHW
            problems.append(f"{key}: the base expects {tuple(expected)}, the dataset has {tuple(features[key]['shape'])}")
    if problems:
        raise FeatureMismatchError(f"{what} {dataset.root} does not fit the base: " + "; ".join(problems)
                                   + " (use demos recorded on the task the base was pretrained on)")


class ChunkWindows:
    """All training windows of a state-only LeRobotDataset, held in memory as tensors."""

    def __init__(self, dataset, n_obs_steps: int, horizon: int, obs_keys: tuple[str, ...] = (OBS_STATE, OBS_ENV_STATE)):
        hf = dataset.hf_dataset.with_format("torch")[:]  # {column: stacked tensor}
        self.obs_keys = tuple(k for k in obs_keys if k in dataset.meta.features)
        self.columns = {k: hf[k].float() for k in (*self.obs_keys, ACTION)}
        for key, column in self.columns.items():
            if not torch.isfinite(column).all():
                raise DatasetError(f"dataset {dataset.root} holds NaN or infinite values in {key}")
        episode = hf["episode_index"].long().reshape(-1)
        n = episode.shape[0]
        # First and last frame index of each frame's episode (frames of an episode are contiguous).
        change = torch.ones(n, dtype=torch.bool)
        change[1:] = episode[1:] != episode[:-1]
        starts = torch.nonzero(change).reshape(-1)
        ends = torch.cat([starts[1:], torch.tensor([n])]) - 1
        run = torch.cumsum(change.long(), 0) - 1
        self.first, self.last = starts[run], ends[run]
        self.n_obs_steps, self.horizon = n_obs_steps, horizon
        self.obs_offsets = torch.arange(1 - n_obs_steps, 1)
        self.action_offsets = torch.arange(1 - n_obs_steps, 1 - n_obs_steps + horizon)

    def __len__(self) -> int:
        return self.first.shape[0]

    def gather(self, index: Tensor) -> dict[str, Tensor]:
        first, last = self.first[index, None], self.last[index, None]
        obs_idx = torch.maximum(torch.minimum(index[:, None] + self.obs_offsets, last), first)
        raw_act = index[:, None] + self.action_offsets
        act_idx = torch.maximum(torch.minimum(raw_act, last), first)
        batch = {k: self.columns[k][obs_idx] for k in self.obs_keys}
        batch[ACTION] = self.columns[ACTION][act_idx]
        batch["action_is_pad"] = (raw_act < first) | (raw_act > last)
        return batch

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, Tensor]:
        return self.gather(torch.randint(len(self), (batch_size,), generator=generator))
