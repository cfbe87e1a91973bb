"""The fleet collector and buffer on a vector env of several agents whose episodes end at different times."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.envs import make_env
from lerobot_dfx.exploration.config import ExplorationConfig
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.buffer import ReplayBuffer
from lerobot_dfx.rl.collector import FleetCollector


class Recording(gym.vector.VectorWrapper):
    """Keeps what the real vector env returned, so the test can recompute every row by hand."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = []

    def step(self, actions):
        out = self.env.step(actions)
        self.steps.append((np.array(actions), *out))
        return out


def fleet(kwargs_per_agent):
    venv = gym.vector.SyncVectorEnv(
        [lambda kw=kw: make_env("two_route", **kw) for kw in kwargs_per_agent],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    return Recording(venv)


def make_collector(base, venv, preset=dict(m=3, p=1, alpha=0.5), seed=0):
    dims = agent_dims(base)
    # The candidates' pairs only (the earlier default), so that a decision's base call holds its candidates alone.
    cfg = DSRLConfig(hidden=16, layers=2, ensemble_size=4, distill_source="collected", pairs_per_row=0)
    agent = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)
    collector = FleetCollector(venv, base, agent, ExplorationConfig(**preset), seed=seed)
    collector.reset()
    return collector, agent


# agent 0: time limit 6 (ends mid-chunk: 4 + 2 steps); agent 1: the goal is reached at the first step (terminal);
# agent 2: a normal episode.
AGENTS = [dict(max_episode_steps=6), dict(goal_radius=5.0), dict()]


def test_rows_sum_chunk_rewards_stop_early_and_keep_terminal_apart_from_truncated(tiny_base):
    venv = fleet(AGENTS)
    collector, _ = make_collector(tiny_base, venv)
    rows = []
    for _ in range(8):
        out = collector.step()
        if out is not None:
            rows.append(out)
    assert collector.stats.env_steps == 8 * 3  # env steps = vector steps x agents
    chunk = tiny_base.n_action_steps
    # Recompute every row from the recorded env outputs: (agent, reward sum, terminal, truncated, steps executed),
    # in the order the collector emits them (env-step order, agents ascending within a step).
    expected, t_since, acc = [], np.zeros(3, int), np.zeros(3)
    for _, _, rew, term, trunc, _ in venv.steps:
        acc, t_since = acc + rew, t_since + 1
        for i in range(3):
            if term[i] or trunc[i] or t_since[i] == chunk:
                expected.append((i, acc[i], bool(term[i]), bool(trunc[i] and not term[i]), int(t_since[i])))
                acc[i], t_since[i] = 0.0, 0
    flat = {k: torch.cat([r[k] for r in rows]) for k in rows[0]}
    got = [(i, flat["reward"][j].item(), bool(flat["terminal"][j]), bool(flat["truncated"][j]), int(flat["executed"][j]))
           for j, (i, *_) in enumerate(expected)]
    assert got == expected and len(flat["reward"]) == len(expected)
    by_agent = {i: [row[1:] for row in expected if row[0] == i] for i in range(3)}
    # agent 0: a full chunk, then 2 steps and a time-limit truncation (bootstrapped, not terminal)
    assert by_agent[0][:2] == [(0.0, False, False, 4), (0.0, False, True, 2)]
    # agent 1: reaches the goal at every episode's first step: terminal rows of reward 1 after one step
    assert all(r == (1.0, True, False, 1) for r in by_agent[1])
    assert by_agent[2] == [(0.0, False, False, 4), (0.0, False, False, 4)]


def test_next_observation_at_an_episode_end_is_the_final_observation(tiny_base):
    venv = fleet(AGENTS)
    collector, _ = make_collector(tiny_base, venv)
    first_obs = {k: v[1:2].clone() for k, v in collector.history.get().items()}  # agent 1, first episode
    rows = collector.step()  # agent 1 terminates at this step; it is the only finished decision
    assert rows["reward"].tolist() == [1.0]
    _, obs, _, term, _, info = venv.steps[0]
    assert term[1]
    final = info["final_obs"][1]
    expected_hist = {k: torch.cat([first_obs[k][:, 1:], torch.as_tensor(final[k])[None, None]], dim=1) for k in first_obs}
    torch.testing.assert_close(rows["next_obs"][0], tiny_base.condition(expected_hist)[0])
    reset_hist = {k: torch.cat([first_obs[k][:, 1:], torch.as_tensor(obs[k][1])[None, None]], dim=1) for k in first_obs}
    assert not torch.allclose(rows["next_obs"][0], tiny_base.condition(reset_hist)[0])
    # and the agent's history restarts from the new episode's first observation
    h = collector.history.get()["observation.state"][1]
    assert torch.equal(h[0], h[1]) and torch.equal(h[1], torch.as_tensor(obs["observation.state"][1]))


