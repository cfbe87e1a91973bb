"""One learner for every exploration method: methods differ only in how they collect.

Two guarantees the comparisons (docs/results/claims.md) rest on:
- paired seeds: the same seed gives every method the same initial actor and critics and the same evaluation
  episodes (env seeds and the evaluation's noise), so a per-seed difference measures the method, not the draw;
- the updates' inputs do not depend on the method: the same replay rows give the same distillation pairs, the same
  TD targets and so the same networks, whatever collected them. The default learner (stored pairs, kept a') and
  the paper's fresh pairs hold to this; `distill_source="collected"` (each decision's own candidates) does not.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import SHORT_EPISODES, tiny_args
from test_collector import AGENTS, fleet

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.cli import parse_config
from lerobot_dfx.commands.finetune import FinetuneConfig
from lerobot_dfx.exploration.config import make_exploration
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.checkpoint import load_buffer_state
from lerobot_dfx.rl.collector import FleetCollector
from lerobot_dfx.utils import seed_everything, stream_seed


def make_trainer(base_dir, out, preset: str, extra=()):
    """A Trainer as `lerobot-dfx finetune` builds it (seeded the same way), without running it."""
    from lerobot_dfx.rl.distributed import DistributedContext
    from lerobot_dfx.rl.trainer import Trainer

    cfg = parse_config(FinetuneConfig, tiny_args(base_dir, out, preset=preset)[1:] + list(extra), "test")
    seed_everything(cfg.seed)
    return Trainer(cfg, DistributedContext.from_env(device=cfg.device), out, out / "checkpoints", progress=False)


def learner_tensors(agent) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.state_dict().items()}


def assert_same_tensors(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


@pytest.fixture(scope="module")
def trainers(tiny_base_dir, tmp_path_factory):
    """Built once: vanilla, DF-ExpEnse, Max-Q and E3B-State (a baseline with models of its own) on seed 0."""
    small = ["--explorer.batch_size=4"]  # E3B's models learn from the tiny run's first rows on
    made = {p: make_trainer(tiny_base_dir, tmp_path_factory.mktemp(p) / "run", p, small)
            for p in ("vanilla", "dfexpense", "maxq", "e3b_state")}
    yield made
    for t in made.values():
        t.close()


def test_paired_seeds_give_every_method_the_same_initial_learner_and_evaluation(trainers):
    reference = learner_tensors(trainers["vanilla"].agent)
    evals = {}
    for preset, trainer in trainers.items():
        assert_same_tensors(learner_tensors(trainer.agent), reference)
        ev = trainer.evaluate(0)
        evals[preset] = (ev["eval_stochastic_success_rate"], ev["eval_stochastic_return"])
        assert trainer.evaluate(0)["eval_stochastic_return"] == ev["eval_stochastic_return"]  # each eval alike
    assert len(set(evals.values())) == 1, evals


def test_the_updates_do_not_depend_on_the_exploration_method(trainers):
    """The same replay rows and learner state give the same update for every method: identical networks after a
    training call (a baseline's own models learn from a stream of their own, not the learner's)."""
    for trainer in trainers.values():  # each collects its own rows first (a baseline's models get data to learn)
        while len(trainer.buffer) < trainer.cfg.learning_starts:
            trainer.collect_step()
    source = trainers["dfexpense"]  # its rows and learner are then given to every method
    state, start = source.buffer.state_dict(), learner_tensors(source.agent)
    after = {}
    for preset, trainer in trainers.items():
        load_buffer_state(trainer.buffer, state)
        trainer.agent.load_state_dict(start)
        trainer.generator.manual_seed(123)
        for _ in range(2):  # two training calls: a stream the first one shared would show in the second
            trainer.train(decisions=4 * trainer.cfg.n_envs)
        after[preset] = learner_tensors(trainer.agent)
    for preset in after:
        assert_same_tensors(after[preset], after["vanilla"])
    assert not torch.equal(after["vanilla"]["log_alpha"], start["log_alpha"])  # it did learn


def first_decision_rows(base, preset: str, cfg: DSRLConfig):
    """The replay rows of the fleet's first decision under `preset`, collected from the same reset."""
    torch.manual_seed(0)
    dims = agent_dims(base)
    agent = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)
    collector = FleetCollector(fleet(AGENTS), base, agent, make_exploration(preset), seed=0)
    collector.reset()
    rows = None
    while rows is None:
        rows = collector.step()
    return rows


@pytest.mark.parametrize("source, fair", [("stored", True), ("collected", False)])
def test_stored_pairs_are_the_methods_own_only_with_collected_pairs(tiny_base, source, fair):
    """Stored pairs draw their w ~ N(0, I) from a stream of their own: rows of the same states carry the same
    pairs under every method. 'collected' pairs are the decision's candidates: their number and values are the
    method's (vanilla: 1, DF-ExpEnse: M = 3), so its updates depend on the exploration (not for comparisons)."""
    cfg = DSRLConfig(hidden=16, layers=2, ensemble_size=4, distill_source=source, pairs_per_row=2)
    vanilla, dfexpense = (first_decision_rows(tiny_base, p, cfg) for p in ("vanilla", "dfexpense"))
    torch.testing.assert_close(vanilla["obs"], dfexpense["obs"], rtol=0, atol=0)  # the same states
    same = vanilla["distill_noise"].shape == dfexpense["distill_noise"].shape and all(
        torch.equal(vanilla[k], dfexpense[k]) for k in ("distill_noise", "distill_chunk"))
    assert same == fair


def test_the_default_learner_is_the_fair_one():
    cfg = DSRLConfig()
    assert cfg.distill_source == "stored" and cfg.td_bootstrap == "refreshed"
    agent = DSRLNAAgent(4, (4, 2), 8, cfg)
    assert agent.row_pairs(1) == agent.row_pairs(3) == cfg.pairs_per_row  # as many pairs whatever M is


def test_streams_are_distinct_and_depend_on_seed_and_name_only():
    seeds = {stream_seed(s, n) for s in range(4) for n in ("distill_pairs", "explorer", "eval_noise")}
    assert len(seeds) == 12 and stream_seed(3, "explorer") == stream_seed(3, "explorer")
    assert all(0 <= s < 2**63 for s in seeds) and np.int64(max(seeds)) > 0


def test_the_evaluation_size_does_not_change_what_is_learned(tiny_base_dir, tmp_path):
    # A cheaper evaluation (fewer episodes per point) changes the curve's resolution, not the run: the evaluation
    # draws from streams of its own, so the learner's networks come out bit for bit the same. (Episodes of 10 steps:
    # the evaluations cost a third as much, and what is checked does not depend on their length.)
    from safetensors.torch import load_file

    from lerobot_dfx.cli import main

    runs = {n: tmp_path / f"eval{n}" for n in (2, 5)}
    for n, out in runs.items():
        args = [a for a in tiny_args(tiny_base_dir, out, steps=96) if not a.startswith("--eval_episodes")]
        assert main([*args, f"--eval_episodes={n}", "--final_eval_episodes=0", SHORT_EPISODES]) == 0
    weights = [load_file(out / "model.safetensors") for out in runs.values()]
    assert_same_tensors(*weights)
    rows = [(out / "metrics.jsonl").read_text().splitlines() for out in runs.values()]
    assert len(rows[0]) == len(rows[1])
