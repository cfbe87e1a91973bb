"""DSRL-NA agent: the squashed, scaled actor's density, TD targets, distillation, frozen base, Polyak, the
training call's schedule, the fast paths against the reference formulas, config validation."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from lerobot_dfx.agents.distillation import pick_pairs, sample_with_pairs
from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent, NoiseActor
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.buffer import ReplayBuffer


def test_actor_log_prob_is_the_density_of_w_over_b_tanh_u():
    """log pi is the density of w / b = tanh(u): no D ln b (the reference's b = 1 meaning of the target entropy)."""
    torch.manual_seed(0)
    actor = NoiseActor(obs_dim=3, noise_dim=4, hidden=8, layers=2, b=1.5)
    s = torch.randn(6, 3)
    g = torch.Generator().manual_seed(1)
    w, logp = actor(s, generator=g)
    mu, log_std = actor._dist(s)
    dist = TransformedDistribution(Normal(mu, log_std.exp()), [TanhTransform()])
    torch.testing.assert_close(logp, dist.log_prob((w / 1.5).clamp(-1 + 1e-6, 1 - 1e-6)).sum(-1), rtol=1e-3, atol=1e-3)
    assert w.abs().max() <= 1.5  # honours the action magnitude b
    assert actor(s, num_samples=5)[0].shape == (6, 5, 4)


def test_td_target_bootstraps_through_truncation_but_not_through_a_terminal():
    cfg = DSRLConfig(hidden=8, layers=1, ensemble_size=3, gamma=0.9, target_heads=0, backup_entropy=True)  # the paper's
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4, cfg=cfg)
    s_next, a_next = torch.randn(2, 3), torch.randn(2, 4)
    r, logp = torch.tensor([1.0, 1.0]), torch.tensor([0.5, 0.5])
    y = agent.td_target(r, s_next, a_next, logp, not_terminal=torch.tensor([0.0, 1.0]))
    q_next = agent.q_action_target(torch.cat([s_next, a_next], -1)).amin(-1)
    assert y[0] == 1.0  # terminal: no bootstrap
    torch.testing.assert_close(y[1], 1.0 + 0.9 * (q_next[1] - agent.log_alpha.exp() * 0.5))


def test_td_target_without_backup_entropy_is_the_plain_bellman_target():
    """backup_entropy=False: y = r + gamma (1 - terminal) min Q, whatever log pi is (the entropy stays in the
    actor's loss); both TD bootstraps."""
    cfg = DSRLConfig(hidden=8, layers=1, ensemble_size=3, gamma=0.9, init_temperature=0.5, backup_entropy=False,
                     target_heads=0)
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4, cfg=cfg)
    s_next, a_next, w_next = torch.randn(2, 3), torch.randn(2, 4), torch.randn(2, 4)
    r, logp, not_terminal = torch.tensor([0.0, 1.0]), torch.tensor([-20.0, 3.0]), torch.tensor([1.0, 0.0])
    q_next = agent.q_action_target(torch.cat([s_next, a_next], -1)).amin(-1)
    torch.testing.assert_close(agent.td_target(r, s_next, a_next, logp, not_terminal), r + 0.9 * not_terminal * q_next)
    qw_next = agent.q_noise(torch.cat([s_next, w_next], -1)).amin(-1)
    torch.testing.assert_close(agent.td_target_noise_critic(r, s_next, w_next, logp, not_terminal),
                               r + 0.9 * not_terminal * qw_next)


