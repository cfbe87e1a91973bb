"""Processors of the flow policy: exactly LeRobot's default diffusion pipeline (normalize in, unnormalize out)."""

from lerobot.processor import make_default_pre_post_processors

from .configuration_flow import FlowMatchingConfig


def make_dfx_flow_pre_post_processors(config: FlowMatchingConfig, dataset_stats=None):
    """LeRobot's factory finds it by the policy type's name (make_<type>_pre_post_processors, type dfx_flow), so
    lerobot-train --policy.type=dfx_flow gets the same processors as `lerobot-dfx pretrain --model.type=flow`."""
    return make_default_pre_post_processors(config, dataset_stats)
