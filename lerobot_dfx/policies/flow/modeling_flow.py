"""Flow-matching action policy built on LeRobot's diffusion conditioning (observation encoders + 1D U-Net).

Training (rectified flow): x_t = (1 - t) w + t a with w ~ N(0, I) and the demonstrated chunk a, t ~ U(0, 1);
the U-Net regresses the velocity a - w. Sampling: Euler integration of dx/dt = v(x, t) from x_0 = w.
"""

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.diffusion.modeling_diffusion import DiffusionModel, DiffusionPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor

from .configuration_flow import FlowMatchingConfig


class FlowMatchingModel(DiffusionModel):
    config: FlowMatchingConfig

    def velocity(self, x: Tensor, t: Tensor, global_cond: Tensor) -> Tensor:
        return self.unet(x, t * self.config.time_embedding_scale, global_cond=global_cond)

    def conditional_sample(self, batch_size, global_cond=None, generator=None, noise=None) -> Tensor:
        if noise is None:
            noise = torch.randn(
                (batch_size, self.config.horizon, self.config.action_feature.shape[0]),
                device=global_cond.device,
                dtype=global_cond.dtype,
                generator=generator,
            )
        steps = self.num_inference_steps
        dt = 1.0 / steps
        x = noise
        for i in range(steps):
            t = torch.full(x.shape[:1], i * dt, device=x.device, dtype=x.dtype)
            x = x + dt * self.velocity(x, t, global_cond)
        return x

    def compute_loss(self, batch: dict[str, Tensor]) -> Tensor:
        global_cond = self._prepare_global_conditioning(batch)
        a = batch[ACTION]
        w = torch.randn_like(a)
        t = torch.rand(a.shape[0], device=a.device, dtype=a.dtype)
        x_t = (1 - t)[:, None, None] * w + t[:, None, None] * a
        loss = F.mse_loss(self.velocity(x_t, t, global_cond), a - w, reduction="none")
        if self.config.do_mask_loss_for_padding and "action_is_pad" in batch:
            mask = (~batch["action_is_pad"]).unsqueeze(-1)
            return (loss * mask).sum() / (mask.sum() * loss.shape[-1]).clamp_min(1)
        return loss.mean()


class FlowMatchingPolicy(DiffusionPolicy):
    """LeRobot `PreTrainedPolicy` with the diffusion policy's interface; only the generative process differs."""

    config_class = FlowMatchingConfig
    name = "dfx_flow"

    def __init__(self, config: FlowMatchingConfig, **kwargs):
        super().__init__(config, **kwargs)
        self.diffusion = FlowMatchingModel(config)
