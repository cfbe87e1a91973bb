"""The batched critic ensemble equals K separate MLPs, and its heads are independent."""

from __future__ import annotations

import torch

from lerobot_dfx.agents.networks import EnsembleLayerNorm, EnsembleMLP, FastLayerNorm, FastTanh, mlp, set_fast_layers


def test_batched_ensemble_equals_each_head_as_a_separate_mlp():
    torch.manual_seed(0)
    ens = EnsembleMLP(k=5, in_dim=7, hidden=16, layers=3)
    x = torch.randn(9, 7)
    out = ens(x)
    assert out.shape == (9, 5)
    for k in range(5):
        torch.testing.assert_close(out[:, k], ens.head(k)(x).squeeze(-1), rtol=1e-5, atol=1e-5)
    # heads are initialised independently
    assert (out[:, 0] - out[:, 1]).abs().max() > 1e-3


def test_gradients_of_one_head_do_not_touch_the_others():
    torch.manual_seed(1)
    ens = EnsembleMLP(k=3, in_dim=4, hidden=8, layers=2)
    ens(torch.randn(6, 4))[:, 1].sum().backward()
    w = ens.net[0].weight.grad
    assert w[0].abs().sum() == 0 and w[2].abs().sum() == 0 and w[1].abs().sum() > 0


def test_per_head_inputs():
    ens = EnsembleMLP(k=2, in_dim=3, hidden=4, layers=1)
    x = torch.randn(2, 5, 3)
    out = ens(x)
    torch.testing.assert_close(out[:, 0], ens.head(0)(x[0]).squeeze(-1), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out[:, 1], ens.head(1)(x[1]).squeeze(-1), rtol=1e-5, atol=1e-5)


def _outputs_and_grads(net, x):
    x = x.clone().requires_grad_(True)
    out = net(x)
    grads = torch.autograd.grad((out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum(),
                                [x, *net.parameters()])
    return out.detach(), grads


def test_fast_layers_equal_pytorchs_own_forward_and_backward():
    """FastTanh and layer_norm_affine (the default) against nn.Tanh / nn.LayerNorm's kernels, same weights: the
    ensemble critic, the plain MLP (the actor) and per-head inputs, outputs and every gradient."""
    torch.manual_seed(3)
    cases = [(EnsembleMLP(k=4, in_dim=6, hidden=32, layers=3), torch.randn(17, 6)),
             (mlp(6, 32, 5, 3), torch.randn(17, 6)),
             (EnsembleMLP(k=2, in_dim=6, hidden=16, layers=2), torch.randn(2, 9, 6))]
    for net, x in cases:
        with torch.no_grad():  # affine weights away from their init, so their gradients are tested
            for m in net.modules():
                if isinstance(m, EnsembleLayerNorm | FastLayerNorm):
                    m.weight.add_(torch.randn_like(m.weight) * 0.3)
                    m.bias.add_(torch.randn_like(m.bias) * 0.3)
        fast = _outputs_and_grads(net, 3 * x)
        set_fast_layers(net, False)
        native = _outputs_and_grads(net, 3 * x)
        torch.testing.assert_close(fast[0], native[0], rtol=1e-5, atol=2e-6)
        for g_fast, g_native in zip(fast[1], native[1], strict=True):
            torch.testing.assert_close(g_fast, g_native, rtol=1e-4, atol=2e-5)


def test_fast_tanh_saturates_like_tanh():
    x = torch.tensor([-1e4, -30.0, -5.0, 0.0, 1e-8, 5.0, 30.0, 1e4, float("nan")])
    y = FastTanh()(x)
    torch.testing.assert_close(y[:-1], torch.tanh(x[:-1]), rtol=0, atol=3e-7)
    assert torch.isnan(y[-1])
    assert isinstance(FastTanh(), torch.nn.Tanh) and isinstance(FastLayerNorm(4), torch.nn.LayerNorm)
