"""Replay buffer of chunk-level transitions, one row per agent decision, in preallocated tensors.

A row holds what DSRL-NA needs for every agent of the fleet: observation features s (the base's normalized
conditioning), the noise w the chunk came from, the executed action chunk a (normalized), the reward summed over
the executed steps, the next observation s', terminal (a real end: no bootstrap) and truncated (a time limit:
bootstrap through it), how many of the chunk's steps ran before the episode ended, and how many decisions the row
spans (1, or up to n for n-step rows; the TD target discounts its bootstrap by gamma^nsteps).

With `distill_pairs=P > 0` a row also holds P DSRL-NA distillation pairs (`distill_noise` w ~ N(0, I) [P, H*A],
`distill_chunk` = pi_dp(s, w) [P, n_act*A]; `lerobot_dfx.agents.distillation`), made once when the row's decision
was taken, so the noise critic's distillation needs no base call. `fields` lists every field of this buffer (FIELDS plus the pairs).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_dfx.devices import CPU, randint

FIELDS = ("obs", "noise", "chunk", "reward", "next_obs", "terminal", "truncated", "executed", "nsteps")
DISTILL_FIELDS = ("distill_noise", "distill_chunk")


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, noise_dim: int, chunk_dim: int, distill_pairs: int = 0,
                 device: torch.device | str = CPU):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        # The rows live on the learner's device (the base's): a sampled batch needs no copy, and the paper-sized
        # 1M-row buffers (a few GB) fit a GPU. state_dict() hands out CPU copies for the checkpoints.
        self.device = device = torch.device(device)
        self.data = {
            "obs": torch.zeros(capacity, obs_dim, device=device),
            "noise": torch.zeros(capacity, noise_dim, device=device),
            "chunk": torch.zeros(capacity, chunk_dim, device=device),
            "reward": torch.zeros(capacity, device=device),
            "next_obs": torch.zeros(capacity, obs_dim, device=device),
            "terminal": torch.zeros(capacity, dtype=torch.bool, device=device),
            "truncated": torch.zeros(capacity, dtype=torch.bool, device=device),
            "executed": torch.zeros(capacity, dtype=torch.long, device=device),
            "nsteps": torch.ones(capacity, dtype=torch.long, device=device),
        }
        if distill_pairs < 0:
            raise ValueError(f"distill_pairs (pairs per row) must be >= 0, got {distill_pairs}")
        if distill_pairs:
            self.data["distill_noise"] = torch.zeros(capacity, distill_pairs, noise_dim, device=device)
            self.data["distill_chunk"] = torch.zeros(capacity, distill_pairs, chunk_dim, device=device)
        self.fields = FIELDS + (DISTILL_FIELDS if distill_pairs else ())
        self.size = 0
        self.ptr = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **rows: Tensor) -> None:
        """Add a batch of transitions: every field of `fields` as a tensor with the same leading size."""
        missing = set(self.fields) - set(rows)
        if missing:
            raise ValueError(f"transition is missing fields {sorted(missing)}")
        n = rows["reward"].shape[0]
        idx = (self.ptr + torch.arange(n, device=self.device)) % self.capacity
        for key in self.fields:
            self.data[key][idx] = rows[key].reshape(n, *self.data[key].shape[1:]).to(self.device, self.data[key].dtype)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.capacity, self.size + n)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        idx = randint(self.size, (batch_size,), generator, self.device)
        return {k: v[idx] for k, v in self.data.items()}

    def state_dict(self) -> dict[str, Tensor]:
        """The first `size` rows of every field and the write pointer, as CPU tensors (for the checkpoints)."""
        return {**{k: v[: self.size].to(CPU, copy=True) for k, v in self.data.items()},
                "ptr": torch.tensor(self.ptr, device=CPU)}
