"""Networks: a plain MLP and a K-head ensemble MLP that evaluates all heads in one batched pass.

The ensemble stores each layer's weights as one [K, in, out] tensor and applies them with a batched matmul, so K
heads cost one kernel per layer instead of K (no Python loop over heads). Layers are Linear -> LayerNorm -> act,
as in DSRL's critics. Bias and matmul are one baddbmm, the per-head LayerNorm affine one addcmul (on 2 CPU cores
these elementwise passes cost as much as the matmuls at width 128; scripts/bench_learner.py).

**Fast tanh** (on by default, `set_fast_layers(module, False)` gives PyTorch's own): on one CPU thread PyTorch's
tanh kernel costs 790 us on a [10, 128, 128] activation where sigmoid costs 180 us and a multiply 30 us, so
`FastTanh` computes tanh(x) = 2 sigmoid(2x) - 1 (backward through PyTorch's tanh_backward on the output) on
activations of at least FAST_TANH_MIN_SIZE elements; below that the autograd function's own overhead costs more
than it saves (forward + backward measured: 309 vs 233 us at 20k elements, 408 vs 563 us at 82k). Same math,
float32 rounding apart (tests/test_networks.py). A LayerNorm + affine written as one autograd function in plain
ops was tried and dropped: no faster than PyTorch's layer_norm + addcmul once the allocator is set
(lerobot_dfx/allocator.py).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

FAST_TANH_MIN_SIZE = 40_960  # elements: below, PyTorch's tanh kernel is faster than the autograd function


class _Tanh(torch.autograd.Function):
    """tanh(x) = 2 sigmoid(2x) - 1; d tanh = 1 - tanh^2, from the saved output."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        y = (x * 2).sigmoid_().mul_(2).sub_(1)  # one new tensor, the rest in place
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


class FastTanh(nn.Tanh):
    """nn.Tanh through `_Tanh` on large activations (`fast = False`: always PyTorch's kernel). A subclass:
    isinstance checks stay true."""

    fast = True

    def forward(self, input: Tensor) -> Tensor:  # noqa: A002 - nn.Tanh's signature
        if self.fast and input.numel() >= FAST_TANH_MIN_SIZE:
            return _Tanh.apply(input)
        return torch.tanh(input)


def set_fast_layers(module: nn.Module, enabled: bool) -> None:
    """Switch every FastTanh in `module` to its fast path or to PyTorch's own kernel (benchmarks' baseline)."""
    for m in module.modules():
        if isinstance(m, FastTanh):
            m.fast = enabled


ACTIVATIONS = {"tanh": FastTanh, "relu": nn.ReLU, "mish": nn.Mish}


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int, activation: str = "tanh", layer_norm: bool = True) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden)] + ([nn.LayerNorm(hidden)] if layer_norm else []) + [ACTIVATIONS[activation]()]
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

    def forward(self, x: Tensor, heads: Tensor | None = None) -> Tensor:
        """heads: indices of the heads to compute (x then [len(heads), B, in] or shared), None: all."""
        weight, bias = (self.weight, self.bias) if heads is None else (self.weight[heads], self.bias[heads])
        if x.ndim == 2:  # a shared input: a broadcast view per head (no copy), one fused bias + bmm kernel
            x = x.expand(weight.shape[0], -1, -1)
        return torch.baddbmm(bias, x, weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over features with a separate affine transform per head."""

    def __init__(self, k: int, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(k, 1, dim))
        self.bias = nn.Parameter(torch.zeros(k, 1, dim))
        self.dim = dim

    def forward(self, x: Tensor, heads: Tensor | None = None) -> Tensor:
        weight, bias = (self.weight, self.bias) if heads is None else (self.weight[heads], self.bias[heads])
        return torch.addcmul(bias, torch.nn.functional.layer_norm(x, (self.dim,)), weight)  # one pass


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

    def forward(self, x: Tensor, heads: Tensor | None = None) -> Tensor:
        """heads: the indices of the heads to compute (e.g. the TD target's random pair), in that order: the output
        has len(heads) columns (or leading heads); None: all K."""
        if heads is None:
            out = self.net(x)
        else:
            out = x
            for m in self.net:
                out = m(out, heads) if isinstance(m, EnsembleLinear | EnsembleLayerNorm) else m(out)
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
