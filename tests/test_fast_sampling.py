"""Fast sampling of the frozen base: the vectorized Mish and the traced U-Net equal LeRobot's modules."""

from __future__ import annotations

import logging

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from conftest import random_history
from torch import nn

from lerobot_dfx.policies.fast_sampling import (
    FastMish,
    MatmulConv1d,
    TracedUNet,
    conv1d_as_matmul,
    fast_ddim_scheduler_class,
    mish,
    use_fast_mish,
    with_matmul_convs,
)
from lerobot_dfx.policies.frozen_base import FrozenBase


def test_mish_equals_torch_mish_over_the_whole_range():
    x = torch.cat([torch.linspace(-100, 100, 20001), torch.tensor([-1e4, -88.0, 19.99, 20.0, 20.01, 1e4])])
    torch.testing.assert_close(mish(x), F.mish(x), rtol=1e-6, atol=1e-12)
    assert mish(torch.tensor(float("inf"))).item() == float("inf")
    x = torch.randn(64, requires_grad=True)
    (grad,) = torch.autograd.grad(mish(x).sum(), x)
    (reference,) = torch.autograd.grad(F.mish(x).sum(), x)
    torch.testing.assert_close(grad, reference, rtol=1e-5, atol=1e-6)


def test_use_fast_mish_replaces_every_mish_and_keeps_the_state_dict():
    net = nn.Sequential(nn.Linear(3, 4), nn.Mish(), nn.Sequential(nn.Linear(4, 4), nn.Mish()), nn.Tanh())
    keys = list(net.state_dict())
    assert use_fast_mish(net) == 2
    assert sum(type(m) is FastMish for m in net.modules()) == 2 and not any(type(m) is nn.Mish for m in net.modules())
    assert list(net.state_dict()) == keys


@pytest.mark.parametrize(("cin", "cout", "k", "stride", "pad", "bias"),
                         [(2, 32, 5, 1, 2, True), (32, 32, 3, 2, 1, True), (32, 2, 1, 1, 0, True), (3, 4, 4, 3, 0, False)])
def test_a_convolution_as_a_matmul_equals_conv1d(cin, cout, k, stride, pad, bias):
    conv = nn.Conv1d(cin, cout, k, stride=stride, padding=pad, bias=bias)
    x = torch.randn(7, cin, 9)
    torch.testing.assert_close(conv1d_as_matmul(conv, x), conv(x), rtol=1e-5, atol=1e-5)


def test_with_matmul_convs_switches_plain_convolutions_of_a_copy():
    net = nn.Sequential(nn.Conv1d(2, 4, 3, padding=1), nn.Conv1d(4, 4, 3, padding=2, dilation=2),
                        nn.Conv1d(4, 4, 3, groups=2), nn.Conv1d(4, 4, 3, padding="same"), nn.ConvTranspose1d(4, 4, 2))
    copy, switched = with_matmul_convs(net)
    assert switched == 1 and type(copy[0]) is MatmulConv1d and [type(m) for m in copy[1:]] == [type(m) for m in net[1:]]
    assert type(net[0]) is nn.Conv1d  # the original is left as it was
    assert list(copy.state_dict()) == list(net.state_dict())
    x = torch.randn(3, 2, 6)
    torch.testing.assert_close(copy(x), net(x), rtol=1e-5, atol=1e-5)


def test_small_and_large_batches_get_their_own_traces_and_lerobots_chunks(tiny_base_dir):
    fast = FrozenBase.from_pretrained(tiny_base_dir, num_inference_steps=4)
    fast._unet.trace_after, fast._unet.matmul_conv_max_batch = 0, 4
    reference = FrozenBase.from_pretrained(tiny_base_dir, num_inference_steps=4, fast_sampling=False)
    for batch in (5, 2):  # over the matmul convolutions' batch limit, then under it
        obs = random_history(fast, batch, seed=batch)
        noise = torch.randn(batch, *fast.noise_shape, generator=torch.Generator().manual_seed(batch))
        torch.testing.assert_close(fast.sample(obs, noise), reference.sample(obs, noise), rtol=1e-5, atol=1e-5)
    assert sorted(key[-1] for key in fast._unet._traces) == [False, True]
    assert all(trace is not None for trace in fast._unet._traces.values())