@pytest.mark.parametrize("td_bootstrap", ["refreshed", "noise_critic"])
def test_batch_td_target_discounts_n_step_rows_by_gamma_to_their_nsteps(td_bootstrap):
    """A replay row spanning n decisions (rl.nstep: r = R^(n), s' n decisions on) bootstraps with gamma^n:
    y = r + gamma^nsteps (1 - terminal) min_k Q(s', .), on fixed rows of 1, 2 and 3 decisions and a terminal."""
    cfg = DSRLConfig(hidden=8, layers=1, ensemble_size=3, gamma=0.9, target_heads=0, td_bootstrap=td_bootstrap)
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4, cfg=cfg)
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(4, 3, generator=g), "chunk": torch.randn(4, 4, generator=g),
             "next_obs": torch.randn(4, 3, generator=g), "next_chunk": torch.randn(4, 4, generator=g),
             "reward": torch.tensor([1.0, 0.5, 0.0, 2.0]), "nsteps": torch.tensor([1, 2, 3, 3]),
             "terminal": torch.tensor([False, False, False, True])}
    y = agent.batch_td_target(batch, NoBase(agent), torch.Generator().manual_seed(1))
    if td_bootstrap == "refreshed":  # the row's kept a'
        q_next = agent.q_action_target(torch.cat([batch["next_obs"], batch["next_chunk"]], -1)).amin(-1)
    else:  # Q^W(s', w'), w' the actor's draw from the same stream
        w_next, _ = agent.actor(batch["next_obs"], generator=torch.Generator().manual_seed(1))
        q_next = agent.q_noise(torch.cat([batch["next_obs"], w_next], -1)).amin(-1)
    discount = torch.tensor([0.9, 0.9**2, 0.9**3, 0.0])
    torch.testing.assert_close(y, batch["reward"] + discount * q_next)
    one_step = agent.batch_td_target({k: v for k, v in batch.items() if k != "nsteps"}, NoBase(agent),
                                     torch.Generator().manual_seed(1))  # no nsteps: one decision per row
    torch.testing.assert_close(one_step, batch["reward"] + torch.tensor([0.9, 0.9, 0.9, 0.0]) * q_next)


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


# ---- the training call, the fast paths and the reference formulas --------------------------------------------
def tiny_agent(base, **overrides) -> DSRLNAAgent:
    torch.manual_seed(0)
    dims = agent_dims(base)
    cfg = DSRLConfig(hidden=32, layers=2, ensemble_size=4, batch_size=16, **overrides)
    return DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)


def synthetic_batch(base, n=16, seed=0, terminal=None, pairs_from=None) -> dict:
    dims, g = agent_dims(base), torch.Generator().manual_seed(seed)
    batch = {"obs": torch.randn(n, dims["obs_dim"], generator=g),
             "chunk": torch.rand(n, dims["chunk_dim"], generator=g) * 2 - 1,
             "reward": (torch.rand(n, generator=g) > 0.7).float(), "next_obs": torch.randn(n, dims["obs_dim"], generator=g),
             "terminal": torch.rand(n, generator=g) < 0.3 if terminal is None else torch.full((n,), terminal)}
    if pairs_from is not None:
        batch.update(pairs_from.distillation_pairs(batch["obs"], base, torch.Generator().manual_seed(seed + 1)))
    return batch


class NoBase:
    """A base that must not be called (the paths that need none)."""

    def __init__(self, base):
        self.noise_shape = base.noise_shape

    def sample_conditioned(self, *_):
        raise AssertionError("the base was called")


def test_distillation_pairs_are_noise_and_the_bases_chunk_of_it(tiny_base):
    agent = tiny_agent(tiny_base, distill_source="stored", pairs_per_row=3)
    s = torch.randn(5, agent_dims(tiny_base)["obs_dim"])
    pairs = agent.distillation_pairs(s, tiny_base, torch.Generator().manual_seed(3))
    w = torch.randn((5, 3, *tiny_base.noise_shape), generator=torch.Generator().manual_seed(3))  # N(0, I), unclipped
    torch.testing.assert_close(pairs["distill_noise"], w.flatten(2))
    torch.testing.assert_close(pairs["distill_chunk"], tiny_base.sample_conditioned(s, w).flatten(2))


def test_pairs_made_in_the_candidates_base_call_are_the_bases_chunks(tiny_base):
    """sample_with_pairs: the candidates' chunks as a call of their own gives them, and pairs of the chosen rows."""
    s = torch.randn(4, agent_dims(tiny_base)["obs_dim"])
    noises = torch.randn(4, 3, *tiny_base.noise_shape)
    rows = torch.tensor([1, 3])
    chunks, pairs = sample_with_pairs(tiny_base, s, noises, rows, 2, torch.Generator().manual_seed(0))
    torch.testing.assert_close(chunks, tiny_base.sample_conditioned(s, noises), atol=1e-5, rtol=0)
    w = pairs["distill_noise"].reshape(2, 2, *tiny_base.noise_shape)
    torch.testing.assert_close(pairs["distill_chunk"], tiny_base.sample_conditioned(s[rows], w).flatten(2),
                               atol=1e-5, rtol=0)
    assert pairs["distill_noise"].std() > 0.5  # plain N(0, I) noise, not the candidates'


