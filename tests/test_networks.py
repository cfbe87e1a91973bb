"""The batched critic ensemble equals K separate MLPs, and its heads are independent."""

from __future__ import annotations

import torch

from lerobot_dfx.agents.networks import FAST_TANH_MIN_SIZE, EnsembleMLP, FastTanh, mlp, set_fast_layers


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


def test_fast_tanh_equals_pytorchs_tanh_forward_and_backward():
    """FastTanh (the default) against nn.Tanh's kernel, same weights: the ensemble critic at a size where the fast
    path runs (4 heads x 100 rows x 128 >= FAST_TANH_MIN_SIZE), the plain MLP, per-head inputs; outputs and every
    gradient."""
    torch.manual_seed(3)
    cases = [(EnsembleMLP(k=4, in_dim=6, hidden=128, layers=3), torch.randn(100, 6)),
             (mlp(6, 512, 5, 2), torch.randn(100, 6)),
             (EnsembleMLP(k=2, in_dim=6, hidden=256, layers=2), torch.randn(2, 90, 6))]
    for net, x in cases:
        assert all(n >= FAST_TANH_MIN_SIZE for n in _tanh_input_sizes(net, x))  # the fast path is what is tested
        fast = _outputs_and_grads(net, 3 * x)
        set_fast_layers(net, False)
        native = _outputs_and_grads(net, 3 * x)
        torch.testing.assert_close(fast[0], native[0], rtol=1e-5, atol=2e-6)
        for g_fast, g_native in zip(fast[1], native[1], strict=True):
            torch.testing.assert_close(g_fast, g_native, rtol=1e-4, atol=2e-5)


def _tanh_input_sizes(net, x) -> list[int]:
    sizes = []
    hooks = [m.register_forward_hook(lambda _m, inp, _out: sizes.append(inp[0].numel()))
             for m in net.modules() if isinstance(m, FastTanh)]
    with torch.no_grad():
        net(x)
    for h in hooks:
        h.remove()
    return sizes


def test_fast_tanh_saturates_like_tanh_and_small_inputs_take_pytorchs_kernel():
    x = torch.tensor([-1e4, -30.0, -5.0, 0.0, 1e-8, 5.0, 30.0, 1e4, float("nan")]).repeat(FAST_TANH_MIN_SIZE)
    y = FastTanh()(x)
    torch.testing.assert_close(y[:8], torch.tanh(x[:8]), rtol=0, atol=3e-7)
    assert torch.isnan(y[8])
    small = torch.linspace(-3, 3, 11)
    assert torch.equal(FastTanh()(small), torch.tanh(small))  # below the threshold: the very same kernel
    assert isinstance(FastTanh(), torch.nn.Tanh)


def test_a_subset_of_heads_computes_those_heads_only():
    """EnsembleMLP(x, heads): the columns `heads` of the full output, in the given order, for a shared input and for
    per-head inputs (vector heads too), with gradients only on the chosen heads' parameters."""
    torch.manual_seed(0)
    net = EnsembleMLP(5, 6, 16, 2)
    x, heads = torch.randn(7, 6), torch.tensor([3, 1])
    torch.testing.assert_close(net(x, heads), net(x)[:, heads])
    vec, chosen = EnsembleMLP(4, 6, 16, 2, out_dim=3), torch.tensor([2, 0])
    xs = torch.randn(2, 7, 6)  # one input per chosen head
    full = torch.zeros(4, 7, 6).index_copy(0, chosen, xs)  # the same inputs at those heads of a full pass
    torch.testing.assert_close(vec(xs, chosen), vec(full)[chosen])
    net(x, heads).sum().backward()
    grad = net.net[0].weight.grad
    assert grad[heads].abs().sum() > 0 and grad[[0, 2, 4]].abs().sum() == 0
