"""ResFiT: the residual actor starts at the base, the base never changes, n-step rows are right for a fleet across
episode ends and time limits, demo rows mix into batches, and `--algo resfit` runs end to end (every preset: slow;
each preset in ResFiT's collector: test_finetune.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_dfx.agents.bootstrap import NextChunkRefresher
from lerobot_dfx.agents.resfit import ResFiTAgent, ResFiTConfig
from lerobot_dfx.exploration.config import ExplorationConfig
from lerobot_dfx.exploration.scoring import CandidateSpec
from lerobot_dfx.policies.finetuned import agent_dims
from lerobot_dfx.rl.collector import FleetCollector
from lerobot_dfx.rl.nstep import NStepAccumulator

GAMMA = 0.9


def tiny_agent(base, **overrides):
    dims = agent_dims(base)
    cfg = ResFiTConfig(hidden=16, layers=2, ensemble_size=3, batch_size=8, **overrides)
    return ResFiTAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], cfg)


def test_the_zero_initialised_residual_executes_exactly_the_base_action(tiny_base):
    agent = tiny_agent(tiny_base, exploration_std=0.0)
    s = torch.randn(3, agent_dims(tiny_base)["obs_dim"])
    noises, chunks = agent.propose_candidates(s, CandidateSpec(m=3, p=1), tiny_base, torch.Generator().manual_seed(0))
    assert torch.equal(chunks, tiny_base.sample_conditioned(s, noises))  # every candidate: the base's own sample
    chunk = agent.policy_chunk(s, tiny_base, torch.Generator().manual_seed(1))
    noise = torch.randn((3, *tiny_base.noise_shape), generator=torch.Generator().manual_seed(1))
    assert torch.equal(chunk, tiny_base.sample_conditioned(s, noise))


def test_the_residual_at_bound_share_counts_entries_at_the_tanh_bound(tiny_base):
    agent = tiny_agent(tiny_base, action_scale=0.1)
    s, a_base = torch.randn(4, agent_dims(tiny_base)["obs_dim"]), torch.zeros(4, agent.chunk_dim)
    assert agent.residual_at_bound(s, a_base) == 0.0  # the zero-initialised residual: r = 0 everywhere
    last = agent.actor.net[-1]
    with torch.no_grad():  # f = +10 on the first half of the entries (r = 0.1), -0.1 on the rest (r = -0.01)
        last.bias[: agent.chunk_dim // 2] = 10.0
        last.bias[agent.chunk_dim // 2:] = -0.1
    r = agent.actor(s, a_base)
    assert r[:, : agent.chunk_dim // 2].abs().min() >= 0.095 and r[:, agent.chunk_dim // 2:].abs().max() < 0.095
    assert agent.residual_at_bound(s, a_base) == pytest.approx((agent.chunk_dim // 2) / agent.chunk_dim)


def test_exploration_noise_only_touches_the_actor_candidates_not_bcsr(tiny_base):
    agent = tiny_agent(tiny_base, exploration_std=0.05)
    s = torch.randn(2, agent_dims(tiny_base)["obs_dim"])
    noises, chunks = agent.propose_candidates(s, CandidateSpec(m=3, p=1), tiny_base, torch.Generator().manual_seed(0))
    base_chunks = tiny_base.sample_conditioned(s, noises)
    assert torch.equal(chunks[:, 0], base_chunks[:, 0])  # BC-SR: the base's sample, no residual
    delta = (chunks[:, 1:] - base_chunks[:, 1:]).abs()
    assert 0 < delta.mean() < 0.2 and chunks.abs().max() <= 1.0


def test_nstep_rows_per_agent_across_a_terminal_and_a_time_limit():
    # Three agents, decisions interleaved as a fleet produces them. Agent 0: r = 1, 2, 3 (terminal), then 4, 5.
    # Agent 1: r = 10, 20 (time limit). Agent 2: r = 100, 200, 300, 400 (episode goes on).
    script = [  # (agent, reward, terminal, truncated)
        (0, 1.0, False, False), (1, 10.0, False, False), (2, 100.0, False, False),
        (0, 2.0, False, False), (1, 20.0, False, True), (2, 200.0, False, False),
        (0, 3.0, True, False), (2, 300.0, False, False), (0, 4.0, False, False), (2, 400.0, False, False),
        (0, 5.0, False, False),
    ]
    acc, out = NStepAccumulator(3, GAMMA, n_agents=3), []
    for i, (agent, r, term, trunc) in enumerate(script):
        rows = acc.add({"obs": torch.tensor([[float(i)]]), "noise": torch.zeros(1, 1), "chunk": torch.zeros(1, 1),
                        "executed": torch.tensor([4]), "reward": torch.tensor([r]), "next_obs": torch.tensor([[i + 0.5]]),
                        "terminal": torch.tensor([term]), "truncated": torch.tensor([trunc]),
                        "nsteps": torch.tensor([1]), "agent": torch.tensor([agent])})
        if rows is not None:
            out += [{k: v[j].item() for k, v in rows.items()} for j in range(len(rows["reward"]))]
    g = GAMMA
    got = {(r["agent"], r["obs"]): (r["reward"], r["nsteps"], r["next_obs"], r["terminal"], r["truncated"]) for r in out}
    expected = {
        (0, 0.0): (1 + g * 2 + g * g * 3, 3, 6.5, True, False),  # full window ending in the terminal
        (0, 3.0): (2 + g * 3, 2, 6.5, True, False),  # cut at the terminal
        (0, 6.0): (3.0, 1, 6.5, True, False),
        (1, 1.0): (10 + g * 20, 2, 4.5, False, True),  # cut at the time limit: bootstraps from the final obs
        (1, 4.0): (20.0, 1, 4.5, False, True),
        (2, 2.0): (100 + g * 200 + g * g * 300, 3, 7.5, False, False),
        (2, 5.0): (200 + g * 300 + g * g * 400, 3, 9.5, False, False),
        (0, 8.0): (4 + g * 5, None, None, None, None),  # still pending: not emitted yet
    }
    expected.pop((0, 8.0))
    assert set(got) == set(expected)
    for key, (reward, nsteps, next_obs, term, trunc) in expected.items():
        assert got[key][0] == pytest.approx(reward) and got[key][1:] == (nsteps, next_obs, term, trunc), key


def test_nstep_td_target_discounts_by_gamma_to_the_nsteps(tiny_base):
    agent = tiny_agent(tiny_base, n_step=3, gamma=GAMMA)
    d = agent_dims(tiny_base)
    s_next, a_next = torch.randn(4, d["obs_dim"]), torch.rand(4, d["chunk_dim"]) * 2 - 1
    reward = torch.tensor([1.0, 2.0, 3.0, 4.0])
    nsteps, terminal = torch.tensor([3, 2, 1, 3]), torch.tensor([False, False, False, True])
    discount = GAMMA ** nsteps.float() * (1 - terminal.float())
    agent.cfg.target_noise_std = 0.0  # no smoothing: the target is a deterministic function
    y = agent.td_target(reward, s_next, a_next, discount, torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(0)
    torch.randn(a_next.shape, generator=g)  # td_target draws the smoothing noise first (scaled by 0 here) ...
    pair = torch.randperm(3, generator=g)[:2]  # ... then the random pair of heads
    a = (a_next + agent.actor_target(s_next, a_next)).clamp(-1, 1)
    q = agent.critic_target(torch.cat([s_next, a], -1))[:, pair].amin(-1)
    torch.testing.assert_close(y, reward + discount * q)
    assert y[3] == reward[3]  # a terminal does not bootstrap


def test_collector_rows_through_nstep_in_a_vector_env_of_several_agents(tiny_base):
    """Against a hand computation from each agent's own one-step rows: episode ends (time limit 6, chunks of 4,
    so a chunk is cut) and agents out of step."""
    from lerobot_dfx.envs import make_vector_env

    venv = make_vector_env("two_route", 3, max_episode_steps=6)
    agent = tiny_agent(tiny_base)
    collector = FleetCollector(venv, tiny_base, agent, ExplorationConfig(m=3, p=1), seed=0)
    collector.reset()
    acc, one_step, n_step = NStepAccumulator(3, GAMMA, 3), [], []
    for _ in range(40):
        rows = collector.step()
        if rows is None:
            continue
        one_step += [{k: v[j] for k, v in rows.items()} for j in range(len(rows["reward"]))]
        out = acc.add(rows)
        if out is not None:
            n_step += [{k: v[j] for k, v in out.items()} for j in range(len(out["reward"]))]
    venv.close()
    assert any(r["truncated"] for r in one_step) and any(r["executed"] < 4 for r in one_step)
    by_agent = {a: [r for r in one_step if r["agent"] == a] for a in range(3)}
    checked = 0
    for row in n_step:
        seq = by_agent[int(row["agent"])]
        i = next(i for i, r in enumerate(seq) if torch.equal(r["obs"], row["obs"]) and torch.equal(r["chunk"], row["chunk"]))
        window = []
        for r in seq[i : i + 3]:
            window.append(r)
            if r["terminal"] or r["truncated"]:
                break
        assert int(row["nsteps"]) == len(window)
        assert float(row["reward"]) == pytest.approx(sum(GAMMA**k * float(r["reward"]) for k, r in enumerate(window)))
        assert torch.equal(row["next_obs"], window[-1]["next_obs"])
        assert bool(row["truncated"]) == bool(window[-1]["truncated"]) and bool(row["terminal"]) == bool(window[-1]["terminal"])
        checked += 1
    assert checked >= 10


def test_training_leaves_the_base_bit_identical_and_moves_the_residual(tiny_base):
    from lerobot_dfx.envs import make_vector_env
    from lerobot_dfx.rl.buffer import ReplayBuffer

    before = {k: v.clone() for k, v in tiny_base.policy.state_dict().items()}
    venv = make_vector_env("two_route", 2)
    agent = tiny_agent(tiny_base, critic_warmup_steps=0, actor_delay=1, offline_fraction=0.0)
    dims = agent_dims(tiny_base)
    buffer = ReplayBuffer(1000, dims["obs_dim"], dims["noise_shape"][0] * dims["noise_shape"][1], dims["chunk_dim"])
    collector = FleetCollector(venv, tiny_base, agent, ExplorationConfig(), seed=0)
    collector.reset()
    g = torch.Generator().manual_seed(0)
    actor_before = [p.clone() for p in agent.actor.parameters()]
    for _ in range(60):
        rows = collector.step()
        if rows is not None:
            buffer.add(**rows)
        if len(buffer) >= 8:
            stats = agent.update(buffer.sample(8, g), tiny_base, g)
    venv.close()
    assert "actor_loss" in stats and np.isfinite(stats["q_action_loss"])
    assert all(torch.equal(v, tiny_base.policy.state_dict()[k]) for k, v in before.items())
    assert not all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))


def test_demo_rows_cover_every_frame_and_end_episodes_like_the_env(demo_dataset, tiny_base):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset
    from lerobot_dfx.rl.offline import demo_decision_rows, demo_replay

    dataset = load_dataset("local/test", str(demo_dataset))
    rows = demo_decision_rows(dataset, tiny_base)
    frames = dataset.meta.total_frames
    assert len(rows["reward"]) == frames  # every frame starts one row
    hf = dataset.hf_dataset.with_format("torch")[:]
    # Each episode ends once per start offset that fits in it: terminal iff the demo succeeded.
    episodes = dataset.meta.total_episodes
    ends = rows["terminal"] | rows["truncated"]
    assert episodes <= int(ends.sum()) <= 4 * episodes
    assert float(rows["reward"].sum()) == pytest.approx(float(hf["next.reward"].sum()) * 4)  # each frame in 4 chunks
    replay = demo_replay(dataset, tiny_base, n_step=3, gamma=GAMMA)
    assert len(replay) == frames and int(replay.data["nsteps"].max()) == 3


def test_batches_mix_online_and_demo_rows_by_the_offline_fraction():
    from lerobot_dfx.rl.buffer import ReplayBuffer
    from lerobot_dfx.rl.trainer import sample_batch

    def filled(value):
        buf = ReplayBuffer(10, 1, 1, 1)
        buf.add(obs=torch.full((10, 1), value), noise=torch.zeros(10, 1), chunk=torch.zeros(10, 1),
                reward=torch.zeros(10), next_obs=torch.zeros(10, 1), terminal=torch.zeros(10, dtype=torch.bool),
                truncated=torch.zeros(10, dtype=torch.bool), executed=torch.ones(10), nsteps=torch.ones(10))
        return buf

    batch = sample_batch(filled(1.0), filled(-1.0), ResFiTConfig(batch_size=20, offline_fraction=0.25),
                         torch.Generator().manual_seed(0))
    assert batch["obs"].shape == (20, 1) and int((batch["obs"] < 0).sum()) == 5


# ---- base_chunks='stored': a_base(s) and a_base(s') made once per row, no base call in an update -----------------
class RecordingRefresher(NextChunkRefresher):
    """A NextChunkRefresher that also records what it was asked for: (rows, s', w') of each request."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.log = []

    def requests(self):
        out = super().requests()
        if out is not None:
            self.log.append((self._pending.clone(), *out))
        return out


