"""Processors of the flow policy: exactly LeRobot's default diffusion pipeline (normalize in, unnormalize out)."""

from lerobot.processor import make_default_pre_post_processors

from .configuration_flow import FlowMatchingConfig


def make_flow_pre_post_processors(config: FlowMatchingConfig, dataset_stats=None):
    return make_default_pre_post_processors(config, dataset_stats)
