"""Training checkpoints: exact round trips (agent + optimizers, replay buffer, RNGs), crash safety, pruning,
no pickle."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.errors import DfxError
from lerobot_dfx.rl.buffer import ReplayBuffer
from lerobot_dfx.rl.checkpoint import (
    CheckpointError,
    agent_state,
    flatten_state,
    generator_state,
    load_agent_state,
    load_buffer_state,
    load_latest_checkpoint,
    rng_state,
    save_checkpoint,
    set_generator_state,
    set_rng_state,
    unflatten_state,
)
from lerobot_dfx.utils import seed_everything


def assert_identical(actual, expected, path="state"):
    """Same types (tuples stay tuples, int keys stay ints), same dtypes and shapes, same values bit for bit."""
    assert type(actual) is type(expected), f"{path}: {type(actual).__name__} != {type(expected).__name__}"
    if isinstance(expected, torch.Tensor):
        assert actual.dtype == expected.dtype and actual.shape == expected.shape, path
        assert torch.equal(actual, expected), path
    elif isinstance(expected, np.ndarray):
        assert actual.dtype == expected.dtype and np.array_equal(actual, expected), path
    elif isinstance(expected, dict):
        assert list(actual) == list(expected), f"{path}: keys {list(actual)} != {list(expected)}"
        for k in expected:
            assert_identical(actual[k], expected[k], f"{path}/{k!r}")
    elif isinstance(expected, (list, tuple)):
        assert len(actual) == len(expected), path
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_identical(a, e, f"{path}/{i}")
    elif isinstance(expected, float) and math.isnan(expected):
        assert math.isnan(actual), path
    else:
        assert actual == expected, path


def round_trip(tmp_path, state, step=1):
    save_checkpoint(tmp_path, step, state)
    loaded_step, loaded = load_latest_checkpoint(tmp_path)
    assert loaded_step == step
    return loaded


def test_flatten_round_trip_keeps_types_keys_and_values(tmp_path):
    matrix = torch.arange(12.0).reshape(3, 4)
    param = torch.nn.Parameter(torch.ones(2))
    optimizer = torch.optim.Adam([param], betas=(0.8, 0.9))
    param.sum().backward()
    optimizer.step()
    state = {
        "int_keys": {0: "zero", 7: [1, 2]}, "odd_keys": {"$tag_like": 1, None: 2, 2.5: 3},
        "tuple": (3, (1, 2), None), "floats": [1.5, math.inf, -math.inf, 1e-310, math.nan],
        "huge_int": 2**127 + 3, "flag": True, "text": "héllo", "empty": [{}, [], ()],
        # shared storage (a tensor, its transpose, one of its rows), a 0-dim, an empty and a bool tensor
        "tensors": [matrix, matrix.t(), matrix[1], torch.tensor(2), torch.zeros(0, 3), torch.ones(2, dtype=torch.bool)],
        "numpy": {"u32": np.arange(4, dtype=np.uint32), "f64": np.linspace(0.0, 1.0, 3), "scalar": np.array(3)},
        "optimizer": optimizer.state_dict(),
        "python_rng": random.getstate(), "numpy_rng": np.random.default_rng(0).bit_generator.state,
        "generator": torch.Generator().manual_seed(3).get_state(),
    }
    tensors, meta = flatten_state(state)
    text = json.dumps(meta, allow_nan=False)  # strict JSON: nan and inf are tagged
    save_file(tensors, str(tmp_path / "t.safetensors"))  # safetensors accepts them: nothing shared or strided
    assert_identical(unflatten_state(load_file(str(tmp_path / "t.safetensors")), json.loads(text)), state)
    random.setstate(unflatten_state(tensors, meta)["python_rng"])  # setstate needs the tuple back
    with pytest.raises(TypeError, match="bad/0"):
        flatten_state({"bad": [{1, 2}]})


def tiny_agent(seed: int) -> DSRLNAAgent:
    torch.manual_seed(seed)
    return DSRLNAAgent(obs_dim=5, noise_shape=(4, 2), chunk_dim=8, cfg=DSRLConfig(hidden=16, layers=2, ensemble_size=2))


class FixedBase:
    """Stands in for the frozen base: a fixed map (s [B, 5], w [B, 4, 2]) -> chunk [B, 4, 2]."""

    def sample_conditioned(self, s, w):
        return torch.tanh(w + s[:, :1, None])


def random_batch(n: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, 5, generator=g), "chunk": torch.randn(n, 8, generator=g).tanh(),
            "reward": torch.rand(n, generator=g), "next_obs": torch.randn(n, 5, generator=g),
            "terminal": torch.rand(n, generator=g) < 0.3}


def test_dsrl_agent_and_optimizers_round_trip_so_training_continues_bitwise(tmp_path):
    base, batch = FixedBase(), random_batch()
    agent, generator = tiny_agent(0), torch.Generator().manual_seed(1)
    for _ in range(2):
        agent.update(batch, base, generator)
    state = round_trip(tmp_path, {"agent": agent_state(agent), "generator": generator_state(generator)})

    resumed, resumed_generator = tiny_agent(123), torch.Generator()
    load_agent_state(resumed, state["agent"])
    set_generator_state(resumed_generator, state["generator"])
    assert_identical(agent_state(resumed), agent_state(agent))  # actor, critics, target, log_alpha, 4 Adams
    assert resumed.update(batch, base, resumed_generator) == agent.update(batch, base, generator)
    assert_identical(agent_state(resumed), agent_state(agent))


def replay_rows(n: int, start: int) -> dict:
    """n distinguishable rows: every field holds the row's number (bool fields its parity)."""
    k = torch.arange(start, start + n)
    return {"obs": k[:, None].float().expand(n, 3), "noise": -k[:, None].float().expand(n, 2),
            "chunk": k[:, None].float().expand(n, 4), "reward": k.float(),
            "next_obs": k[:, None].float().expand(n, 3) + 1,
            "terminal": k % 2 == 0, "truncated": k % 2 == 1, "executed": k, "nsteps": k % 3 + 1}


