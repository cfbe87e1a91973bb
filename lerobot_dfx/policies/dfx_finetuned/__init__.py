"""The `dfx_finetuned` LeRobot policy: a frozen base plus the DSRL-NA or ResFiT actor of `lerobot-dfx finetune`.

Importing this package registers the config type with LeRobot (so does the `lerobot_policy_dfx` plugin that
lerobot-eval / lerobot-train discover on their own).
"""

from lerobot_dfx.policies.flow import FlowMatchingConfig  # noqa: F401  (bases of type dfx_flow)

from .configuration_dfx_finetuned import DfxFinetunedConfig
from .modeling_dfx_finetuned import DfxFinetunedPolicy, make_agent
from .processor_dfx_finetuned import load_dfx_finetuned_processors, make_dfx_finetuned_pre_post_processors

__all__ = ["DfxFinetunedConfig", "DfxFinetunedPolicy", "load_dfx_finetuned_processors", "make_agent",
           "make_dfx_finetuned_pre_post_processors"]
