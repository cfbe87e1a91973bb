"""Device placement of the learner (`--device`): the agent, the replay buffer, the explorers' models and memories and
every tensor the learner makes live on the frozen base's device; every random stream stays a CPU torch.Generator.

**Random draws** (`randn`, `randint`, `randperm`, `multinomial`) are made on the generator's device, the CPU, and
moved to the target device (a CPU generator cannot draw on CUDA: torch.randn(..., generator=cpu_gen,
device="cuda") raises). Why not a generator on the device: a CPU run draws exactly as it always did (the same call;
`.to` onto the same device is a no-op), so the same seed repeats the same curve bit for bit; a CUDA run draws the
very same numbers as a CPU run of that seed (only the float arithmetic differs); and the generators' states stay
CPU byte tensors in the checkpoints. The price on a GPU is one small host-to-device copy per draw (a batch of
noises or indices: kilobytes). Without a generator (None: e.g. under lerobot-eval, which seeds torch's global
RNGs) the draw comes from the target device's own global RNG.

**Saved state** goes to `CPU` (replay rows, explorer memories, checkpoints, the finetuned policy's weights):
safetensors files do not depend on the device a run trained on, and a checkpoint of a GPU run loads on a CPU
machine. `CPU` is the one place the learner names a device; tests/test_devices.py forbids device literals elsewhere
in lerobot_dfx/agents, rl and exploration, and checks at run time that the learner never relies on torch's default
device.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Where saved state and numpy-bound tensors go (see the module docstring).
CPU = torch.device("cpu")


def _source(generator: torch.Generator | None, device: torch.device | str) -> torch.device | str:
    """Where a draw is made: on the generator's device, or on the target device without one."""
    return generator.device if generator is not None else device


def randn(shape, generator: torch.Generator | None, device: torch.device | str,
          dtype: torch.dtype | None = None) -> Tensor:
    """N(0, I) of `shape` on `device`, drawn from `generator` (on its own device, then moved)."""
    return torch.randn(shape, generator=generator, device=_source(generator, device), dtype=dtype).to(device)


def randint(high: int, shape, generator: torch.Generator | None, device: torch.device | str) -> Tensor:
    """Integers uniform in [0, high) of `shape` on `device` (e.g. replay indices)."""
    return torch.randint(high, shape, generator=generator, device=_source(generator, device)).to(device)


def randperm(n: int, generator: torch.Generator | None, device: torch.device | str) -> Tensor:
    """A random permutation of 0..n-1 on `device`."""
    return torch.randperm(n, generator=generator, device=_source(generator, device)).to(device)


def multinomial(probs: Tensor, num_samples: int, generator: torch.Generator | None) -> Tensor:
    """torch.multinomial of probs [N, C] on probs' device, the draw made on the generator's device."""
    source = _source(generator, probs.device)
    return torch.multinomial(probs.to(source), num_samples, generator=generator).to(probs.device)


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of a module's parameters (the agents and explorers keep all of theirs on one device)."""
    return next(module.parameters()).device
