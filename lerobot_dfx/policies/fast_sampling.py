"""Faster sampling of the frozen base, equal to LeRobot's to float32 rounding.

The built-in base's U-Net is small (272k parameters) and sampled at small batches (the fleet's 4 x 3 candidates,
ten eval envs, a learner batch of 128), so its time goes to per-op overhead and to one slow kernel, not to
arithmetic (scripts/bench_base_kernels.py):

- **Mish.** PyTorch's CPU Mish kernel is scalar, and so is its tanh (790 us on a [10, 128, 128] tensor where
  sigmoid takes 180 us and a multiply 30 us). mish(x) = x tanh(softplus(x)) is computed without either: with
  e = exp(x), tanh(log(1 + e)) = ((1 + e)^2 - 1) / ((1 + e)^2 + 1) = n / (n + 2), n = e (e + 2), so
  mish(x) = x n / (n + 2); x is clamped at softplus's own threshold of 20 inside exp (mish(x) = x there in float32,
  and e^2 stays finite). 176 us against 551 us for torch's mish on [128, 64, 8] activations; difference 1e-6.
- **Module overhead.** `TracedUNet` runs the U-Net as a frozen TorchScript trace (one graph instead of ~150 Python
  module calls per denoising step: 2.5 ms instead of 4.0 ms per call at B = 12). Tracing costs ~0.3 s, so it
  happens only once a base has made TRACE_AFTER eager U-Net calls (~60 samples of 4 DDIM steps, where the trace
  has paid for itself): a finetune traces in its first seconds, a short-lived base (a test, a quick eval) never
  pays for it. A finetune's evaluations neither count nor make the trace (`TracedUNet.uncounted`): the trace's
  float rounding differs from the eager U-Net's by ~1e-7, and were the evaluations' calls to move the switch, the
  evaluation's size would change what the run learns (tests/test_fair_learner.py). It traces with that call's
  inputs, checks the trace against the eager U-Net on them, and keeps the eager U-Net (with a warning) where
  tracing fails or disagrees. One trace per device and input signature; batch sizes vary freely. TorchScript is deprecated in torch 2.11 (its warnings are silenced here): when a torch
  drops it, tracing fails and sampling stays eager, as fast as before. torch.compile is not the replacement on
  CPU: its inductor kernels made this U-Net slower (74 ms against 42 ms eager at B = 128, one thread), and its
  compile time (~35 s) would dominate a short run.
- **Convolutions at small batches.** The collection's base calls (the fleet's 4 x 3 candidates plus the refreshed
  rows' a', B = 20) spend most of a U-Net call in oneDNN's convolution, ~270 us for a [20, 64, 4] input (kernel 5)
  where the same arithmetic as one matmul over im2col columns takes ~200 us. A trace for batches of at most
  MATMUL_CONV_MAX_BATCH rows on the CPU is made from a copy of the U-Net whose Conv1d layers compute that way
  (`MatmulConv1d`, the same weights); larger batches (a learner batch's 128 a') keep oneDNN's kernel, which is as
  fast or faster there (scripts/bench_base_kernels.py).
- **The DDIM step.** diffusers' DDIMScheduler.step recomputes its coefficients from alphas_cumprod with ~15 small
  tensor ops at every step (~0.3 ms, ~6% of a collection call). `FastDDIMScheduler` keeps them per timestep and
  applies the same ops in the same order to the sample (eta = 0, epsilon prediction: the sampling the frozen base
  does), so its result is the same to the bit; any other setting goes to diffusers' own step.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import warnings

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

logger = logging.getLogger(__name__)
SOFTPLUS_THRESHOLD = 20.0
TRACE_AFTER = 256  # eager U-Net calls before the trace (0.3 s to make, ~1.5 ms saved per call)
MATMUL_CONV_MAX_BATCH = 48  # rows: up to here a CPU trace runs its convolutions as matmuls (oneDNN even from 64)
TRACE_TOLERANCE = 1e-4  # largest |trace - eager| accepted on the first call's inputs (outputs are O(1) noise)


def mish(x: Tensor) -> Tensor:
    e = torch.exp(x.clamp(max=SOFTPLUS_THRESHOLD))
    n = e.add(2).mul_(e)  # (1 + e)^2 - 1
    return n.div_(n + 2).mul_(x)


class FastMish(nn.Mish):
    """nn.Mish computed by `mish` (a subclass, so isinstance checks and the module tree stay as they were)."""

    def forward(self, input: Tensor) -> Tensor:  # noqa: A002 - nn.Mish's signature
        return mish(input)


def use_fast_mish(module: nn.Module) -> int:
    """Replace every nn.Mish inside `module` by FastMish, in place; returns how many were replaced."""
    replaced = 0
    for parent in module.modules():
        for name, child in parent.named_children():
            if type(child) is nn.Mish:
                setattr(parent, name, FastMish())
                replaced += 1
    return replaced


def conv1d_as_matmul(conv: nn.Conv1d, x: Tensor) -> Tensor:
    """conv(x) for x [B, C, L] as one matmul over im2col columns (zero padding, groups 1, dilation 1)."""
    (k,), (stride,), (pad,) = conv.kernel_size, conv.stride, conv.padding
    if pad:
        x = F.pad(x, (pad, pad))
    cols = x.unfold(2, k, stride)  # [B, C, L_out, k], a view
    b, c, length, _ = cols.shape
    cols = cols.transpose(1, 2).reshape(b * length, c * k)
    weight = conv.weight.reshape(conv.out_channels, c * k).t()
    out = cols @ weight if conv.bias is None else torch.addmm(conv.bias, cols, weight)
    return out.view(b, length, -1).transpose(1, 2)


class MatmulConv1d(nn.Conv1d):
    """nn.Conv1d computed by `conv1d_as_matmul` (a subclass: the same parameters and state dict)."""

    def forward(self, input: Tensor) -> Tensor:  # noqa: A002 - nn.Conv1d's signature
        return conv1d_as_matmul(self, input)


def with_matmul_convs(module: nn.Module) -> tuple[nn.Module, int]:
    """A copy of `module` whose plain Conv1d layers (zero padding given as sizes, groups 1, dilation 1) are
    MatmulConv1d; returns (the copy, how many were switched)."""
    module, switched = copy.deepcopy(module), 0
    for m in module.modules():
        if (type(m) is nn.Conv1d and m.groups == 1 and m.dilation == (1,) and m.padding_mode == "zeros"
                and isinstance(m.padding, tuple)):
            m.__class__ = MatmulConv1d
            switched += 1
    return module, switched


class TracedUNet(nn.Module):
    """unet(x, timestep, global_cond) through a frozen TorchScript trace of `unet` (inference only: no gradients,
    the weights are baked in, so a trace is made again if the U-Net moves to another device). It stands in for the
    model's U-Net only during a sampling call (lerobot_internals.conditional_sample), so the policy's module tree
    and state dict never hold it."""

    def __init__(self, unet: nn.Module, trace_after: int = TRACE_AFTER, matmul_conv_max_batch: int = MATMUL_CONV_MAX_BATCH):
        super().__init__()
        self.unet, self.trace_after, self.matmul_conv_max_batch = unet, trace_after, matmul_conv_max_batch
        self._traces: dict[tuple, torch.jit.ScriptModule | None] = {}
        self._eager_calls: dict[tuple, int] = {}
        self.counting = True  # False inside `uncounted`: calls use a trace made already, never count or make one

    @contextlib.contextmanager
    def uncounted(self):
        """Calls that must not move the switch to the trace (a finetune's evaluations): they run the trace where one
        was made, else the eager U-Net, and neither count towards trace_after nor make the trace."""
        before, self.counting = self.counting, False
        try:
            yield
        finally:
            self.counting = before

    def forward(self, x: Tensor, timestep: Tensor, global_cond: Tensor | None = None) -> Tensor:
        timestep = torch.as_tensor(timestep, device=x.device)
        if timestep.ndim == 0:
            timestep = timestep.expand(x.shape[0])
        small = x.device.type == "cpu" and x.shape[0] <= self.matmul_conv_max_batch
        key = (x.device, x.dtype, timestep.dtype, global_cond is None, small)
        if self.counting and key not in self._traces and self._eager_calls.get(key, 0) >= self.trace_after:
            self._traces[key] = self._trace(x, timestep, global_cond, matmul_convs=small)
        trace = self._traces.get(key)
        if trace is None:
            if self.counting:
                self._eager_calls[key] = self._eager_calls.get(key, 0) + 1
            return self.unet(x, timestep, global_cond=global_cond)
        return trace(x, timestep) if global_cond is None else trace(x, timestep, global_cond)

    @torch.no_grad()
    def _trace(self, x: Tensor, timestep: Tensor, global_cond: Tensor | None, matmul_convs: bool = False):
        """A frozen trace of the U-Net (of its MatmulConv1d copy if `matmul_convs`), checked against the eager U-Net
        on the call's inputs; None where tracing fails or disagrees."""
        inputs = (x, timestep) if global_cond is None else (x, timestep, global_cond)
        try:
            net = with_matmul_convs(self.unet)[0] if matmul_convs else self.unet
            with warnings.catch_warnings():  # torch.jit's deprecation notices and the tracer's constant-shape notes
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                trace = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(net.eval(), inputs,
                                                                                          check_trace=False)))
            gap = (trace(*inputs) - self.unet(*inputs)).abs().max().item()
        except Exception as err:  # noqa: BLE001 - any tracing failure falls back to the eager U-Net
            logger.warning("the base's U-Net could not be traced (%s: %s); sampling runs it eagerly",
                           type(err).__name__, err)
            return None
        if not gap <= TRACE_TOLERANCE:
            logger.warning("the traced U-Net differs from the eager one by %.1e; sampling runs it eagerly", gap)
            return None
        return trace


