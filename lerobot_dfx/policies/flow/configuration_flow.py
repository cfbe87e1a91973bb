"""Configuration of the flow-matching action policy (the paper's Tool Hang base: chunk 8, 10 Euler steps)."""

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig


@PreTrainedConfig.register_subclass("dfx_flow")
@dataclass
class FlowMatchingConfig(DiffusionConfig):
    """A LeRobot diffusion policy's observation conditioning and U-Net, trained by (rectified) flow matching.

    Every DiffusionConfig field keeps its meaning; the noise-scheduler fields are unused. Sampling integrates the
    learned velocity field with `num_inference_steps` Euler steps from the given initial noise (t=0) to an
    action chunk (t=1), so it is deterministic in the noise, which is what DSRL needs.
    """

    num_inference_steps: int | None = 10
    # The U-Net's timestep embedding expects diffusion-step-sized inputs: t in [0, 1] is scaled by this.
    time_embedding_scale: float = 100.0

    def __post_init__(self):
        super().__post_init__()
        if self.num_inference_steps is not None and self.num_inference_steps < 1:
            raise ValueError(f"`num_inference_steps` must be >= 1 for Euler integration, got {self.num_inference_steps}")
