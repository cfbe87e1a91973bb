"""The Rerun exploration stream: a tiny finetune saved to an .rrd and read back with Rerun's own reader (the SDK's
`rerun.chunk.RrdReader` and the `rerun rrd` CLI), the logged e-scores checked against the selector's; mode 'off'
never imports Rerun; `every` rate-limits; bad modes are config errors."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.exploration.scoring import exploration_terms
from lerobot_dfx.rl.collector import Decision
from lerobot_dfx.viz.rerun_stream import TERMS, RerunConfig, RerunStream, rrd_reader

RERUN_CLI = Path(sys.executable).parent / "rerun"


def read_rrd(path) -> tuple[dict[str, dict[int, list]], set[str]]:
    """{entity: {env_steps: Scalars row}} of the temporal Scalars, and every entity path in the recording."""
    scalars, entities = defaultdict(dict), set()
    for chunk in rrd_reader(path).stream():
        entities.add(chunk.entity_path.lstrip("/"))
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names and "env_steps" in batch.schema.names:
            for t, v in zip(batch.column("env_steps").to_pylist(), batch.column("Scalars:scalars").to_pylist()):
                scalars[chunk.entity_path.lstrip("/")][t] = v
    return scalars, entities


def test_finetune_saves_the_selector_scores(tiny_run):
    """The shared tiny run streamed every decision to its exploration.rrd (`--rerun.mode=save --rerun.every=1`)."""
    decided = tiny_run.decisions  # (env_steps at the decision, Decision) as the selector made them
    rrd = tiny_run.dir / "exploration.rrd"
    assert rrd.is_file()
    scalars, entities = read_rrd(rrd)

    for n in range(4):
        for m in range(3):
            for term in TERMS:
                assert f"fleet/agent_{n}/candidates/{m}/{term}" in scalars
        for name in ("chosen", "chosen_bcsr", "action"):
            assert f"fleet/agent_{n}/{name}" in scalars
        assert f"fleet/agent_{n}/paths" in entities and f"fleet/agent_{n}/scene/walls" in entities
    for name in ("train/eval_success_rate", "train/q_action_loss", "episodes/return", "episodes/success"):
        assert name in scalars, name
    assert "episodes/log" in entities
    assert sorted(scalars["train/eval_success_rate"]) == [0, 40, 80]
    assert len(scalars["episodes/return"]) >= 1

    assert len(decided) > 5
    for steps, d in decided:
        e = d.terms.e
        assert torch.equal(d.chosen, e.argmax(-1))  # argmax selection: the executed candidate is the best e
        for j, n in enumerate(d.agents):
            logged = [scalars[f"fleet/agent_{n}/candidates/{m}/e"][steps][0] for m in range(3)]
            np.testing.assert_allclose(logged, e[j].numpy(), rtol=0, atol=1e-6)
            assert scalars[f"fleet/agent_{n}/chosen"][steps] == [int(d.chosen[j])]
            assert scalars[f"fleet/agent_{n}/chosen_bcsr"][steps] == [float(d.is_bcsr[d.chosen[j]])]
            v_bar = [scalars[f"fleet/agent_{n}/candidates/{m}/v_bar"][steps][0] for m in range(3)]
            np.testing.assert_allclose(v_bar, d.terms.v_bar[j].numpy(), atol=1e-6)

    # Rerun's CLI loads it too.
    proc = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_mode_off_logs_nothing_and_never_imports_rerun(tiny_base_dir, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # any `import rerun` now raises ImportError
    monkeypatch.setitem(sys.modules, "rerun_bindings", None)
    stream = RerunStream(RerunConfig())
    assert not stream.enabled and stream.rec is None
    assert not stream.log_decision(object(), 0) and not stream.log_step(0, np.zeros((1, 2)))
    stream.log_scalars({"env_steps": 0, "q_mean": 1.0})
    stream.log_episode_end(0, 0, True, 1.0)
    stream.close()
    out = tmp_path / "run"
    assert main(tiny_args(tiny_base_dir, out, steps=16) + ["--eval_every=16", SHORT_EPISODES]) == 0
    assert (out / "summary.json").is_file() and not list(out.glob("*.rrd"))


def fake_decision(n=2, m=3, seed=0) -> Decision:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, m, 4, generator=g)
    terms = exploration_terms(q, 0.5)
    return Decision(np.arange(n), torch.zeros(n, m, 4, 2), torch.zeros(n, m, 4, 2), torch.arange(m) < 1,
                    terms.e.argmax(-1), terms, q)


def test_every_rate_limits_decisions_and_their_steps(tmp_path):
    path = tmp_path / "r.rrd"
    stream = RerunStream(RerunConfig(mode="save", path=str(path), every=3), task="two_route", n_agents=2)
    logged, decisions = [], []
    for k in range(7):
        decisions.append(fake_decision(seed=k))
        logged.append(stream.log_decision(decisions[-1], env_steps=10 * k))
        stream.log_step(10 * k + 1, np.full((2, 2), float(k)))
    stream.close()
    assert logged == [True, False, False, True, False, False, True]
    assert stream.rounds == 7 and stream.logged_rounds == 3
    scalars, _ = read_rrd(path)
    e = scalars["fleet/agent_1/candidates/2/e"]
    assert sorted(e) == [0, 30, 60]
    assert e[30][0] == pytest.approx(float(decisions[3].terms.e[1, 2]), abs=1e-6)
    assert sorted(scalars["fleet/agent_0/action"]) == [1, 31, 61]  # only the steps of logged rounds
    assert scalars["fleet/agent_0/action"][31] == [3.0, 3.0]


def blueprint_queries(path) -> dict[str, list[str]]:
    """{view name: its ViewContents queries} of the blueprint saved in an .rrd."""
    reader = rrd_reader(path)
    names, queries = {}, {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        view = chunk.entity_path.strip("/").split("/")[:2]
        for column, into in (("ViewBlueprint:display_name", names), ("ViewContents:query", queries)):
            if column in batch.schema.names:
                into["/".join(view)] = batch.column(column).to_pylist()[-1]
    return {names[v][0]: q for v, q in queries.items() if v in names}


def test_blueprint_views_list_every_agents_entities(tmp_path):
    """Rerun matches whole paths and a trailing /** only: a `*` inside a query would leave its view empty (as the
    score views were before the real viewer was looked at: scripts/screenshot_rerun_viewer.py)."""
    path = tmp_path / "r.rrd"
    stream = RerunStream(RerunConfig(mode="save", path=str(path)), task="two_route", n_agents=2, candidates=4)
    stream.log_decision(fake_decision(), env_steps=0)
    stream.close()
    queries = blueprint_queries(path)
    for view, qs in queries.items():
        for q in qs:
            assert "*" not in q.removesuffix("/**"), (view, q)
    assert {"$origin/agent_1/candidates/3/e", "$origin/agent_0/candidates/0/e"} <= set(queries["e"])
    assert set(queries["chosen candidate (index, BC-SR)"]) == {f"$origin/agent_{n}/{k}" for n in (0, 1)
                                                               for k in ("chosen", "chosen_bcsr")}
    assert set(queries["executed actions"]) == {"$origin/agent_0/action", "$origin/agent_1/action"}
    assert "$origin/eval_success_rate" in queries["success rates"]
    assert "-$origin/decisions" in queries["training"] and "$origin/**" in queries["training"]


def test_bad_rerun_config(tiny_base_dir, tmp_path, capsys):
    with pytest.raises(ConfigError, match="off, spawn, connect, save"):
        RerunConfig(mode="live").validate()
    with pytest.raises(ConfigError, match="off, spawn, connect, save"):
        RerunStream(RerunConfig(mode="live"))
    with pytest.raises(ConfigError, match="every must be >= 1"):
        RerunConfig(mode="save", every=0).validate()
    assert main(tiny_args(tiny_base_dir, tmp_path / "a") + ["--rerun.mode=live"]) == 2
    err = capsys.readouterr().err
    assert "rerun.mode must be one of off, spawn, connect, save" in err and "'live'" in err
    assert not (tmp_path / "a").exists()  # refused before anything was built
    assert main(["eval", "--rerun.mode=Save", "--episodes=1", "--output="]) == 2
    assert "rerun.mode must be one of" in capsys.readouterr().err
    # the wait on a viewer (issue 28): 0 would drop the tail even of a viewer that is there
    with pytest.raises(ConfigError, match=r"^timeout_s=0: must be a finite number > 0$"):
        RerunConfig(mode="connect", timeout_s=0)
    assert main(tiny_args(tiny_base_dir, tmp_path / "b") + ["--rerun.mode=connect", "--rerun.timeout_s=nan"]) == 2
    assert "--rerun.timeout_s=nan: must be a finite number > 0" in capsys.readouterr().err
    # an address rerun-sdk's connect_grpc would refuse, at the start of the run, with a traceback
    for address in ("127.0.0.1:9876", "http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:9876/", "rerun+http://:1/proxy"):
        with pytest.raises(ConfigError, match="must be a Rerun gRPC URL such as rerun"):
            RerunConfig(mode="connect", address=address)
    RerunConfig(mode="connect", address="rerun://viewer.example:443/proxy")
    assert main(tiny_args(tiny_base_dir, tmp_path / "c") + ["--rerun.mode=connect", "--rerun.address=localhost:9876"]) == 2
    assert ("--rerun.address='localhost:9876': must be a Rerun gRPC URL such as rerun+http://127.0.0.1:9876/proxy"
            in capsys.readouterr().err)
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()


def test_eval_saves_executed_chunks_and_episode_results(tiny_base_dir, tmp_path):
    rrd = tmp_path / "eval.rrd"
    assert main(["eval", f"--policy.path={tiny_base_dir}", "--episodes=2", "--n_envs=2",
                 f"--output={tmp_path / 'e.json'}", "--rerun.mode=save", f"--rerun.path={rrd}",
                 "--rerun.every=1", '--env_kwargs={"max_episode_steps": 8}']) == 0
    rows = defaultdict(int)
    for chunk in rrd_reader(rrd).stream():
        rows[chunk.entity_path.lstrip("/")] += chunk.num_rows
    assert rows["eval/episodes/success"] == 2 and rows["eval/episodes/log"] == 2
    assert rows["eval/agent_0/paths"] >= 2 and rows["eval/agent_1/chunk_action"] >= 2


def test_candidate_paths_follow_each_tasks_controller(tmp_path):
    osc = RerunStream(RerunConfig(mode="save", path=str(tmp_path / "a.rrd")), task="robomimic_lift")
    state = np.array([0.1, -0.2, 0.9, 0, 0, 0, 1, 0.02, 0.02])  # robot0_eef_pos, quat, gripper
    paths = osc.candidate_paths(np.ones((2, 3, 7)), state)  # [M, T+1, 3]: OSC deltas of 0.05 m per unit action
    assert paths.shape == (2, 4, 3)
    np.testing.assert_allclose(paths[:, 0], [state[:3]] * 2)
    np.testing.assert_allclose(paths[0, -1], state[:3] + 3 * 0.05)
    planar = RerunStream(RerunConfig(mode="save", path=str(tmp_path / "b.rrd")), task="two_route")
    paths = planar.candidate_paths(np.full((1, 4, 2), 0.5), np.array([0.0, -0.7, 0.0, 0.0]))
    np.testing.assert_allclose(paths[0, -1], [4 * 0.5 * 0.8 * 0.05, -0.7 + 4 * 0.5 * 0.8 * 0.05, 0.0])
    series = RerunStream(RerunConfig(mode="save", path=str(tmp_path / "c.rrd")), task="hopper")
    assert series.kind == "series" and series.candidate_paths(np.ones((1, 4, 3)), np.zeros(11)) is None
    for s in (osc, planar, series):
        s.close()