def test_candidates_go_through_the_base_in_one_call_and_bcsr_bypasses_the_actor(tiny_base, monkeypatch):
    venv = fleet([dict(), dict(), dict(), dict()])
    collector, agent = make_collector(tiny_base, venv, preset=dict(m=3, p=1, alpha=0.5))
    # Make the actor's samples recognisable: a constant b * tanh(3) in every dimension.
    with torch.no_grad():
        for p in agent.actor.net.parameters():
            p.zero_()
        agent.actor.net[-1].bias[: agent.actor.noise_dim] = 3.0  # mean
        agent.actor.net[-1].bias[agent.actor.noise_dim :] = -5.0  # log std at its floor: near-deterministic
    calls = []
    real = tiny_base.sample_conditioned
    monkeypatch.setattr(tiny_base, "sample_conditioned", lambda s, w: calls.append(w.shape) or real(s, w))
    decision = collector.decide(np.arange(4))
    assert calls == [torch.Size([4, 3, *tiny_base.noise_shape])]  # all N x M noises in one batched call
    actor_value = 1.5 * np.tanh(3.0)
    torch.testing.assert_close(decision.noises[:, 1:], torch.full_like(decision.noises[:, 1:], actor_value), atol=1e-3, rtol=0)
    assert (decision.noises[:, 0] - actor_value).abs().min() > 1e-3  # the BC-SR slot is not the actor's
    s = tiny_base.condition(collector.history.get())
    torch.testing.assert_close(decision.chunks, real(s, decision.noises))  # chunks are base(s, noise)
    assert decision.q.shape == (4, 3, 4) and decision.terms.e.shape == (4, 3)
    assert torch.equal(decision.chosen, decision.terms.e.argmax(-1))


def test_vanilla_executes_its_single_actor_sample(tiny_base):
    venv = fleet([dict(), dict()])
    collector, _ = make_collector(tiny_base, venv, preset=dict(m=1, p=0))
    decision = collector.decide(np.arange(2))
    assert decision.q is None and decision.noises.shape[1] == 1 and decision.chosen.tolist() == [0, 0]
    np.testing.assert_allclose(collector.env_chunk, tiny_base.to_env_action(decision.chunks[:, 0]).numpy(), rtol=1e-6)


