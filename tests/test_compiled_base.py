"""The frozen base through torch.compile (--compile_base, lerobot_dfx/policies/compiled_base.py): padded batches,
the eager U-Net's outputs within 1e-5, and the eager U-Net after a failure. CUDA graphs need a GPU
(scripts/gpu_check.sh); here TorchDynamo's capture runs with the eager backend, and inductor on the CPU (slow)."""

from __future__ import annotations

import logging

import pytest
import torch
from conftest import random_history, tiny_args

from lerobot_dfx.cli import main
from lerobot_dfx.policies.compiled_base import CompiledUNet, bucket, pad_rows
from lerobot_dfx.policies.frozen_base import FrozenBase


def test_batches_pad_to_a_few_sizes():
    assert [bucket(n) for n in (1, 12, 16, 17, 100, 128, 129, 512, 513, 1025)] == \
        [16, 16, 16, 32, 128, 128, 256, 512, 1024, 1536]
    x = torch.ones(3, 2, 4)
    padded = pad_rows(x, 16)
    assert padded.shape == (16, 2, 4) and torch.equal(padded[:3], x) and not padded[3:].any()
    assert pad_rows(x, 3) is x


def unet_inputs(base, rows: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    cond = base.condition(random_history(base, rows, seed))
    return torch.randn((rows, *base.noise_shape), generator=g), torch.full((rows,), 7), cond


@pytest.mark.parametrize("backend", ["eager", pytest.param("inductor", marks=pytest.mark.slow)])
def test_the_compiled_unet_gives_the_eager_unets_outputs_at_every_batch_size(tiny_base_dir, backend):
    base = FrozenBase.from_pretrained(tiny_base_dir, fast_sampling=False)
    compiled = CompiledUNet(base.model.unet, backend)
    for rows in (3, 16, 20):  # padded to 16, none, 32
        x, t, cond = unet_inputs(base, rows, seed=rows)
        with torch.no_grad():
            torch.testing.assert_close(compiled(x, t, cond), base.model.unet(x, t, global_cond=cond), rtol=0, atol=1e-5)
    assert not compiled.failed


def test_a_compiled_base_samples_the_chunks_of_the_eager_one(tiny_base_dir):
    eager = FrozenBase.from_pretrained(tiny_base_dir, fast_sampling=False)
    compiled = FrozenBase.from_pretrained(tiny_base_dir, compile_backend="eager")
    assert isinstance(compiled._unet, CompiledUNet)
    hist = random_history(eager, 5, seed=1)
    noise = torch.randn((5, *eager.noise_shape), generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(compiled.sample(hist, noise), eager.sample(hist, noise), rtol=0, atol=1e-5)


def test_a_unet_that_cannot_be_compiled_runs_eagerly_with_a_warning(tiny_base_dir, caplog):
    base = FrozenBase.from_pretrained(tiny_base_dir, fast_sampling=False)
    compiled = CompiledUNet(base.model.unet, backend="no_such_backend")
    x, t, cond = unet_inputs(base, 4)
    with caplog.at_level(logging.WARNING), torch.no_grad():
        out = compiled(x, t, cond)
        again = compiled(x, t, cond)
    assert compiled.failed and "could not be compiled" in caplog.text
    expected = base.model.unet(x, t, global_cond=cond)
    assert torch.equal(out, expected) and torch.equal(again, expected)


def test_a_compiled_base_is_not_overlapped(tiny_base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(tiny_args(tiny_base_dir, out) + ["--compile_base=true", "--overlap_learning=true"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overlap_learning" in err[0] and "compile_base" in err[0] and not out.exists()