def test_each_distillation_step_uses_one_of_a_rows_pairs_at_random():
    batch = {"distill_noise": torch.arange(12.0).reshape(3, 4, 1).expand(3, 4, 2),
             "distill_chunk": -torch.arange(12.0).reshape(3, 4, 1)}
    picks = [pick_pairs(batch, torch.Generator().manual_seed(i)) for i in range(20)]
    for w, a in picks:
        assert w.shape == (3, 2) and a.shape == (3, 1)
        assert torch.equal(w[:, 0], -a[:, 0])  # noise and chunk of the same pair
        assert torch.equal(w[:, 0] // 4, torch.arange(3.0))  # from the row's own pairs
    assert len({tuple(w[:, 0].tolist()) for w, _ in picks}) > 5


def test_critic_step_is_the_td_formula_with_the_base_only_on_bootstrapping_rows(tiny_base):
    agent = tiny_agent(tiny_base, gamma=0.9, target_heads=0, backup_entropy=True)  # the paper's soft target, all K heads
    batch = synthetic_batch(tiny_base)
    assert 0 < batch["terminal"].sum() < len(batch["terminal"])
    # The formula by hand: w' ~ pi(s'), a' = pi_dp(s', w'), y = r + gamma (1 - d) [min_k Q^A_targ(s', a') - alpha log pi].
    with torch.no_grad():
        w_next, logp_next = agent.actor(batch["next_obs"], generator=torch.Generator().manual_seed(7))
        a_next = tiny_base.sample_conditioned(batch["next_obs"], w_next.reshape(-1, *tiny_base.noise_shape)).flatten(1)
        q_next = agent.q_action_target(torch.cat([batch["next_obs"], a_next], -1)).amin(-1)
        y = batch["reward"] + 0.9 * (1 - batch["terminal"].float()) * (q_next - agent.log_alpha.exp() * logp_next)
        q = agent.q_action(torch.cat([batch["obs"], batch["chunk"]], -1))
        expected = (q - y[:, None]).pow(2).mean(0).sum()
    _, loss = agent.critic_step(batch, tiny_base, torch.Generator().manual_seed(7))
    torch.testing.assert_close(loss, expected)
    chunks = agent.bootstrap_chunks(batch["next_obs"], w_next, 1 - batch["terminal"].float(), tiny_base)
    live = ~batch["terminal"]
    torch.testing.assert_close(chunks[live], a_next[live])
    assert torch.all(chunks[~live] == 0)


def test_distillation_is_the_formula_and_uses_stored_pairs_without_the_base(tiny_base):
    agent = tiny_agent(tiny_base, distill_source="stored", pairs_per_row=4)
    batch = synthetic_batch(tiny_base, pairs_from=agent)
    w, a = pick_pairs(batch, torch.Generator().manual_seed(5))  # the pairs distill draws with the same generator
    with torch.no_grad():  # Q^W_k(s, w) regresses on the online Q^A_k(s, pi_dp(s, w)), head by head
        target = agent.q_action(torch.cat([batch["obs"], a], -1))
        expected = (agent.q_noise(torch.cat([batch["obs"], w], -1)) - target).pow(2).mean(0).sum()
    before = copy.deepcopy(agent.q_noise.state_dict())
    loss = agent.distill([batch], NoBase(tiny_base), torch.Generator().manual_seed(5))  # stored pairs: no base call
    assert loss == pytest.approx(expected.item(), rel=1e-5)
    assert any(not torch.equal(v, before[k]) for k, v in agent.q_noise.state_dict().items())
    fresh = tiny_agent(tiny_base, distill_source="base")  # the paper's fresh draws: through the base
    with pytest.raises(AssertionError, match="the base was called"):
        fresh.distill([batch], NoBase(tiny_base))


def test_train_round_runs_the_references_schedule(tiny_base):
    agent = tiny_agent(tiny_base, gradient_steps=3, noise_critic_steps=2)
    calls = []

    def sample():
        calls.append(1)
        return synthetic_batch(tiny_base, seed=len(calls), pairs_from=agent)

    stats = agent.train_round(sample, tiny_base, torch.Generator().manual_seed(0))
    assert len(calls) == 3 + 2  # a fresh batch per gradient step and per distillation step
    for key in ("q_action_loss", "q_noise_loss", "actor_loss", "temperature", "entropy", "q_mean", "q_std_heads"):
        assert stats[key] == stats[key]


def test_round_path_gives_the_same_q_action_update_as_the_per_step_path(tiny_base):
    batch = synthetic_batch(tiny_base)
    agents = {path: tiny_agent(tiny_base, update_path=path, target_heads=0) for path in ("per_step", "round")}
    for agent in agents.values():
        agent.update(batch, tiny_base, torch.Generator().manual_seed(5))
    for name in ("q_action", "q_action_target"):
        ref, fast = (getattr(a, name).state_dict() for a in agents.values())
        for k in ref:
            torch.testing.assert_close(fast[k], ref[k], rtol=1e-5, atol=1e-6)


def test_noise_critic_bootstrap_is_its_formula_and_calls_no_base(tiny_base):
    agent = tiny_agent(tiny_base, td_bootstrap="noise_critic", distill_source="stored", pairs_per_row=4, gamma=0.9,
                       target_heads=0, backup_entropy=True)
    batch = synthetic_batch(tiny_base, pairs_from=agent)
    with torch.no_grad():
        w_next, logp_next = agent.actor(batch["next_obs"], generator=torch.Generator().manual_seed(2))
        q_next = agent.q_noise(torch.cat([batch["next_obs"], w_next], -1)).amin(-1)
        y = batch["reward"] + 0.9 * (1 - batch["terminal"].float()) * (q_next - agent.log_alpha.exp() * logp_next)
        expected = (agent.action_values(batch["obs"], batch["chunk"]) - y[:, None]).pow(2).mean(0).sum()
    _, loss = agent.critic_step(batch, NoBase(tiny_base), torch.Generator().manual_seed(2))
    torch.testing.assert_close(loss, expected)
    agent.train_round(lambda: batch, NoBase(tiny_base), torch.Generator().manual_seed(2))  # no base anywhere


@pytest.mark.parametrize("path", ["round", "per_step"])
def test_zero_noise_critic_steps_work(tiny_base, path):
    agent = tiny_agent(tiny_base, noise_critic_steps=0, update_path=path)
    stats = agent.update(synthetic_batch(tiny_base), tiny_base, torch.Generator().manual_seed(0))
    assert stats["q_noise_loss"] != stats["q_noise_loss"]  # NaN: no distillation step ran
    assert stats["q_action_loss"] == stats["q_action_loss"]


def test_the_temperature_adapts_from_the_references_start(tiny_base):
    # lr 3e-3 for 100 rounds moves log alpha as far as 1e-3 for 300 would; stored pairs and the Q^W bootstrap
    # spare every base call (the temperature's step does not depend on the TD target's path).
    agent = tiny_agent(tiny_base, init_temperature=1.0, noise_critic_steps=1, lr=3e-3, distill_source="stored",
                       pairs_per_row=4, td_bootstrap="noise_critic")
    batch = synthetic_batch(tiny_base, pairs_from=agent)
    g = torch.Generator().manual_seed(0)
    for _ in range(100):
        stats = agent.train_round(lambda: batch, tiny_base, g)
    # entropy above the target 0 at the start: the temperature falls (Adam: ~lr per step in log space)
    assert stats["temperature"] < 0.85


def test_replay_rows_keep_their_distillation_pairs(tiny_base):
    agent = tiny_agent(tiny_base, distill_source="stored", pairs_per_row=2)
    dims = agent_dims(tiny_base)
    buffer = ReplayBuffer(8, dims["obs_dim"], 16, dims["chunk_dim"], distill_pairs=agent.pairs_per_row)
    batch = synthetic_batch(tiny_base, n=4, pairs_from=agent)
    rows = {**batch, "noise": torch.zeros(4, 16), "truncated": torch.zeros(4, dtype=torch.bool),
            "executed": torch.full((4,), 4), "nsteps": torch.ones(4, dtype=torch.long)}
    with pytest.raises(ValueError, match="distill_chunk"):
        buffer.add(**{k: v for k, v in rows.items() if k != "distill_chunk"})
    buffer.add(**rows)
    torch.testing.assert_close(buffer.data["distill_chunk"][:4], batch["distill_chunk"])
    assert set(buffer.sample(3)) >= {"distill_noise", "distill_chunk"} and "distill_noise" in buffer.state_dict()


@pytest.mark.parametrize("field, value", [
    ("lr", 0.0), ("batch_size", 0), ("gamma", 0.0), ("gamma", 1.5), ("tau", 0.0), ("tau", 1.01),
    ("action_magnitude", -1.0), ("hidden", 0), ("layers", 0), ("ensemble_size", 0), ("gradient_steps", -1),
    ("noise_critic_steps", -1), ("target_heads", -1), ("init_temperature", 0.0),
    ("target_entropy", float("nan")), ("activation", "gelu"), ("update_path", "fast"), ("distill_source", "x"),
    ("td_bootstrap", "q"), ("batch_size", 2.5), ("pairs_per_row", -1), ("backup_entropy", "no"),
    ("refresh_rows", 0),
])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ConfigError, match=field):
        DSRLConfig(**{field: value})
    with pytest.raises(ConfigError, match="pairs_per_row=0"):  # 'stored' has no other pairs
        DSRLConfig(distill_source="stored", pairs_per_row=0)
    assert dataclasses.replace(DSRLConfig(), gamma=1.0, tau=1.0, target_heads=10, noise_critic_steps=0)