@functools.cache
def fast_ddim_scheduler_class() -> type:
    """FastDDIMScheduler, a subclass of diffusers' DDIMScheduler (made at first use: importing diffusers costs
    seconds that commands which never load a base need not pay)."""
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler, DDIMSchedulerOutput

    class FastDDIMScheduler(DDIMScheduler):
        """DDIMScheduler whose deterministic step (eta = 0, epsilon prediction, no thresholding) reuses per-timestep
        coefficients computed as diffusers computes them; every other case is diffusers' own step."""

        def step(self, model_output: Tensor, timestep, sample: Tensor, eta: float = 0.0,
                 use_clipped_model_output: bool = False, generator=None, variance_noise: Tensor | None = None,
                 return_dict: bool = True):
            cfg = self.config
            if (eta != 0.0 or use_clipped_model_output or variance_noise is not None or not return_dict
                    or cfg.thresholding or cfg.prediction_type != "epsilon" or self.num_inference_steps is None):
                return super().step(model_output, timestep, sample, eta, use_clipped_model_output, generator,
                                    variance_noise, return_dict)
            sqrt_beta, sqrt_alpha, sqrt_alpha_prev, direction = self._coefficients(int(timestep))
            x0 = (sample - sqrt_beta * model_output) / sqrt_alpha
            if cfg.clip_sample:
                x0 = x0.clamp(-cfg.clip_sample_range, cfg.clip_sample_range)
            return DDIMSchedulerOutput(prev_sample=sqrt_alpha_prev * x0 + direction * model_output, pred_original_sample=x0)

        def _coefficients(self, timestep: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
            """(sqrt(1 - a_t), sqrt(a_t), sqrt(a_prev), sqrt(1 - a_prev - sigma_t^2)) as diffusers' step makes them."""
            cache = self.__dict__.setdefault("_step_coefficients", {})
            key = (timestep, self.num_inference_steps)
            if key not in cache:
                prev = timestep - self.config.num_train_timesteps // self.num_inference_steps
                alpha_prod_t = self.alphas_cumprod[timestep]
                alpha_prod_t_prev = self.alphas_cumprod[prev] if prev >= 0 else self.final_alpha_cumprod
                std_dev_t = 0.0 * self._get_variance(timestep, prev) ** 0.5  # eta = 0
                cache[key] = ((1 - alpha_prod_t) ** 0.5, alpha_prod_t ** 0.5, alpha_prod_t_prev ** 0.5,
                              (1 - alpha_prod_t_prev - std_dev_t**2) ** 0.5)
            return cache[key]

    return FastDDIMScheduler
