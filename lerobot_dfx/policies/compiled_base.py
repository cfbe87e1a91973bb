"""The frozen base's U-Net through torch.compile, for GPUs (opt-in: `lerobot-dfx finetune --compile_base=true`).

On a GPU the frozen base's calls are bound by kernel launches, not arithmetic: a call of the CPU-sized U-Net is
~150 small kernels per denoising step, and the paper-exact learner makes such calls at every gradient step.
torch.compile's mode "reduce-overhead" captures each call shape as a CUDA graph and replays its kernels at once.
On the CPU the traced U-Net (lerobot_dfx.policies.fast_sampling) stays the default: inductor's kernels made this
U-Net slower there (74 ms against 42 ms eager at B = 128, one thread) and compiling costs ~35 s a run; compiled on the CPU,
it runs inductor's default mode.

Batches are padded up to the next of `bucket(rows)`'s sizes (16, 32, 64, ... rows), so a run compiles (on CUDA,
captures) a few shapes instead of one per batch size: the collection's fleet, an evaluation's shrinking batches,
the learner's 128 a'. The U-Net treats rows independently (its convolutions, GroupNorm and FiLM are per row), so
the real rows' outputs do not depend on the padding beyond kernel rounding (tests/test_compiled_base.py: within
1e-5 of the eager U-Net).

Fallback: where compiling or a compiled call fails, a warning, and the U-Net runs eagerly for the rest of the run.
"""

from __future__ import annotations

import contextlib
import logging

import torch
from torch import Tensor, nn

logger = logging.getLogger(__name__)
SMALLEST_BUCKET = 16
LARGEST_POWER_BUCKET = 512  # beyond it, buckets are multiples of it


def bucket(rows: int) -> int:
    """The padded batch size for `rows` rows: the next power of two from SMALLEST_BUCKET on, then multiples of
    LARGEST_POWER_BUCKET."""
    if rows > LARGEST_POWER_BUCKET:
        return -(-rows // LARGEST_POWER_BUCKET) * LARGEST_POWER_BUCKET
    size = SMALLEST_BUCKET
    while size < rows:
        size *= 2
    return size


def pad_rows(x: Tensor, rows: int) -> Tensor:
    """x with zero rows appended up to `rows` rows."""
    if x.shape[0] == rows:
        return x
    return torch.cat([x, x.new_zeros((rows - x.shape[0], *x.shape[1:]))])


class CompiledUNet(nn.Module):
    """unet(x, timestep, global_cond) through torch.compile on batches padded to `bucket` sizes; eager after a
    failure. backend: torch.compile's ("inductor"; "eager" runs TorchDynamo's capture without code generation,
    which the tests use). It stands in for the model's U-Net only during a sampling call, as TracedUNet does."""

    def __init__(self, unet: nn.Module, backend: str = "inductor"):
        super().__init__()
        self.unet, self.backend = unet, backend
        self._compiled = None
        self.failed = False

    def uncounted(self):
        """TracedUNet's context for evaluation calls: here a no-op, the compiled U-Net is used from the first call
        whatever calls come first, so the evaluations cannot change what a run learns."""
        return contextlib.nullcontext()

    def _compile(self, device: torch.device):
        options = {}
        if self.backend == "inductor":
            options["mode"] = "reduce-overhead" if device.type == "cuda" else "default"
        return torch.compile(self.unet, backend=self.backend, dynamic=False, **options)

    def forward(self, x: Tensor, timestep: Tensor, global_cond: Tensor | None = None) -> Tensor:
        if self.failed:
            return self.unet(x, timestep, global_cond=global_cond)
        timestep = torch.as_tensor(timestep, device=x.device)
        if timestep.ndim == 0:
            timestep = timestep.expand(x.shape[0])
        rows, padded = x.shape[0], bucket(x.shape[0])
        inputs = (pad_rows(x, padded), torch.cat([timestep, timestep[-1:].expand(padded - rows)]))
        cond = None if global_cond is None else pad_rows(global_cond, padded)
        try:
            if self._compiled is None:
                self._compiled = self._compile(x.device)
            out = self._compiled(*inputs, global_cond=cond)
        except Exception as err:  # noqa: BLE001 - any compile or run failure falls back to the eager U-Net
            logger.warning("the base's U-Net could not be compiled (%s: %s); sampling runs it eagerly",
                           type(err).__name__, err)
            self.failed = True
            return self.unet(x, timestep, global_cond=global_cond)
        return out[:rows].clone()  # a CUDA graph's output is overwritten by its next replay
