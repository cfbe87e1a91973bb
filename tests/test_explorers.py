"""The E3B and Plan2Explore baselines: their scoring math on small inputs, their models' training, the pluggable
frozen encoder, and short finetune runs through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import SHORT_EPISODES, tiny_args
from torch import nn

from lerobot_dfx.cli import main
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.exploration.e3b import E3BExplorer
from lerobot_dfx.exploration.encoders import FrozenImageEncoder, load_module, make_encoder
from lerobot_dfx.exploration.explorers import ExplorerConfig, TransitionMemory
from lerobot_dfx.exploration.plan2explore import Plan2ExploreExplorer
from lerobot_dfx.exploration.scoring import exploration_terms, interest_terms


class IdentityEncoder:
    """A 'frozen encoder' whose features are a raw observation key: lets tests write the embedding directly."""

    dim = 3

    def __call__(self, raw_obs):
        return torch.as_tensor(raw_obs["z"], dtype=torch.float32)


def frozen_e3b(n_agents=2, ridge=0.1, chunk_dim=4):
    e3b = E3BExplorer(ExplorerConfig(ridge=ridge, hidden=8, layers=1), obs_dim=5, chunk_dim=chunk_dim,
                      n_agents=n_agents, encoder=IdentityEncoder())
    for p in e3b.dynamics.parameters():  # g = 0: each candidate is predicted to stay at z (+ the test's offsets)
        nn.init.zeros_(p)
    return e3b


def test_interest_terms_reduces_to_dfexpense_and_plan2explore_ignores_value():
    q = torch.randn(3, 4, 5, generator=torch.Generator().manual_seed(0))
    ref = exploration_terms(q, 0.5, "min", "fleet")
    same = interest_terms(q.amin(-1), q.std(-1), 0.5, "fleet")
    assert torch.equal(ref.e, same.e)
    d = torch.rand(3, 4)
    p2e = interest_terms(q.amin(-1), d, 1.0, "fleet", value_weight=0.0)
    assert torch.equal(p2e.e.argmax(-1), d.argmax(-1))  # standardizing over the fleet keeps each agent's order


def test_e3b_covariance_is_the_episode_sum_and_resets():
    e3b = frozen_e3b(n_agents=2, ridge=0.5)
    visits = torch.randn(4, 3, generator=torch.Generator().manual_seed(1))
    for z in visits:
        e3b._visit(np.array([0]), z[None])
    c = 0.5 * torch.eye(3) + visits.T @ visits
    torch.testing.assert_close(e3b.c_inv[0], torch.linalg.inv(c), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(e3b.c_inv[1], torch.eye(3) / 0.5)  # agent 1 untouched
    e3b.end_episodes(np.array([0]))
    torch.testing.assert_close(e3b.c_inv[0], torch.eye(3) / 0.5)


def test_e3b_bonus_is_elliptical_and_prefers_unvisited_directions():
    e3b = frozen_e3b(n_agents=1, ridge=0.1, chunk_dim=3)
    # Dynamics z' = z + a (g fixed to the identity on the chunk part): candidates move along e0 or e1.
    lin = e3b.dynamics[-1]
    with torch.no_grad():
        lin.weight.zero_()
        e3b.dynamics = nn.Sequential(_TakeChunk(3))
    home = np.array([0])
    for _ in range(5):  # the episode so far stayed at z = e0
        e3b._visit(home, torch.tensor([[1.0, 0.0, 0.0]]))
    raw = {"z": np.array([[1.0, 0.0, 0.0]], dtype=np.float32)}
    chunks = torch.tensor([[[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0]]])  # stay at e0 / go to e1
    q = torch.zeros(1, 2, 2)
    terms = e3b.terms(home, torch.zeros(1, 5), raw, chunks, q, "min", 1.0, "none")
    c_inv = e3b.c_inv[0]
    targets = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    expected = torch.einsum("md,de,me->m", targets, c_inv, targets)
    torch.testing.assert_close(terms.d[0], expected)
    assert terms.d[0, 1] > 10 * terms.d[0, 0]  # the unvisited direction has the larger bonus
    assert terms.e[0].argmax() == 1


class _TakeChunk(nn.Module):
    """g(z, a) = a: the predicted change is the chunk itself (for a hand-made dynamics model)."""

    def __init__(self, z_dim):
        super().__init__()
        self.z_dim = z_dim

    def forward(self, za):
        return za[..., self.z_dim:]


def test_e3b_state_learns_its_models_and_keeps_its_memory():
    torch.manual_seed(0)
    cfg = ExplorerConfig(embed_dim=4, hidden=32, layers=2, batch_size=64, lr=3e-3)
    e3b = E3BExplorer(cfg, obs_dim=5, chunk_dim=2, n_agents=4)
    g = torch.Generator().manual_seed(0)
    w = torch.randn(2, 5, generator=g)
    agents = np.arange(4)
    for _ in range(40):  # s' = s + a W: a deterministic world
        s, a = torch.randn(4, 5, generator=g), torch.randn(4, 2, generator=g)
        e3b.terms(agents, s, {}, a.view(4, 1, 2), torch.zeros(4, 1, 2), "min", 0.5, "fleet")
        e3b.observe(agents, {"obs": s, "chunk": a, "next_obs": s + a @ w}, {})
    assert len(e3b.memory) == 160
    first = e3b.update(g)
    for _ in range(150):
        last = e3b.update(g)
    assert set(first) == {"e3b_dynamics_loss", "e3b_inverse_loss"}
    assert last["e3b_inverse_loss"] < 0.5 * first["e3b_inverse_loss"]


def test_plan2explore_disagreement_is_the_ensemble_variance_and_training_reduces_it():
    torch.manual_seed(0)
    cfg = ExplorerConfig(hidden=32, layers=2, ensemble_size=4, batch_size=64, lr=3e-3)
    p2e = Plan2ExploreExplorer(cfg, obs_dim=3, chunk_dim=2)
    s, chunks = torch.randn(2, 3), torch.randn(2, 5, 2)
    d = p2e.disagreement(s, chunks)
    inputs = torch.cat([s.unsqueeze(1).expand(-1, 5, -1), chunks], -1)
    per_head = torch.stack([p2e.models.head(j)(inputs) for j in range(4)])  # [J, n, M, 3], one head at a time
    torch.testing.assert_close(d, per_head.var(0, correction=0).mean(-1), rtol=1e-4, atol=1e-6)
    terms = p2e.terms(np.arange(2), s, {}, chunks.unsqueeze(2), torch.randn(2, 5, 3), "min", 0.5, "fleet")
    assert torch.equal(terms.e.argmax(-1), d.argmax(-1))

    g = torch.Generator().manual_seed(1)
    w = torch.randn(2, 3, generator=g)
    for _ in range(50):
        s, a = torch.randn(8, 3, generator=g), torch.randn(8, 2, generator=g)
        p2e.observe(np.arange(8), {"obs": s, "chunk": a, "next_obs": s + a @ w}, {})
    probe_s, probe_a = torch.randn(16, 3, generator=g), torch.randn(16, 1, 2, generator=g)
    before = p2e.disagreement(probe_s, probe_a).mean()
    losses = [p2e.update(g)["p2e_dynamics_loss"] for _ in range(200)]
    assert losses[-1] < 0.2 * losses[0]
    assert p2e.disagreement(probe_s, probe_a).mean() < before  # trained models agree where data was seen


def test_transition_memory_wraps_and_round_trips():
    mem = TransitionMemory(5)
    for i in range(3):
        mem.add(torch.full((2, 1), float(i)), torch.zeros(2, 1), torch.zeros(2, 1))
    assert len(mem) == 5 and mem.ptr == 1 and mem.data["x"][0].item() == 2.0
    copy = TransitionMemory(5)
    copy.load_state_dict(mem.state_dict())
    assert torch.equal(copy.data["x"], mem.data["x"]) and copy.ptr == 1
    assert mem.sample(7, torch.Generator().manual_seed(0), heads=3)["x"].shape == (3, 7, 1)


def tiny_conv_encoder():
    """A local frozen image encoder through the 'package.module:factory' plug-in."""
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 4, 3, stride=2), nn.ReLU(), nn.AdaptiveAvgPool2d(2), nn.Flatten())


def test_frozen_encoders_load_from_local_files(tmp_path):
    import torchvision
    from gymnasium import spaces
    from safetensors.torch import save_file

    weights = tmp_path / "resnet18.safetensors"
    save_file(torchvision.models.resnet18(weights=None).state_dict(), str(weights))
    space = spaces.Dict({"observation.images.top": spaces.Box(0, 1, (3, 32, 32), np.float32)})
    cfg = ExplorerConfig(encoder="torchvision:resnet18", encoder_weights=str(weights), image_size=32)
    encoder = make_encoder(cfg, space)
    assert encoder.dim == 512  # the classification head is stripped
    images = np.random.default_rng(0).random((2, 3, 32, 32), dtype=np.float32)
    assert encoder({"observation.images.top": images}).shape == (2, 512)
    plug = make_encoder(ExplorerConfig(encoder="test_explorers:tiny_conv_encoder", image_size=16), space)
    assert plug.dim == 16 and not any(p.requires_grad for p in plug.module.parameters())

    with pytest.raises(ConfigError, match="encoder_weights"):
        load_module("torchvision:resnet18")
    with pytest.raises(ConfigError, match="cannot import"):
        load_module("test_explorers:no_such_factory")
    with pytest.raises(ConfigError, match="needs the image observation"):
        make_encoder(cfg, spaces.Dict({"observation.state": spaces.Box(0, 1, (4,), np.float32)}))
    with pytest.raises(ValueError, match=r"\[B, 3, H, W\]"):
        FrozenImageEncoder(tiny_conv_encoder(), "x", 16)({"x": np.zeros((2, 16, 16), np.float32)})


@pytest.mark.parametrize("preset", ["e3b_state", "plan2explore"])
def test_finetune_with_a_baseline_runs_and_logs_its_model_losses(tiny_base_dir, tmp_path, preset):
    out = tmp_path / preset
    args = tiny_args(tiny_base_dir, out, preset=preset, steps=64) + [
        "--eval_every=64", SHORT_EPISODES, "--explorer.hidden=16", "--explorer.batch_size=8"]
    assert main(args) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    key = "e3b_dynamics_loss" if preset == "e3b_state" else "p2e_dynamics_loss"
    assert np.isfinite(rows[-1][key]) and rows[-1]["updates"] > 0
    assert json.loads((out / "run_config.json").read_text())["exploration_resolved"]["interest"] in preset


def test_finetune_e3b_image_with_a_local_encoder_on_camera_frames(tiny_base_dir, tmp_path):
    out = tmp_path / "e3b_image"
    args = tiny_args(tiny_base_dir, out, preset="e3b_image", steps=48) + [
        "--explorer.encoder=test_explorers:tiny_conv_encoder", "--explorer.image_size=16", "--explorer.batch_size=8",
        '--env_kwargs={"cameras": ["top"], "camera_size": 32, "max_episode_steps": 10}', "--eval_every=48"]
    assert main(args) == 0
    assert np.isfinite(json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])["e3b_dynamics_loss"])


def test_baseline_presets_reject_the_wrong_encoder(tiny_base_dir, tmp_path, capsys):
    assert main(tiny_args(tiny_base_dir, tmp_path / "a", preset="e3b_image")) == 2
    assert "frozen image encoder" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "b", preset="e3b_state") + ["--explorer.encoder=x:y"]) == 2
    assert "use --exploration.type=e3b_image" in capsys.readouterr().err
    assert main(tiny_args(tiny_base_dir, tmp_path / "c", preset="plan2explore") + ["--explorer.ensemble_size=1"]) == 2
    assert "explorer.ensemble_size must be >= 2" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
