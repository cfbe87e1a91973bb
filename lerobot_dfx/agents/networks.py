"""Networks: a plain MLP and a K-head ensemble MLP that evaluates all heads in one batched pass.

The ensemble stores each layer's weights as one [K, in, out] tensor and applies them with a batched matmul, so K
heads cost one kernel per layer instead of K (no Python loop over heads). Layers are Linear -> LayerNorm -> act,
as in DSRL's critics. Bias and matmul are one baddbmm, the per-head LayerNorm affine one addcmul (on 2 CPU cores
these elementwise passes cost as much as the matmuls at width 128; scripts/bench_learner.py).

**Fast layers** (on by default, `set_fast_layers(module, False)` gives PyTorch's own): on one CPU thread PyTorch's
tanh kernel costs 790 us on a [10, 128, 128] activation where sigmoid costs 180 us and a multiply 30 us, and its
LayerNorm forward 410 us where the same arithmetic written as mean / subtract / mean of squares / rsqrt costs
156 us. `FastTanh` computes tanh(x) = 2 sigmoid(2x) - 1 (backward through PyTorch's tanh_backward on the output)
and the LayerNorms run `layer_norm_affine`, one autograd function for normalization and affine with a hand-written
backward. Same math, float32 rounding apart (outputs 5e-7, gradients 5e-6 on fixed inputs; tests/test_networks.py).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class _Tanh(torch.autograd.Function):
    """tanh(x) = 2 sigmoid(2x) - 1; d tanh = 1 - tanh^2, from the saved output."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        y = torch.sigmoid(x * 2).mul_(2).sub_(1)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


class _LayerNormAffine(torch.autograd.Function):
    """LayerNorm over the last dim, then weight * x_hat + bias (weight and bias broadcast against x)."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, eps: float) -> Tensor:
        centred = x - x.mean(-1, keepdim=True)
        rstd = torch.rsqrt(centred.square().mean(-1, keepdim=True).add_(eps))
        x_hat = centred.mul_(rstd)
        ctx.save_for_backward(x_hat, rstd, weight)
        return torch.addcmul(bias, x_hat, weight)

    @staticmethod
    def backward(ctx, grad: Tensor):
        x_hat, rstd, weight = ctx.saved_tensors
        grad_weight = (grad * x_hat).sum_to_size(weight.shape) if ctx.needs_input_grad[1] else None
        grad_bias = grad.sum_to_size(weight.shape) if ctx.needs_input_grad[2] else None
        grad_x = None
        if ctx.needs_input_grad[0]:  # d x_hat -> d x: rstd (g - mean(g) - x_hat mean(g x_hat))
            g = grad * weight
            grad_x = (g - g.mean(-1, keepdim=True)).sub_(x_hat * (g * x_hat).mean(-1, keepdim=True)).mul_(rstd)
        return grad_x, grad_weight, grad_bias, None


def layer_norm_affine(x: Tensor, weight: Tensor, bias: Tensor, eps: float = 1e-5) -> Tensor:
    return _LayerNormAffine.apply(x, weight, bias, eps)


class FastTanh(nn.Tanh):
    """nn.Tanh through `_Tanh` (`fast = False`: PyTorch's kernel). A subclass: isinstance checks stay true."""

    fast = True

    def forward(self, input: Tensor) -> Tensor:  # noqa: A002 - nn.Tanh's signature
        return _Tanh.apply(input) if self.fast else torch.tanh(input)


class FastLayerNorm(nn.LayerNorm):
    """nn.LayerNorm (last dim, affine) through `layer_norm_affine` (`fast = False`: PyTorch's kernel)."""

    fast = True

    def forward(self, input: Tensor) -> Tensor:  # noqa: A002 - nn.LayerNorm's signature
        if self.fast and self.elementwise_affine and self.bias is not None and len(self.normalized_shape) == 1:
            return layer_norm_affine(input, self.weight, self.bias, self.eps)
        return super().forward(input)


def set_fast_layers(module: nn.Module, enabled: bool) -> None:
    """Switch every fast layer in `module` to its fast path or to PyTorch's own kernels (benchmarks' baseline)."""
    for m in module.modules():
        if isinstance(m, FastTanh | FastLayerNorm | EnsembleLayerNorm):
            m.fast = enabled


ACTIVATIONS = {"tanh": FastTanh, "relu": nn.ReLU, "mish": nn.Mish}


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int, activation: str = "tanh", layer_norm: bool = True) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden)] + ([FastLayerNorm(hidden)] if layer_norm else []) + [ACTIVATIONS[activation]()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


class EnsembleLinear(nn.Module):
    """K independent linear maps: x [K, B, in] -> [K, B, out] (x [B, in] is shared by all heads)."""

    def __init__(self, k: int, in_dim: int, out_dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(k, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(k, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default init, per head
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim == 2:  # a shared input: a broadcast view per head (no copy), one fused bias + bmm kernel
            x = x.expand(self.weight.shape[0], -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over features with a separate affine transform per head (`layer_norm_affine`; `fast = False`:
    PyTorch's layer_norm and addcmul)."""

    fast = True

    def __init__(self, k: int, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(k, 1, dim))
        self.bias = nn.Parameter(torch.zeros(k, 1, dim))
        self.dim = dim

    def forward(self, x: Tensor) -> Tensor:
        if self.fast:
            return layer_norm_affine(x, self.weight, self.bias)
        return torch.addcmul(self.bias, torch.nn.functional.layer_norm(x, (self.dim,)), self.weight)  # one pass


class EnsembleMLP(nn.Module):
    """K MLP heads Q_1..Q_K computed together: input [B, in] (or [K, B, in]) -> output [B, K] (out_dim 1, critics)
    or [K, B, out_dim] (vector heads, e.g. Plan2Explore's dynamics ensemble)."""

    def __init__(self, k: int, in_dim: int, hidden: int, layers: int, activation: str = "tanh", layer_norm: bool = True,
                 out_dim: int = 1):
        super().__init__()
        if k < 1:
            raise ValueError(f"ensemble size must be >= 1, got {k}")
        self.k, self.out_dim = k, out_dim
        mods: list[nn.Module] = []
        d = in_dim
        for _ in range(layers):
            mods += [EnsembleLinear(k, d, hidden)] + ([EnsembleLayerNorm(k, hidden)] if layer_norm else [])
            mods.append(ACTIVATIONS[activation]())
            d = hidden
        mods.append(EnsembleLinear(k, d, out_dim))
        self.net = nn.Sequential(*mods)

    def forward(self, x: Tensor) -> Tensor:
        out = self.net(x)
        return out.squeeze(-1).transpose(0, 1) if self.out_dim == 1 else out  # [K, B, 1] -> [B, K]

    def head(self, index: int) -> nn.Module:
        """Head `index` as an ordinary nn.Sequential (same weights, copied): for tests and loop baselines."""
        mods = []
        for m in self.net:
            if isinstance(m, EnsembleLinear):
                lin = nn.Linear(m.weight.shape[1], m.weight.shape[2])
                lin.weight.data.copy_(m.weight.data[index].T)
                lin.bias.data.copy_(m.bias.data[index, 0])
                mods.append(lin)
            elif isinstance(m, EnsembleLayerNorm):
                ln = nn.LayerNorm(m.dim)
                ln.weight.data.copy_(m.weight.data[index, 0])
                ln.bias.data.copy_(m.bias.data[index, 0])
                mods.append(ln)
            else:
                mods.append(type(m)())
        return nn.Sequential(*mods)
