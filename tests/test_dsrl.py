"""DSRL-NA agent: the squashed, scaled actor's density, TD targets, distillation, frozen base, Polyak."""

from __future__ import annotations

import copy

import torch
from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent, NoiseActor
from lerobot_dfx.policies.finetuned import agent_dims


def test_actor_log_prob_is_the_change_of_variables_of_b_tanh_u():
    torch.manual_seed(0)
    actor = NoiseActor(obs_dim=3, noise_dim=4, hidden=8, layers=2, b=1.5)
    s = torch.randn(6, 3)
    g = torch.Generator().manual_seed(1)
    w, logp = actor(s, generator=g)
    mu, log_std = actor._dist(s)
    dist = TransformedDistribution(Normal(mu, log_std.exp()), [TanhTransform(), AffineTransform(0.0, 1.5)])
    torch.testing.assert_close(logp, dist.log_prob(w.clamp(-1.5 + 1e-6, 1.5 - 1e-6)).sum(-1), rtol=1e-3, atol=1e-3)
    assert w.abs().max() <= 1.5  # honours the action magnitude b
    assert actor(s, num_samples=5)[0].shape == (6, 5, 4)


def test_td_target_bootstraps_through_truncation_but_not_through_a_terminal():
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4, cfg=DSRLConfig(hidden=8, layers=1, ensemble_size=3, gamma=0.9))
    s_next, a_next = torch.randn(2, 3), torch.randn(2, 4)
    r, logp = torch.tensor([1.0, 1.0]), torch.tensor([0.5, 0.5])
    y = agent.td_target(r, s_next, a_next, logp, not_terminal=torch.tensor([0.0, 1.0]))
    q_next = agent.q_action_target(torch.cat([s_next, a_next], -1)).amin(-1)
    assert y[0] == 1.0  # terminal: no bootstrap
    torch.testing.assert_close(y[1], 1.0 + 0.9 * (q_next[1] - agent.log_alpha.exp() * 0.5))


def test_updates_train_the_critics_and_leave_the_base_bit_identical(tiny_base):
    torch.manual_seed(0)
    dims = agent_dims(tiny_base)
    cfg = DSRLConfig(hidden=32, layers=2, ensemble_size=4, batch_size=32, noise_critic_steps=2, tau=0.5)
    agent = DSRLNAAgent(dims["obs_dim"], tiny_base.noise_shape, dims["chunk_dim"], cfg)
    before_base = {k: v.clone() for k, v in tiny_base.policy.state_dict().items()}
    b = 32
    batch = {"obs": torch.randn(b, dims["obs_dim"]), "chunk": torch.rand(b, dims["chunk_dim"]) * 2 - 1,
             "reward": (torch.rand(b) > 0.5).float(), "next_obs": torch.randn(b, dims["obs_dim"]),
             "terminal": torch.ones(b, dtype=torch.bool)}  # terminal: the target is r exactly
    q_target_before = copy.deepcopy(agent.q_action_target.state_dict())
    q_online_before = copy.deepcopy(agent.q_action.state_dict())
    first = agent.update(batch, tiny_base)
    for k, v in agent.q_action_target.state_dict().items():  # Polyak: targ <- (1 - tau) targ + tau online'
        torch.testing.assert_close(v, 0.5 * q_target_before[k] + 0.5 * agent.q_action.state_dict()[k])
    assert any(not torch.equal(v, q_online_before[k]) for k, v in agent.q_action.state_dict().items())
    for _ in range(60):
        last = agent.update(batch, tiny_base)
    assert last["q_action_loss"] < 0.2 * first["q_action_loss"]
    assert all(torch.equal(v, before_base[k]) for k, v in tiny_base.policy.state_dict().items())
    assert all(p.grad is None for p in tiny_base.policy.parameters())
    for key in ("q_noise_loss", "actor_loss", "temperature", "entropy", "q_mean", "q_std_heads"):
        assert key in last and last[key] == last[key]  # present and not NaN