@pytest.mark.parametrize("added", [3, 7])  # partly filled, and wrapped around (ptr 2 of capacity 5)
def test_replay_buffer_round_trip_keeps_rows_size_and_write_pointer(tmp_path, added):
    buffer = ReplayBuffer(capacity=5, obs_dim=3, noise_dim=2, chunk_dim=4)
    buffer.add(**replay_rows(2, 0))
    buffer.add(**replay_rows(added - 2, 2))
    resumed = ReplayBuffer(capacity=5, obs_dim=3, noise_dim=2, chunk_dim=4)
    load_buffer_state(resumed, round_trip(tmp_path, {"buffer": buffer.state_dict()})["buffer"])
    assert (resumed.size, resumed.ptr) == (buffer.size, buffer.ptr) == (min(added, 5), added % 5)
    for b in (buffer, resumed):  # the next row lands in the same slot, and sampling draws the same rows
        b.add(**replay_rows(1, 100))
    assert_identical(resumed.data, buffer.data)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    assert_identical(resumed.sample(6, g2), buffer.sample(6, g1))
    with pytest.raises(CheckpointError, match="obs"):
        load_buffer_state(ReplayBuffer(capacity=5, obs_dim=4, noise_dim=2, chunk_dim=4), buffer.state_dict())


def draws(generator: torch.Generator) -> list:
    return [torch.rand(3).tolist(), np.random.standard_normal(3).tolist(), random.random(),
            torch.rand(2, generator=generator).tolist()]


def test_rng_round_trip_reproduces_the_same_draws(tmp_path):
    seed_everything(0)
    np.random.standard_normal()  # numpy's legacy RNG now caches a gaussian: that must come back too
    generator = torch.Generator().manual_seed(5)
    saved = {"rng": rng_state(), "generator": generator_state(generator)}
    assert saved["rng"]["numpy"]["has_gauss"] == 1
    state = round_trip(tmp_path, saved)
    expected = draws(generator)
    seed_everything(99)
    other = torch.Generator()
    set_rng_state(state["rng"])
    set_generator_state(other, state["generator"])
    assert draws(other) == expected


def test_a_crash_mid_save_leaves_the_previous_checkpoint_loadable(tmp_path):
    save_checkpoint(tmp_path, 1, {"x": torch.tensor([1.0])})
    save_checkpoint(tmp_path, 2, {"x": torch.tensor([2.0])})
    root = tmp_path / "checkpoints"
    partial = root / "step_000000003.tmp-4242"  # killed while writing step 3 ...
    partial.mkdir()
    (partial / "state.safetensors").write_bytes(b"\0" * 10)
    latest = root / "latest.json"
    latest.write_text(latest.read_text()[:9])  # ... and while replacing latest.json (not atomic on some filesystems)
    step, state = load_latest_checkpoint(tmp_path)
    assert step == 2 and torch.equal(state["x"], torch.tensor([2.0]))
    assert not partial.exists()  # leftovers are cleaned up
    latest.unlink()
    assert load_latest_checkpoint(tmp_path)[0] == 2
    assert load_latest_checkpoint(tmp_path / "never_saved") is None


def test_resuming_from_an_older_checkpoint_replaces_and_drops_the_abandoned_newer_ones(tmp_path):
    for step in (1, 2, 3):
        save_checkpoint(tmp_path, step, {"x": step}, keep=3)
    latest = tmp_path / "checkpoints" / "latest.json"
    # as if the saves of 2 and 3 crashed before publishing them
    latest.write_text(json.dumps({**json.loads(latest.read_text()), "path": "step_000000001"}))
    assert load_latest_checkpoint(tmp_path) == (1, {"x": 1})
    save_checkpoint(tmp_path, 2, {"x": 20}, keep=3)  # the resumed run re-saves step 2; step 3 is from the old timeline
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("step_*")) == ["step_000000001", "step_000000002"]
    assert load_latest_checkpoint(tmp_path) == (2, {"x": 20})


def test_keep_prunes_old_checkpoints_and_only_safetensors_and_json_are_written(tmp_path):
    state = {"agent": agent_state(tiny_agent(0)), "numpy": np.zeros(3), "counters": {"updates": 4}}
    for step in (10, 20, 30, 40):
        save_checkpoint(tmp_path, step, state, keep=2)
    root = tmp_path / "checkpoints"
    assert sorted(p.name for p in root.iterdir()) == ["last", "latest.json", "step_000000030", "step_000000040"]
    assert (root / "last").is_symlink() and (root / "last").resolve() == (root / "step_000000040").resolve()
    files = [p for p in root.rglob("*") if p.is_file()]
    assert {p.suffix for p in files} == {".safetensors", ".json"}  # no pickle anywhere
    assert sorted(p.name for p in (root / "step_000000040").iterdir()) == ["state.json", "state.safetensors"]
    assert load_latest_checkpoint(tmp_path)[0] == 40


@pytest.mark.parametrize("broken", ["state.safetensors", "state.json"])
def test_an_unreadable_checkpoint_raises_a_clear_error_naming_the_file(tmp_path, broken):
    folder = save_checkpoint(tmp_path, 1, {"x": torch.ones(2)})
    (folder / broken).write_bytes(b"not what was written")
    with pytest.raises(CheckpointError, match=broken) as info:
        load_latest_checkpoint(tmp_path)
    assert isinstance(info.value, DfxError) and "expected" in str(info.value)
