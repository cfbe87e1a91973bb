"""The paper's fleet normalization: with normalization 'fleet' the statistics are over all N x M candidates of the
fleet at every decision, also when episode ends have moved the agents out of step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.envs import make_env
from lerobot_dfx.exploration.config import make_exploration
from lerobot_dfx.exploration.scoring import exploration_terms
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.collector import FleetCollector

# Time limits of 5, 6, 7 and 9 steps with chunks of 8: every agent's episodes end mid-chunk, at different steps.
LIMITS = (5, 6, 7, 9)


def desynchronized_collector(base, method: str, seed: int = 0, in_step: bool = False):
    venv = gym.vector.SyncVectorEnv([lambda t=t: make_env("two_route", max_episode_steps=t) for t in LIMITS],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    dims = agent_dims(base)
    torch.manual_seed(seed)
    agent = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"],
                        DSRLConfig(hidden=16, layers=1, ensemble_size=3))
    collector = FleetCollector(venv, base, agent, make_exploration(method), seed=seed, in_step=in_step)
    collector.reset()
    return collector


def record(collector):
    """(deciding agents, q the scorer saw) of every decision."""
    seen, terms = [], collector.scorer.terms

    def recording(agents, s, raw, chunks, q):
        out = terms(agents, s, raw, chunks, q)
        seen.append((np.asarray(agents), q.clone(), out))
        return out

    collector.scorer.terms = recording
    decisions = []
    collector.on_decision = lambda d: decisions.append(np.asarray(d.agents))
    return seen, decisions


def test_fleet_statistics_cover_all_n_x_m_candidates_when_agents_are_out_of_step(tiny_base):
    collector = desynchronized_collector(tiny_base, "dfexpense")
    seen, decisions = record(collector)
    for _ in range(60):
        collector.step()
    n, m = len(LIMITS), collector.spec.m
    assert any(len(d) < n for d in decisions), "the agents never fell out of step: the test would prove nothing"
    assert all(q.shape[:2] == (n, m) for _, q, _ in seen)  # every decision scored every agent's M candidates
    assert collector.stats.snapshot()["norm_set_mean"] == n * m
    # ... and standardized them together: e is DF-ExpEnse's over the N x M set, the deciding rows executed.
    _, q, terms = seen[-1]
    assert torch.allclose(terms.e, exploration_terms(q, 0.5, "min", "fleet").e)


@pytest.mark.parametrize("method, size", [("dfexpense_isolated", 3), ("maxq", 3)])
def test_other_normalizations_score_the_deciding_agents(tiny_base, method, size):
    collector = desynchronized_collector(tiny_base, method)
    seen, decisions = record(collector)
    for _ in range(40):
        collector.step()
    if method == "maxq":  # maxq is fleet-normalized too: N x M
        size = len(LIMITS) * collector.spec.m
        assert all(q.shape[0] == len(LIMITS) for _, q, _ in seen)
    else:  # isolated agents: one set of M per deciding agent
        assert all(q.shape[0] == len(agents) for agents, q, _ in seen)
    assert collector.stats.snapshot()["norm_set_mean"] == size


def test_non_deciding_agents_keep_their_chunks(tiny_base):
    collector = desynchronized_collector(tiny_base, "dfexpense")
    _, decisions = record(collector)
    for _ in range(60):
        count, chunks = len(decisions), collector.env_chunk.copy()
        collector.step()
        if len(decisions) > count and len(decisions[-1]) < len(LIMITS):
            others = np.setdiff1d(np.arange(len(LIMITS)), decisions[-1])
            assert (collector.env_chunk[others] == chunks[others]).all()  # scored for the statistics only
            return
    pytest.fail("no decision of part of the fleet in 60 steps")


def test_a_fleet_in_step_decides_together_after_mid_chunk_episode_ends(tiny_base):
    collector = desynchronized_collector(tiny_base, "dfexpense", in_step=True)
    seen, decisions = record(collector)
    n, m, chunk = len(LIMITS), collector.spec.m, tiny_base.n_action_steps
    executed, shown = [], []
    collector.on_step = lambda actions, *_: shown.append(actions)  # what a Rerun stream is given
    for _ in range(60):
        held_now, decided = collector.step_in_chunk >= chunk, len(decisions)
        rows = collector.step()
        held_now &= len(decisions) == decided  # held: their chunk had ended and no fleet decision came
        assert np.isnan(shown[-1][held_now]).all() and not np.isnan(shown[-1][~held_now]).any()
        if rows is not None:
            executed += rows["executed"].tolist()
    assert decisions and all(len(d) == n for d in decisions)  # every decision is the whole fleet's
    assert all(q.shape[:2] == (n, m) for _, q, _ in seen)
    assert collector.stats.snapshot()["norm_set_mean"] == n * m
    assert min(executed) < chunk  # episodes did end mid-chunk ...
    held = collector.stats.held_steps
    assert held > 0 and collector.stats.snapshot()["held_fraction"] == held / collector.stats.env_steps  # ... and waited
    assert sum(executed) <= collector.stats.env_steps - held  # rows only hold steps that were taken


def test_in_step_needs_a_vector_env_that_can_hold(tiny_base):
    venv = gym.vector.SyncVectorEnv([lambda: make_env("two_route")])  # next-step autoreset: cannot hold
    dims = agent_dims(tiny_base)
    agent = DSRLNAAgent(dims["obs_dim"], tiny_base.noise_shape, dims["chunk_dim"], DSRLConfig(hidden=16, layers=1))
    with pytest.raises(TypeError, match="in step"):
        FleetCollector(venv, tiny_base, agent, make_exploration("dfexpense"), in_step=True)
