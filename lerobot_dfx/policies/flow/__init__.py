from .configuration_flow import FlowMatchingConfig
from .modeling_flow import FlowMatchingPolicy
from .processor_flow import make_dfx_flow_pre_post_processors

__all__ = ["FlowMatchingConfig", "FlowMatchingPolicy", "make_dfx_flow_pre_post_processors"]
