"""The noise actor starts as the prior: state-independent samples with the variance of the base's N(0, I) noise."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_dfx.agents.dsrl import LOG_STD_MAX, NoiseActor, prior_log_std


@pytest.mark.parametrize("b", [1.5, 2.5, 4.0])
def test_prior_sigma_gives_the_variance_of_standard_noise(b):
    sigma = math.exp(prior_log_std(b))
    u = sigma * torch.randn(400_000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert (b * torch.tanh(u)).var().item() == pytest.approx(1.0, abs=0.01)  # Monte Carlo vs the quadrature


def test_a_magnitude_too_small_for_unit_variance_gets_the_widest_sigma():
    assert prior_log_std(1.0) == LOG_STD_MAX  # b tanh(u) has variance < b^2 = 1 for every sigma


def test_the_untrained_actor_is_the_same_distribution_at_every_state():
    torch.manual_seed(0)
    actor = NoiseActor(obs_dim=6, noise_dim=8, hidden=16, layers=2, b=1.5)
    s = torch.randn(5, 6) * 10
    mu, log_std = actor._dist(s)
    assert torch.equal(mu, torch.zeros_like(mu)) and torch.allclose(log_std, torch.full_like(log_std, prior_log_std(1.5)))
    w, _ = actor(s.repeat(4000, 1), generator=torch.Generator().manual_seed(1))
    assert w.var(0).mean().item() == pytest.approx(1.0, abs=0.05) and w.mean().abs().max().item() < 0.1
    default = NoiseActor(obs_dim=6, noise_dim=8, hidden=16, layers=2, b=1.5, init="default")
    assert not torch.equal(default._dist(s)[0], torch.zeros(5, 8))  # the reference's init: mu depends on s


def test_the_prior_actor_still_learns():
    torch.manual_seed(0)
    actor = NoiseActor(obs_dim=3, noise_dim=2, hidden=16, layers=1, b=1.5)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    s = torch.randn(64, 3)
    for _ in range(50):  # pull the noise towards +1 in its first dimension
        w, _ = actor(s)
        loss = (w[:, 0] - 1.0).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert actor._dist(s)[0][:, 0].mean().item() > 0.3