def stored_collection(base, agent, preset: str, steps: int = 40, seed: int = 0):
    """A 3-agent fleet collecting `steps` env steps for `agent` into a buffer laid out as the trainer lays it out."""
    from lerobot_dfx.envs import make_vector_env
    from lerobot_dfx.exploration.config import make_exploration
    from lerobot_dfx.rl.buffer import ReplayBuffer

    dims = agent_dims(base)
    venv = make_vector_env("two_route", 3, max_episode_steps=10)
    collector = FleetCollector(venv, base, agent, make_exploration(preset), seed=seed)
    buffer = ReplayBuffer(500, dims["obs_dim"], dims["noise_shape"][0] * dims["noise_shape"][1], dims["chunk_dim"],
                          distill_pairs=agent.row_pairs(collector.spec.m), next_chunks=agent.refresh_rows > 0)
    if agent.refresh_rows:
        collector.refresher = RecordingRefresher(agent, buffer, agent.refresh_rows, torch.Generator().manual_seed(7))
    collector.reset()
    executed = []
    for _ in range(steps):
        rows = collector.step()
        if rows is not None:
            buffer.add(**rows)
            executed.append(rows["chunk"])
    venv.close()
    return collector, buffer, torch.cat(executed)


def test_stored_base_chunks_execute_the_same_chunks_and_keep_exact_base_samples(tiny_base):
    """The collection is the same with the base chunks stored (the same executed chunks from the same seed); each
    row keeps a_base(s) = pi_dp(s, w) for its own w ~ N(0, I), and gets a_base(s') = pi_dp(s', w') once, at a later
    decision's base call, from its own next observation (a time limit's final one included)."""
    fresh, stored = tiny_agent(tiny_base), tiny_agent(tiny_base, base_chunks="stored", refresh_rows=4)
    stored.load_state_dict(fresh.state_dict())
    _, _, executed_fresh = stored_collection(tiny_base, fresh, "dfexpense")
    collector, buffer, executed = stored_collection(tiny_base, stored, "dfexpense")
    torch.testing.assert_close(executed, executed_fresh, rtol=0, atol=1e-5)  # the base's batches differ: rounding
    n = len(buffer)
    d = buffer.data
    torch.testing.assert_close(d["distill_chunk"][:n, 0], tiny_base.sample_conditioned(
        d["obs"][:n], d["distill_noise"][:n, 0].reshape(n, *tiny_base.noise_shape)).flatten(1), atol=1e-5, rtol=0)
    made = torch.cat([rows for rows, _, _ in collector.refresher.log])
    assert len(made) == len(set(made.tolist()))  # every row's a_base(s') is made once, never remade
    for rows, s_next, w in collector.refresher.log:
        assert torch.equal(s_next, d["next_obs"][rows])
        torch.testing.assert_close(d["next_chunk"][rows], tiny_base.sample_conditioned(s_next, w).flatten(1),
                                   atol=1e-5, rtol=0)
    assert bool(d["truncated"][:n].any()) and set(made.tolist()) >= set(
        (~d["terminal"][: n - 3]).nonzero().squeeze(-1).tolist())  # all but the last decision's rows have theirs