def test_target_heads_at_or_above_k_take_the_min_over_all_heads():
    """The default random pair on a 1-head ensemble (or any n >= K) is the plain min: no config error."""
    assert DSRLConfig(ensemble_size=1).target_heads == 2
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4,
                        cfg=DSRLConfig(hidden=8, layers=1, ensemble_size=3, target_heads=5))
    s_next, a_next, r, not_terminal = torch.randn(6, 3), torch.randn(6, 4), torch.rand(6), torch.ones(6)
    q = agent.q_action_target(torch.cat([s_next, a_next], -1))
    torch.testing.assert_close(agent.td_target(r, s_next, a_next, torch.zeros(6), not_terminal,
                                               torch.Generator().manual_seed(0)), r + agent.cfg.gamma * q.amin(-1))


def test_td_target_takes_the_min_over_a_random_pair_of_heads_computing_only_those():
    """target_heads=2 (REDQ's pair): y = r + gamma min over the 2 heads a randperm of the generator draws, the same
    value the full ensemble's output gives in those columns; only the drawn heads are computed."""
    agent = DSRLNAAgent(obs_dim=3, noise_shape=(2, 2), chunk_dim=4,
                        cfg=DSRLConfig(hidden=8, layers=2, ensemble_size=6, target_heads=2, gamma=0.9))
    s_next, a_next, r, not_terminal = torch.randn(5, 3), torch.randn(5, 4), torch.rand(5), torch.ones(5)
    x = torch.cat([s_next, a_next], -1)
    heads = torch.randperm(6, generator=torch.Generator().manual_seed(3))[:2]
    expected = r + 0.9 * agent.q_action_target(x)[:, heads].amin(-1)
    y = agent.td_target(r, s_next, a_next, torch.zeros(5), not_terminal, torch.Generator().manual_seed(3))
    torch.testing.assert_close(y, expected)
    assert agent.q_action_target(x, heads).shape == (5, 2)


