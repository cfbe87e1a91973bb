"""The frozen base: deterministic noise-controlled sampling, batching, DDPM->DDIM, flow, history."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import random_history

from lerobot_dfx.policies.frozen_base import FrozenBase, ObservationHistory


def test_same_noise_gives_bitwise_identical_chunk(tiny_base):
    obs = random_history(tiny_base, 5)
    noise = torch.randn(5, *tiny_base.noise_shape, generator=torch.Generator().manual_seed(1))
    a, b = tiny_base.sample(obs, noise), tiny_base.sample(obs, noise.clone())
    assert a.shape == (5, tiny_base.n_action_steps, tiny_base.action_dim)
    assert torch.equal(a, b)


def test_different_noise_gives_different_chunk(tiny_base):
    obs = random_history(tiny_base, 4)
    g = torch.Generator().manual_seed(2)
    a = tiny_base.sample(obs, torch.randn(4, *tiny_base.noise_shape, generator=g))
    b = tiny_base.sample(obs, torch.randn(4, *tiny_base.noise_shape, generator=g))
    assert (a - b).abs().amax(dim=(1, 2)).min() > 1e-4


def test_one_batched_call_over_b_by_m_noises_equals_per_sample_calls(tiny_base):
    B, M = 3, 4
    obs = random_history(tiny_base, B, seed=5)
    noise = torch.randn(B, M, *tiny_base.noise_shape, generator=torch.Generator().manual_seed(7))
    batched = tiny_base.sample(obs, noise)
    assert batched.shape == (B, M, tiny_base.n_action_steps, tiny_base.action_dim)
    for b in range(B):
        for m in range(M):
            single = tiny_base.sample({k: v[b : b + 1] for k, v in obs.items()}, noise[b, m : m + 1])
            torch.testing.assert_close(batched[b, m], single[0], rtol=1e-5, atol=1e-5)


def test_checkpoint_saved_with_ddpm_loads_and_samples_with_ddim(tmp_path, demo_dataset):
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.processor import make_default_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    ds = load_dataset("local/test", str(demo_dataset))
    feats = dataset_to_policy_features(ds.meta.features)
    cfg = DiffusionConfig(
        input_features={k: feats[k] for k in ("observation.state", "observation.environment_state")},
        output_features={"action": feats["action"]}, horizon=8, n_action_steps=4, down_dims=(16, 32),
        diffusion_step_embed_dim=16, noise_scheduler_type="DDPM", num_train_timesteps=50, device="cpu",
        push_to_hub=False,
    )
    policy = DiffusionPolicy(cfg)
    pre, post = make_default_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    assert '"DDPM"' in (tmp_path / "config.json").read_text()

    base = FrozenBase.from_pretrained(tmp_path, num_inference_steps=5)
    assert isinstance(base.model.noise_scheduler, DDIMScheduler)
    assert base.num_inference_steps == 5
    obs = random_history(base, 2)
    noise = torch.randn(2, *base.noise_shape)
    a = base.sample(obs, noise)
    base.model.noise_scheduler.set_timesteps(5)
    assert len(base.model.noise_scheduler.timesteps) == 5
    assert torch.equal(a, base.sample(obs, noise))
    # The stored policy as LeRobot loads it (DDPM) is stochastic for the same noise: the switch matters.
    ddpm = DiffusionPolicy.from_pretrained(tmp_path)
    batch = base.normalize_observation(obs)
    torch.manual_seed(0)
    x = ddpm.diffusion.generate_actions(batch, noise=noise)
    torch.manual_seed(1)
    y = ddpm.diffusion.generate_actions(batch, noise=noise)
    assert not torch.equal(x, y)


def test_flow_base_has_the_same_interface_and_integrates_with_euler(tiny_flow_dir):
    base = FrozenBase.from_pretrained(tiny_flow_dir, num_inference_steps=4)
    assert base.config.type == "dfx_flow"
    obs = random_history(base, 3)
    noise = torch.randn(3, *base.noise_shape)
    chunk = base.sample(obs, noise)
    assert torch.equal(chunk, base.sample(obs, noise))
    cond = base.condition(obs)
    x = noise.clone()
    for i in range(4):
        x = x + 0.25 * base.model.velocity(x, torch.full((3,), i * 0.25), cond)
    torch.testing.assert_close(chunk, x[:, base.n_obs_steps - 1 : base.n_obs_steps - 1 + base.n_action_steps])


def test_env_action_conversion_round_trips(tiny_base):
    chunk = torch.rand(6, tiny_base.n_action_steps, tiny_base.action_dim) * 2 - 1
    env = tiny_base.to_env_action(chunk)
    torch.testing.assert_close(tiny_base.from_env_action(env), chunk, rtol=1e-5, atol=1e-5)


def test_base_weights_are_frozen(tiny_base):
    assert all(not p.requires_grad for p in tiny_base.policy.parameters())


def test_saved_base_loads_with_lerobot_itself(tiny_base_dir):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    policy = DiffusionPolicy.from_pretrained(tiny_base_dir)
    cfg = PreTrainedConfig.from_pretrained(tiny_base_dir)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(tiny_base_dir))
    obs = {"observation.state": torch.zeros(4), "observation.environment_state": torch.zeros(4)}
    policy.reset()
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 2)


def test_observation_history_across_episode_resets_in_a_vector_env():
    import gymnasium as gym

    from lerobot_dfx.envs import make_env

    # Three agents whose episodes end at different steps (time limits 3, 5 and 4).
    venv = gym.vector.SyncVectorEnv(
        [lambda m=m: make_env("two_route", max_episode_steps=m) for m in (3, 5, 4)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    hist = ObservationHistory(n_obs_steps=3)
    obs, _ = venv.reset(seed=0)
    hist.reset(obs)
    seen = [[obs["observation.state"][i].copy()] for i in range(3)]  # per agent, since its episode start
    rng = np.random.default_rng(0)
    for _ in range(12):
        obs, _, term, trunc, _ = venv.step(rng.uniform(-1, 1, (3, 2)).astype(np.float32))
        ended = term | trunc
        hist.push(obs, episode_start=ended)
        h = hist.get()["observation.state"].numpy()
        for i in range(3):
            seen[i] = [obs["observation.state"][i].copy()] if ended[i] else seen[i] + [obs["observation.state"][i].copy()]
            expected = ([seen[i][0]] * 3 + seen[i])[-3:]  # padded with the episode's first observation
            np.testing.assert_array_equal(h[i], np.stack(expected))
    venv.close()


def test_history_requires_reset_first():
    with pytest.raises(RuntimeError):
        ObservationHistory(2).push({"observation.state": np.zeros((1, 4)), "observation.environment_state": np.zeros((1, 4))})
