"""The batched critic ensemble equals K separate MLPs, and its heads are independent."""

from __future__ import annotations

import torch

from lerobot_dfx.agents.networks import EnsembleMLP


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