class CountingBase:
    """The tiny base, counting its calls and the rows of each."""

    def __init__(self, base):
        self.base, self.calls, self.rows = base, 0, []

    def __getattr__(self, name):
        return getattr(self.base, name)

    def sample_conditioned(self, s, w):
        self.calls += 1
        self.rows.append(len(s))
        return self.base.sample_conditioned(s, w)


def test_a_round_draws_its_first_a_prime_and_fresh_pairs_in_one_base_call(tiny_base):
    """train_round's prefetch: one base call for the first step's a' and the distillation's fresh pairs (one per
    later gradient step), the first step's TD loss the formula with w' drawn first, the caller's batch untouched."""
    agent = tiny_agent(tiny_base, gamma=0.9, target_heads=0, backup_entropy=True, distill_source="base")
    batch = synthetic_batch(tiny_base)
    with torch.no_grad():
        w_next, logp_next = agent.actor(batch["next_obs"], generator=torch.Generator().manual_seed(4))
        a_next = tiny_base.sample_conditioned(batch["next_obs"], w_next.reshape(-1, *tiny_base.noise_shape)).flatten(1)
        q_next = agent.q_action_target(torch.cat([batch["next_obs"], a_next], -1)).amin(-1)
        y = batch["reward"] + 0.9 * (1 - batch["terminal"].float()) * (q_next - agent.log_alpha.exp() * logp_next)
        expected = (agent.action_values(batch["obs"], batch["chunk"]) - y[:, None]).pow(2).mean(0).sum()
    counting = CountingBase(tiny_base)
    stats = agent.train_round(lambda: batch, counting, torch.Generator().manual_seed(4))
    assert counting.calls == 1 and "a_next" not in batch
    assert stats["q_action_loss"] == pytest.approx(expected.item(), rel=1e-5)
    two_steps = tiny_agent(tiny_base, gradient_steps=2, noise_critic_steps=2)
    counting.calls = 0
    two_steps.train_round(lambda: batch, counting, torch.Generator().manual_seed(4))
    assert counting.calls == 2  # the second step's a' needs the actor after the first
