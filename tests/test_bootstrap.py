"""td_bootstrap='refreshed': a' kept per replay row, remade in the collection's base call (agents/bootstrap.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import SHORT_EPISODES
from test_dsrl import CountingBase, NoBase, synthetic_batch, tiny_agent

from lerobot_dfx.agents.bootstrap import NextChunkRefresher
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.buffer import MISSING, NOT_NEEDED, UPDATES_FIELD, ReplayBuffer
from lerobot_dfx.rl.checkpoint import load_buffer_state


def rows_of(base, n, seed=0, terminal=None):
    batch = synthetic_batch(base, n=n, seed=seed, terminal=terminal)
    dims = agent_dims(base)
    noise_dim = base.noise_shape[0] * base.noise_shape[1]
    return {**batch, "noise": torch.zeros(n, noise_dim), "truncated": torch.zeros(n, dtype=torch.bool),
            "executed": torch.full((n,), 4), "nsteps": torch.ones(n, dtype=torch.long)}, dims, noise_dim


def refreshed_buffer(base, capacity=16, n=6, terminal=None):
    rows, dims, noise_dim = rows_of(base, n, terminal=terminal)
    buffer = ReplayBuffer(capacity, dims["obs_dim"], noise_dim, dims["chunk_dim"], next_chunks=True)
    buffer.add(**rows)
    return buffer


def test_new_rows_wait_for_their_a_and_terminal_rows_need_none(tiny_base):
    terminal = torch.tensor([False, True, False, False])
    rows, dims, noise_dim = rows_of(tiny_base, 4)
    rows["terminal"] = terminal
    buffer = ReplayBuffer(8, dims["obs_dim"], noise_dim, dims["chunk_dim"], next_chunks=True)
    buffer.add(**rows)
    assert buffer.data["next_chunk_made"][:4].tolist() == [MISSING, NOT_NEEDED, MISSING, MISSING]
    assert sorted(buffer.stale_rows(8).tolist()) == [0, 2, 3]  # the terminal row is never refreshed
    assert len(buffer) == 4 and buffer.sampleable() == 1  # what the trainer's start of learning waits for
    for _ in range(5):  # only the terminal row is ready: sampling draws it alone
        assert buffer.sample(4)["terminal"].all()
    buffer.set_next_chunks(torch.tensor([2]), torch.ones(1, dims["chunk_dim"]), made=0)
    buffer.set_next_chunks(torch.tensor([0]), torch.ones(1, dims["chunk_dim"]), made=1)
    assert buffer.stale_rows(2).tolist() == [3, 2]  # missing first, then the oldest
    assert set(buffer.sample(64)["next_chunk_made"].tolist()) == {0, 1, NOT_NEEDED}
    assert buffer.sampleable() == 3


def test_an_empty_ready_set_is_an_error_not_a_silent_batch(tiny_base):
    buffer = refreshed_buffer(tiny_base, terminal=False)
    with pytest.raises(RuntimeError, match="bootstrap chunk"):
        buffer.sample(4)


def test_refresher_makes_a_prime_from_the_actors_current_noise_through_the_base(tiny_base):
    """requests: the stale rows' s' and w' ~ pi_theta(s') (the actor's sample on the refresher's generator); the base's
    chunks of them are stored as those rows' a', stamped with the refresh count."""
    agent = tiny_agent(tiny_base, td_bootstrap="refreshed", refresh_rows=4)
    buffer = refreshed_buffer(tiny_base, terminal=False)
    refresher = NextChunkRefresher(agent, buffer, agent.refresh_rows, torch.Generator().manual_seed(5))
    s_next, w_next = refresher.requests()
    idx = buffer.stale_rows(4)
    torch.testing.assert_close(s_next, buffer.data["next_obs"][idx])
    expected_w = agent.sample_noise(s_next, 1, generator=torch.Generator().manual_seed(5))[:, 0]
    torch.testing.assert_close(w_next, expected_w)
    refresher.store(tiny_base.sample_conditioned(s_next, w_next))
    torch.testing.assert_close(buffer.data["next_chunk"][idx], tiny_base.sample_conditioned(s_next, w_next).flatten(1))
    assert buffer.data["next_chunk_made"][idx].tolist() == [0] * 4 and refresher.mean_age() == 0.0
    refresher.store(tiny_base.sample_conditioned(*refresher.requests()))  # the other 2 rows, then the 2 oldest
    assert sorted(buffer.data["next_chunk_made"][:6].tolist()) == [0, 0, 1, 1, 1, 1]


def test_a_resumed_refresher_continues_the_count(tiny_base):
    buffer = refreshed_buffer(tiny_base, terminal=False)
    buffer.set_next_chunks(torch.arange(6), torch.zeros(6, buffer.data["next_chunk"].shape[1]), made=41)
    restored = refreshed_buffer(tiny_base, terminal=False)
    load_buffer_state(restored, buffer.state_dict())
    refresher = NextChunkRefresher(tiny_agent(tiny_base), restored, 2)
    refresher.store(tiny_base.sample_conditioned(*refresher.requests()))
    assert restored.data["next_chunk_made"][:6].tolist().count(42) == 2


def test_critic_step_bootstraps_through_the_kept_a_prime_without_the_base(tiny_base):
    agent = tiny_agent(tiny_base, td_bootstrap="refreshed", distill_source="stored", pairs_per_row=4, gamma=0.9,
                       target_heads=0)
    batch = synthetic_batch(tiny_base, pairs_from=agent)
    batch["next_chunk"] = torch.rand(16, agent_dims(tiny_base)["chunk_dim"]) * 2 - 1
    with torch.no_grad():
        q_next = agent.q_action_target(torch.cat([batch["next_obs"], batch["next_chunk"]], -1)).amin(-1)
        y = batch["reward"] + 0.9 * (1 - batch["terminal"].float()) * q_next
        expected = (agent.action_values(batch["obs"], batch["chunk"]) - y[:, None]).pow(2).mean(0).sum()
    _, loss = agent.critic_step(batch, NoBase(tiny_base), torch.Generator().manual_seed(2))
    torch.testing.assert_close(loss, expected)
    agent.train_round(lambda: batch, NoBase(tiny_base), torch.Generator().manual_seed(2))  # no base anywhere


def test_the_collector_remakes_a_prime_in_its_own_base_call(tiny_base):
    """One base call per decision carries the candidates, the deciding rows' pairs and the refreshed rows; the
    stored a' equals the base's chunk of the (s', w') the refresher asked for."""
    from lerobot_dfx.envs import make_vector_env
    from lerobot_dfx.exploration.config import DFExpEnseConfig
    from lerobot_dfx.rl.collector import FleetCollector

    agent = tiny_agent(tiny_base, td_bootstrap="refreshed", distill_source="stored", pairs_per_row=2, refresh_rows=3)
    buffer = refreshed_buffer(tiny_base, terminal=False)
    counting = CountingBase(tiny_base)
    venv = make_vector_env("two_route", 2, max_episode_steps=10)
    collector = FleetCollector(venv, counting, agent, DFExpEnseConfig(), seed=0)
    collector.refresher = NextChunkRefresher(agent, buffer, 3, torch.Generator().manual_seed(1))
    asked = []
    requests = collector.refresher.requests
    collector.refresher.requests = lambda: asked.append(requests()) or asked[-1]
    collector.reset()
    collector.step()  # both agents decide: one base call
    m = DFExpEnseConfig().spec().m
    assert counting.calls == 1 and counting.rows == [2 * m + 2 * 2 + 3]
    s_next, w_next = asked[0]
    made = (buffer.data["next_chunk_made"] == 0).nonzero().squeeze(-1)
    assert len(made) == 3
    order = [int((s_next == buffer.data["next_obs"][i]).all(-1).nonzero()) for i in made]  # which request is row i
    expected = tiny_base.sample_conditioned(s_next, w_next).flatten(1)[order]
    torch.testing.assert_close(buffer.data["next_chunk"][made], expected, atol=1e-5, rtol=0)
    venv.close()


def test_a_refreshed_finetune_learns_from_ready_rows_and_logs_the_age(tmp_path, tiny_base_dir):
    from lerobot_dfx.cli import main

    out = tmp_path / "run"
    assert main(["finetune", f"--base.path={tiny_base_dir}", "--total_env_steps=80", "--eval_every=40",
                 "--eval_episodes=2", "--eval_n_envs=2", "--n_envs=2", "--learning_starts=8", SHORT_EPISODES,
                 f"--output_dir={out}", "--algorithm.td_bootstrap=refreshed", "--algorithm.distill_source=stored",
                 "--algorithm.pairs_per_row=2",
                 "--algorithm.hidden=16", "--algorithm.layers=2", "--algorithm.ensemble_size=2",
                 "--algorithm.batch_size=8"]) == 0
    import json

    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["updates"] > 0 and np.isfinite(rows[-1]["next_chunk_age"])


def test_the_default_learner_calls_no_base_in_a_round(tiny_base):
    """DSRLConfig's defaults: the kept a' (refreshed) and the stored N(0, I) pairs: a round trains Q^A, Q^W and
    the actor without calling the base."""
    agent = tiny_agent(tiny_base)
    assert (agent.cfg.td_bootstrap, agent.cfg.distill_source, agent.pairs_per_row) == ("refreshed", "stored", 4)
    assert agent.refresh_rows == 22 and agent.row_pairs(3) == agent.row_pairs(1) == 4
    batch = synthetic_batch(tiny_base, pairs_from=agent)
    batch["next_chunk"] = torch.rand(16, agent_dims(tiny_base)["chunk_dim"]) * 2 - 1
    nets = (agent.q_action, agent.q_noise, agent.actor)
    before = [[p.detach().clone() for p in net.parameters()] for net in nets]
    agent.train_round(lambda: batch, NoBase(tiny_base), torch.Generator().manual_seed(2))
    for net, old in zip(nets, before, strict=True):
        assert any(not torch.equal(p, q) for p, q in zip(net.parameters(), old, strict=True))


def capped_batch(base, agent, made_at: list[int]) -> dict:
    """A refreshed batch whose rows' a' were made after the given learner update counts."""
    n = len(made_at)
    batch = synthetic_batch(base, n=n, pairs_from=agent)
    batch["next_chunk"] = torch.rand(n, agent_dims(base)["chunk_dim"], generator=torch.Generator().manual_seed(3)) * 2 - 1
    batch[UPDATES_FIELD] = torch.tensor(made_at)
    return batch


def test_refresh_max_age_draws_only_the_stale_rows_a_prime_through_the_base(tiny_base):
    """Rows whose a' is older than the cap (in updates) bootstrap from pi_dp(s', w') with w' ~ pi_theta(s') of now;
    the others keep theirs; terminal rows never count as stale."""
    agent = tiny_agent(tiny_base, td_bootstrap="refreshed", refresh_max_age=5, gamma=0.9, target_heads=0)
    made_at = [0, 4, 5, 6, 9, 10, 2, 8]
    batch = capped_batch(tiny_base, agent, made_at)
    marked = agent.mark_stale(batch, updates_done=10)
    stale = [10 - m > 5 and not t for m, t in zip(made_at, batch["terminal"].tolist(), strict=True)]
    assert marked["next_chunk_stale"].tolist() == stale and any(stale) and not all(stale)
    counting = CountingBase(tiny_base)
    y = agent.batch_td_target(marked, counting, torch.Generator().manual_seed(7))
    assert counting.calls == 1 and counting.rows == [sum(stale)]
    rows = torch.tensor(stale).nonzero().squeeze(-1)
    with torch.no_grad():
        w_next, _ = agent.actor(batch["next_obs"][rows], generator=torch.Generator().manual_seed(7))
        a_next = batch["next_chunk"].clone()
        a_next[rows] = tiny_base.sample_conditioned(batch["next_obs"][rows],
                                                    w_next.reshape(-1, *tiny_base.noise_shape)).flatten(1)
        q_next = agent.q_action_target(torch.cat([batch["next_obs"], a_next], -1)).amin(-1)
        expected = batch["reward"] + 0.9 * (1 - batch["terminal"].float()) * q_next
    torch.testing.assert_close(y, expected)


def test_without_a_cap_no_row_is_stale_and_no_base_is_called(tiny_base):
    agent = tiny_agent(tiny_base, td_bootstrap="refreshed")
    batch = capped_batch(tiny_base, agent, [0] * 16)
    assert agent.mark_stale(batch, updates_done=10**6) is batch
    stats = agent.train_round(lambda: batch, NoBase(tiny_base), torch.Generator().manual_seed(2), updates_done=10**6)
    assert "td_exact_frac" not in stats
    capped = tiny_agent(tiny_base, td_bootstrap="refreshed", refresh_max_age=3)
    fresh = capped_batch(tiny_base, capped, [9] * 16)  # all within the cap: still no base call
    stats = capped.train_round(lambda: fresh, NoBase(tiny_base), torch.Generator().manual_seed(2), updates_done=10)
    assert stats["td_exact_frac"] == 0.0


def test_the_refresher_stamps_the_learners_update_count_and_a_checkpoint_keeps_it(tiny_base):
    rows, dims, noise_dim = rows_of(tiny_base, 6, terminal=False)
    buffer = ReplayBuffer(16, dims["obs_dim"], noise_dim, dims["chunk_dim"], next_chunks=True, next_chunk_updates=True)
    buffer.add(**rows)
    updates = [0]
    refresher = NextChunkRefresher(tiny_agent(tiny_base), buffer, 4, clock=lambda: updates[0])
    refresher.store(tiny_base.sample_conditioned(*refresher.requests()))  # 4 rows after 0 updates
    updates[0] = 7
    refresher.store(tiny_base.sample_conditioned(*refresher.requests()))  # the other 2, then the 2 oldest
    assert sorted(buffer.data[UPDATES_FIELD][:6].tolist()) == [0, 0, 7, 7, 7, 7]
    updates[0] = 10
    assert refresher.mean_age_updates() == pytest.approx(10 - 28 / 6)
    restored = ReplayBuffer(16, dims["obs_dim"], noise_dim, dims["chunk_dim"], next_chunks=True, next_chunk_updates=True)
    load_buffer_state(restored, buffer.state_dict())
    assert torch.equal(restored.data[UPDATES_FIELD], buffer.data[UPDATES_FIELD])
    assert np.isnan(NextChunkRefresher(tiny_agent(tiny_base), refreshed_buffer(tiny_base), 2).mean_age_updates())


def test_refresh_max_age_is_validated_where_it_is_defined():
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.validation import FieldError

    with pytest.raises(FieldError, match="refresh_max_age"):
        DSRLConfig(refresh_max_age=-1)
    with pytest.raises(FieldError, match="td_bootstrap='refreshed'"):
        DSRLConfig(refresh_max_age=50, td_bootstrap="action_critic")
    assert DSRLConfig(refresh_max_age=50).refresh_max_age == 50


def test_a_capped_finetune_logs_the_age_in_updates_and_the_exact_share(tmp_path, tiny_base_dir):
    import json

    from lerobot_dfx.cli import main

    out = tmp_path / "run"
    assert main(["finetune", f"--base.path={tiny_base_dir}", "--total_env_steps=80", "--eval_every=40",
                 "--eval_episodes=2", "--eval_n_envs=2", "--n_envs=2", "--learning_starts=8", SHORT_EPISODES,
                 f"--output_dir={out}", "--algorithm.td_bootstrap=refreshed", "--algorithm.refresh_max_age=1",
                 "--algorithm.refresh_rows=1", "--algorithm.hidden=16", "--algorithm.layers=2",
                 "--algorithm.ensemble_size=2", "--algorithm.batch_size=8"]) == 0
    row = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert row["updates"] > 0 and row["next_chunk_age_updates"] > 1  # one row a call falls behind the cap of 1
    assert 0 < row["td_exact_frac"] <= 1
