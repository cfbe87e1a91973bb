"""Config types several commands share, and the built-in default paths (the embedded task's base and demos)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_dfx.validation import non_empty, require

# Where the built-in task's base and demos live (made on the fly by the main job when missing).
BUILTIN_BASE = "outputs/bases/two_route"
BUILTIN_DATASET_ROOT = "outputs/demos/two_route"
# How a finetuned policy acts: a sample of its actor, or the actor's mode (see policies/finetuned.py).
POLICY_MODES = ("stochastic", "deterministic")


@dataclass
class PolicyRef:
    # Policy folder (written by `lerobot-dfx pretrain` or `finetune`) or a Hub id (offline: from the HF cache).
    path: str = BUILTIN_BASE
    # Hub revision (branch, tag or commit) when path is a Hub id.
    revision: str | None = None

    def __post_init__(self):
        non_empty(self, "path")


@dataclass
class DatasetConfig:
    # Dataset repo id (a Hub id such as 'lerobot/pusht', or the local name stored in the dataset's metadata).
    repo_id: str = "local/two_route"
    # Local dataset folder. Leave empty (root=null) to load repo_id from the Hub or its offline cache.
    root: str | None = BUILTIN_DATASET_ROOT

    def __post_init__(self):
        non_empty(self, "repo_id")
        require(self, "root", not (self.root and Path(self.root).expanduser().is_file()),
                "a LeRobotDataset folder (or null: load repo_id from the Hub), not a file")
