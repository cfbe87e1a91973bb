"""Processors of a finetuned policy: its base's (normalize the observation in, unnormalize the action out).

A finetuned folder holds the base's `policy_preprocessor.json` / `policy_postprocessor.json` and their state files
at its top level, so `lerobot.policies.factory.make_pre_post_processors(config, pretrained_path=folder)` (what
lerobot-eval calls) loads them as for any LeRobot policy. `make_dfx_finetuned_pre_post_processors` is the
naming-convention factory LeRobot uses when there is no pretrained path: LeRobot's default pipeline, the one
`lerobot-dfx pretrain` writes for the base.
"""

from __future__ import annotations

from pathlib import Path

from lerobot.processor import make_default_pre_post_processors

from .configuration_dfx_finetuned import DfxFinetunedConfig


def make_dfx_finetuned_pre_post_processors(config: DfxFinetunedConfig, dataset_stats=None):
    return make_default_pre_post_processors(config, dataset_stats)


def load_dfx_finetuned_processors(folder: str | Path, device: str | None = None):
    """The (pre, post) processors stored in a finetuned folder (the base's), optionally moved to `device`."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(folder)
    overrides = {"device_processor": {"device": device}} if device else {}
    return make_pre_post_processors(config, pretrained_path=str(folder), preprocessor_overrides=overrides)