def test_the_stored_base_chunks_do_not_depend_on_the_exploration_method(tiny_base):
    """One learner for every method: a row's a_base(s) noise comes from a stream of its own, not the candidates' (a
    vanilla fleet draws 1 candidate per decision, DF-ExpEnse 3), so the same seed gives every method the same w."""
    collected = {}
    for preset in ("vanilla", "dfexpense"):
        agent = tiny_agent(tiny_base, base_chunks="stored")
        _, buffer, _ = stored_collection(tiny_base, agent, preset, steps=12)
        collected[preset] = buffer.data["distill_noise"][: len(buffer)]
    rows = min(len(v) for v in collected.values())
    assert rows >= 6 and torch.equal(collected["vanilla"][:rows], collected["dfexpense"][:rows])


def test_an_update_on_stored_base_chunks_makes_no_base_call_and_reads_the_rows(tiny_base):
    from test_dsrl import NoBase

    agent = tiny_agent(tiny_base, base_chunks="stored", critic_warmup_steps=0, actor_delay=1)
    _, buffer, _ = stored_collection(tiny_base, agent, "dfexpense")
    batch = buffer.sample(8, torch.Generator().manual_seed(0))
    with torch.no_grad():  # f = +10 on a third of the entries: the logged share is then not 0
        agent.actor.net[-1].bias[: agent.chunk_dim // 3] = 10.0
    a_next, a_base = agent.base_chunks(batch, NoBase(tiny_base))
    before = agent.residual_at_bound(batch["obs"], a_base)
    stats = agent.update(batch, NoBase(tiny_base), torch.Generator().manual_seed(1))
    assert np.isfinite(stats["q_action_loss"]) and "actor_loss" in stats
    assert torch.equal(a_next, batch["next_chunk"]) and torch.equal(a_base, batch["distill_chunk"][:, 0])
    assert before > 0 and stats["residual_at_bound"] == before  # the share of the residual the actor step used


def test_nstep_rows_keep_their_own_decisions_stored_fields():
    acc = NStepAccumulator(2, GAMMA, n_agents=1)
    out = [acc.add({"obs": torch.tensor([[float(i)]]), "noise": torch.zeros(1, 1), "chunk": torch.zeros(1, 1),
                    "executed": torch.tensor([4]), "reward": torch.tensor([1.0]), "next_obs": torch.tensor([[i + 1.0]]),
                    "terminal": torch.tensor([False]), "truncated": torch.tensor([i == 2]),
                    "nsteps": torch.tensor([1]), "agent": torch.tensor([0]),
                    "distill_chunk": torch.full((1, 1, 2), float(i))}) for i in range(3)]
    rows = {k: torch.cat([o[k] for o in out if o is not None]) for k in out[1]}
    assert rows["obs"].flatten().tolist() == [0.0, 1.0, 2.0] and rows["nsteps"].tolist() == [2, 2, 1]
    assert rows["distill_chunk"][:, 0, 0].tolist() == [0.0, 1.0, 2.0]  # a_base(s) of the row's own decision


def test_demo_rows_get_their_own_base_chunks_once_when_they_are_stored(demo_dataset, tiny_base):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset
    from lerobot_dfx.rl.buffer import NOT_NEEDED
    from lerobot_dfx.rl.offline import demo_replay
    from lerobot_dfx.rl.trainer import sample_batch

    dataset = load_dataset("local/test", str(demo_dataset))
    replay = demo_replay(dataset, tiny_base, n_step=3, gamma=GAMMA, base_chunks=True,
                         generator=torch.Generator().manual_seed(0))
    d, n = replay.data, len(replay)
    assert replay.sampleable() == n and int((d["next_chunk_made"] == NOT_NEEDED).sum()) == int(d["terminal"].sum())
    torch.testing.assert_close(d["distill_chunk"][:, 0], tiny_base.sample_conditioned(
        d["obs"], d["distill_noise"][:, 0].reshape(n, *tiny_base.noise_shape)).flatten(1), atol=1e-5, rtol=0)
    assert d["next_chunk"][~d["terminal"]].abs().sum() > 0
    agent = tiny_agent(tiny_base, base_chunks="stored")
    _, online, _ = stored_collection(tiny_base, agent, "vanilla", steps=24)
    batch = sample_batch(online, replay, agent.cfg, torch.Generator().manual_seed(0))  # both halves: the same fields
    assert batch["next_chunk"].shape == (8, agent.chunk_dim) and batch["distill_chunk"].shape == (8, 1, agent.chunk_dim)


def resfit_args(base_dir, demos, out, preset, task="two_route", steps=96, extra=()):
    return [
        "finetune", "--algorithm.type=resfit", f"--base.path={base_dir}", f"--task={task}", f"--preset={preset}",
        f"--output_dir={out}", f"--total_env_steps={steps}", f"--eval_every={steps}", "--eval_episodes=2",
        "--eval_n_envs=2", "--n_envs=2", "--learning_starts=8", "--algorithm.hidden=16", "--algorithm.layers=2",
        "--algorithm.ensemble_size=3", "--algorithm.batch_size=8", "--algorithm.critic_warmup_steps=2",
        f"--demos.root={demos}", "--demos.repo_id=local/test", *extra,
    ]


def residual_stats_script():
    """scripts/resfit_residual_stats.py as a module."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "resfit_residual_stats.py"
    spec = importlib.util.spec_from_file_location("resfit_residual_stats", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("preset", [p if p == "dfexpense" else pytest.param(p, marks=pytest.mark.slow) for p in
                                    ("vanilla", "maxq", "maxq_bcsr", "dfexpense", "dfexpense_isolated",
                                     "dfexpense_nobcsr", "dfexpense_mean", "dfexpense_sample")])
def test_resfit_runs_every_preset_on_the_builtin_task_and_eval_loads_it(preset, tiny_base_dir, demo_dataset, tmp_path):
    """ResFiT's whole run (with demo rows, the base chunks stored per row as the Lift config has them: online rows'
    a_base(s) and later a_base(s'), demo rows' own, n-step windows carrying them, a checkpoint of them) and eval of
    its folder. Only dfexpense in the default run; the other presets are slow:
    test_finetune.py::test_every_preset_drives_the_fleet_collector[resfit-*] tests each of them as ResFiT's collector
    configuration. The fresh base chunks (the default) run end to end in
    test_task_suites.py::test_resfit_runs_every_preset_on_a_robosuite_task."""
    from lerobot_dfx.cli import main

    out = tmp_path / "run"
    extra = ("--algorithm.base_chunks=stored", "--algorithm.n_step=2", "--checkpoint_every=48")
    assert main(resfit_args(tiny_base_dir, demo_dataset, out, preset, extra=extra)) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == "resfit" and summary["env_steps"] == 96 and summary["updates"] > 0
    config = json.loads((out / "run_config.json").read_text())
    assert config["offline_rows"] > 0
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert np.isfinite(last["q_action_loss"]) and "residual_abs" in last  # the actor learned too
    assert 0.0 <= last["residual_at_bound"] <= 1.0
    stats = residual_stats_script().residual_stats(str(out), episodes=2, n_envs=2, seed=0, mode="deterministic")
    assert stats["task"] == "two_route" and stats["decisions"] > 0 and 0.0 <= stats["share_at_bound"] <= 1.0
    assert "time_learn_base_s" not in last and last["time_collect_base_s"] > 0  # no base call in the learner
    assert "next_chunk_age" not in last  # ResFiT's a_base(s') never lag the learner
    assert main(["eval", f"--policy.path={out}", "--episodes=2", "--n_envs=2", f"--output={tmp_path / 'e.json'}"]) == 0


def test_resfit_without_demos_for_another_task_is_a_clear_error(tiny_base_dir, tmp_path):
    from lerobot_dfx.commands.finetune import FinetuneConfig
    from lerobot_dfx.errors import ConfigError

    with pytest.raises(ConfigError, match="--demos.root"):  # when the config is made, before anything runs
        FinetuneConfig(algorithm=ResFiTConfig(), task="hopper", output_dir=str(tmp_path / "r"))