@pytest.mark.parametrize("clip", [True, False])
def test_the_fast_ddim_step_equals_diffusers_to_the_bit(clip):
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler

    kwargs = dict(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=clip, clip_sample_range=1.0)
    fast, reference = fast_ddim_scheduler_class()(**kwargs), DDIMScheduler(**kwargs)
    for scheduler in (fast, reference):
        scheduler.set_timesteps(4)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, 8, 2, generator=g) * 2
    for t in fast.timesteps:  # the last step's a_prev is final_alpha_cumprod
        eps = torch.randn(6, 8, 2, generator=g)
        got, want = fast.step(eps, t, x), reference.step(eps, t, x)
        assert torch.equal(got.prev_sample, want.prev_sample)
        assert torch.equal(got.pred_original_sample, want.pred_original_sample)
        x = got.prev_sample
    eta = fast.step(eps, fast.timesteps[0], x, eta=0.5, generator=torch.Generator().manual_seed(1)).prev_sample
    torch.testing.assert_close(eta, reference.step(eps, fast.timesteps[0], x, eta=0.5,
                                                   generator=torch.Generator().manual_seed(1)).prev_sample)


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_fast_sampling_gives_lerobots_chunks_at_other_batch_sizes_than_the_trace(kind, request):
    folder = request.getfixturevalue("tiny_base_dir" if kind == "diffusion" else "tiny_flow_dir")
    fast = FrozenBase.from_pretrained(folder, num_inference_steps=4)
    fast._unet.trace_after = 0  # trace on the first call
    reference = FrozenBase.from_pretrained(folder, num_inference_steps=4, fast_sampling=False)
    g = torch.Generator().manual_seed(3)
    for batch in (5, 2, 17):  # the trace is made at the first call's batch size (5)
        obs = random_history(fast, batch, seed=batch)
        noise = torch.randn(batch, *fast.noise_shape, generator=g)
        torch.testing.assert_close(fast.sample(obs, noise), reference.sample(obs, noise), rtol=1e-5, atol=1e-5)
    assert list(fast._unet._traces.values())[0] is not None  # the trace ran, not the eager fallback


def test_the_trace_stands_in_only_during_a_call(tiny_base_dir):
    base = FrozenBase.from_pretrained(tiny_base_dir, num_inference_steps=2)
    base._unet.trace_after = 0
    unet, keys = base.model.unet, list(base.policy.state_dict())
    base.sample(random_history(base, 3), torch.randn(3, *base.noise_shape))
    assert base.model.unet is unet and list(base.policy.state_dict()) == keys


class Untraceable(nn.Module):
    def forward(self, x, timestep, global_cond=None):
        return {"sample": x}, "not a tensor"


def test_a_unet_that_cannot_be_traced_runs_eagerly_with_a_warning(caplog):
    traced = TracedUNet(Untraceable(), trace_after=0)
    x = torch.randn(2, 8, 2)
    with caplog.at_level(logging.WARNING):
        out = traced(x, torch.tensor([3, 3]), torch.randn(2, 4))
    assert out[0]["sample"] is x and "could not be traced" in caplog.text
    assert traced(x, torch.tensor([3, 3]), torch.randn(2, 4))[1] == "not a tensor"  # stays eager, no second try


@pytest.mark.parametrize("timestep", [3, torch.tensor(3)])
def test_a_scalar_timestep_is_broadcast_over_the_batch(timestep):
    class Echo(nn.Module):
        def forward(self, x, t, global_cond=None):
            return x + t.to(x.dtype)[:, None, None]

    out = TracedUNet(Echo(), trace_after=0)(torch.zeros(4, 2, 1), timestep)
    assert torch.equal(out, torch.full((4, 2, 1), 3.0))


def test_the_trace_is_made_after_trace_after_eager_calls():
    class Double(nn.Module):
        def forward(self, x, t, global_cond=None):
            return 2 * x

    unet, x, t = TracedUNet(Double(), trace_after=3), torch.ones(2, 4, 1), torch.tensor([1, 1])
    for _ in range(3):
        assert torch.equal(unet(x, t), 2 * x) and not unet._traces
    assert torch.equal(unet(x, t), 2 * x) and isinstance(next(iter(unet._traces.values())), torch.jit.ScriptModule)


def test_uncounted_calls_neither_count_nor_make_the_trace_but_use_one_made_already():
    class Double(nn.Module):
        def forward(self, x, t, global_cond=None):
            return 2 * x

    unet, x, t = TracedUNet(Double(), trace_after=2), torch.ones(2, 4, 1), torch.tensor([1, 1])
    with unet.uncounted():
        for _ in range(5):  # an evaluation: however many calls, the switch does not move
            assert torch.equal(unet(x, t), 2 * x)
    assert not unet._traces and not unet._eager_calls and unet.counting
    for _ in range(3):  # the counted calls alone decide: eager, eager, then the trace
        unet(x, t)
    assert unet._eager_calls == {next(iter(unet._traces)): 2}
    with unet.uncounted():
        assert torch.equal(unet(x, t), 2 * x)  # the trace made already serves the evaluation too
    assert unet._eager_calls == {next(iter(unet._traces)): 2}