def test_buffer_is_circular_and_validates_rows():
    buf = ReplayBuffer(5, obs_dim=2, noise_dim=3, chunk_dim=4)
    def rows(n, start):
        return {"obs": torch.full((n, 2), float(start)), "noise": torch.zeros(n, 3), "chunk": torch.zeros(n, 4),
                "reward": torch.arange(start, start + n, dtype=torch.float32), "next_obs": torch.zeros(n, 2),
                "terminal": torch.zeros(n, dtype=torch.bool), "truncated": torch.ones(n, dtype=torch.bool),
                "executed": torch.full((n,), 4), "nsteps": torch.ones(n, dtype=torch.long)}
    buf.add(**rows(3, 0))
    buf.add(**rows(4, 3))
    assert len(buf) == 5 and sorted(buf.data["reward"].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    batch = buf.sample(16, torch.Generator().manual_seed(0))
    assert batch["obs"].shape == (16, 2) and batch["truncated"].all()
    with pytest.raises(ValueError, match="missing fields"):
        buf.add(reward=torch.zeros(1))
    with pytest.raises(RuntimeError, match="empty"):
        ReplayBuffer(2, 1, 1, 1).sample(1)


def test_rows_carry_distillation_pairs_of_their_own_state_made_in_the_decisions_base_call(tiny_base):
    """distill_source='stored': each finished decision's row carries P pairs (w ~ N(0, I), pi_dp(s, w)) of the
    row's own observation features s, in the same base call as the candidates (one call per decision)."""
    venv = fleet(AGENTS)
    dims = agent_dims(tiny_base)
    cfg = DSRLConfig(hidden=16, layers=2, ensemble_size=4, distill_source="stored", pairs_per_row=3)
    agent = DSRLNAAgent(dims["obs_dim"], tiny_base.noise_shape, dims["chunk_dim"], cfg)
    collector = FleetCollector(venv, tiny_base, agent, ExplorationConfig(m=3, p=1, alpha=0.5), seed=0)
    collector.reset()
    calls = []
    original = tiny_base.sample_conditioned
    tiny_base.sample_conditioned = lambda s, w: calls.append(len(s)) or original(s, w)
    try:
        rows = [r for r in (collector.step() for _ in range(9)) if r is not None]
    finally:
        del tiny_base.sample_conditioned  # the instance attribute: back to the class's method
    flat = {k: torch.cat([r[k] for r in rows]) for k in rows[0]}
    assert flat["distill_noise"].shape == (len(flat["reward"]), 3, 16)
    assert len(calls) == collector.stats.norm_sets  # one base call per decision, pairs included
    w = flat["distill_noise"].reshape(-1, 3, *tiny_base.noise_shape)
    torch.testing.assert_close(flat["distill_chunk"], tiny_base.sample_conditioned(flat["obs"], w).flatten(2),
                               atol=1e-5, rtol=0)
    buffer = ReplayBuffer(64, dims["obs_dim"], 16, dims["chunk_dim"], distill_pairs=agent.pairs_per_row)
    buffer.add(**{k: v for k, v in flat.items() if k != "agent"})
    assert buffer.sample(5)["distill_chunk"].shape == (5, 3, dims["chunk_dim"])


@pytest.mark.parametrize("made", [0, 2])
def test_collected_pairs_are_the_decisions_candidates_then_the_made_ones(tiny_base, made):
    """distill_source='collected': a row carries its decision's M candidates (w, pi_dp(s, w)), the executed one
    among them, then `made` N(0, I) pairs; the base call is the decision's own and grows by the made pairs only."""
    venv = fleet(AGENTS)
    dims = agent_dims(tiny_base)
    cfg = DSRLConfig(hidden=16, layers=2, ensemble_size=4, distill_source="collected", pairs_per_row=made)
    agent = DSRLNAAgent(dims["obs_dim"], tiny_base.noise_shape, dims["chunk_dim"], cfg)
    collector = FleetCollector(venv, tiny_base, agent, ExplorationConfig(m=3, p=1, alpha=0.5), seed=0)
    collector.reset()
    calls = []
    original = tiny_base.sample_conditioned
    chunks_made = lambda w: w.shape[0] * (w.shape[1] if w.ndim == 4 else 1)  # noqa: E731 - [n, M, H, A] or [n, H, A]
    tiny_base.sample_conditioned = lambda s, w: calls.append(chunks_made(w)) or original(s, w)
    try:
        rows = [r for r in (collector.step() for _ in range(9)) if r is not None]
    finally:
        del tiny_base.sample_conditioned
    flat = {k: torch.cat([r[k] for r in rows]) for k in rows[0]}
    n = len(flat["reward"])
    assert agent.row_pairs(3) == 3 + made and flat["distill_noise"].shape == (n, 3 + made, 16)
    stats = collector.stats  # one base call per decision: the candidates, and the made pairs of the deciding rows
    assert len(calls) == stats.norm_sets and sum(calls) == stats.norm_candidates + made * stats.decisions
    executed = (flat["distill_noise"][:, :3] == flat["noise"].unsqueeze(1)).all(-1)
    assert (executed.sum(1) == 1).all()  # the chunk the row executed is one of its candidate pairs
    torch.testing.assert_close(flat["distill_chunk"][:, :3][executed], flat["chunk"], atol=0, rtol=0)
    w = flat["distill_noise"].reshape(n, 3 + made, *tiny_base.noise_shape)
    torch.testing.assert_close(flat["distill_chunk"], tiny_base.sample_conditioned(flat["obs"], w).flatten(2),
                               atol=1e-5, rtol=0)
