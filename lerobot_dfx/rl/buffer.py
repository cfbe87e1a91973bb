"""Replay buffer of chunk-level transitions, one row per agent decision, in preallocated tensors.

A row holds what DSRL-NA needs for every agent of the fleet: observation features s (the base's normalized
conditioning), the noise w the chunk came from, the executed action chunk a (normalized), the reward summed over
the executed steps, the next observation s', terminal (a real end: no bootstrap) and truncated (a time limit:
bootstrap through it), how many of the chunk's steps ran before the episode ended, and how many decisions the row
spans (1, or up to n for n-step rows; the TD target discounts its bootstrap by gamma^nsteps).

With `distill_pairs=P > 0` a row also holds P DSRL-NA distillation pairs (`distill_noise` w ~ N(0, I) [P, H*A],
`distill_chunk` = pi_dp(s, w) [P, n_act*A]; `lerobot_dfx.agents.distillation`), made once when the row's decision
was taken, so the noise critic's distillation needs no base call. `fields` lists every field of this buffer (FIELDS plus the pairs).

With `next_chunks=True` a row also keeps a TD bootstrap chunk a' = pi_dp(s', w') (`next_chunk`, DSRL-NA's
td_bootstrap='refreshed', `lerobot_dfx.agents.bootstrap`) and when it was made (`next_chunk_made`: a refresh
counter; MISSING until made, NOT_NEEDED for terminal rows, which never bootstrap). `add` does not take them: a new
row has none, and `sample` draws only rows whose a' exists (a new row waits for the next collection's base call).
With `next_chunk_updates=True` (DSRL-NA's refresh_max_age > 0) a row also keeps the learner's update count when its
a' was made (`next_chunk_updates`), from which the learner reads how far the a' lags the actor.
`stored_fields` is what a checkpoint holds (`fields` plus these).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_dfx.devices import CPU, randint

FIELDS = ("obs", "noise", "chunk", "reward", "next_obs", "terminal", "truncated", "executed", "nsteps")
DISTILL_FIELDS = ("distill_noise", "distill_chunk")
NEXT_CHUNK_FIELDS = ("next_chunk", "next_chunk_made")
UPDATES_FIELD = "next_chunk_updates"  # the learner's update count when a row's a' was made
MISSING, NOT_NEEDED = -1, 2**62  # next_chunk_made of a row without a' and of a terminal row


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, noise_dim: int, chunk_dim: int, distill_pairs: int = 0,
                 device: torch.device | str = CPU, next_chunks: bool = False, next_chunk_updates: bool = False):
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
        self.next_chunks = next_chunks
        if next_chunks:
            self.data["next_chunk"] = torch.zeros(capacity, chunk_dim, device=device)
            self.data["next_chunk_made"] = torch.full((capacity,), MISSING, dtype=torch.long, device=device)
        if next_chunk_updates and not next_chunks:
            raise ValueError("next_chunk_updates needs next_chunks: it stamps when a row's a' was made")
        self.next_chunk_updates = next_chunk_updates
        if next_chunk_updates:
            self.data[UPDATES_FIELD] = torch.zeros(capacity, dtype=torch.long, device=device)
        self.stored_fields = (self.fields + (NEXT_CHUNK_FIELDS if next_chunks else ())
                              + ((UPDATES_FIELD,) if next_chunk_updates else ()))
        self.size = 0
        self.ptr = 0

    def __len__(self) -> int:
        return self.size

    def sampleable(self) -> int:
        """Rows `sample` can draw: all of them, or (next_chunks) those whose a' exists or is not needed."""
        if not self.next_chunks:
            return self.size
        return int((self.data["next_chunk_made"][: self.size] != MISSING).sum())

    def add(self, **rows: Tensor) -> None:
        """Add a batch of transitions: every field of `fields` as a tensor with the same leading size."""
        missing = set(self.fields) - set(rows)
        if missing:
            raise ValueError(f"transition is missing fields {sorted(missing)}")
        n = rows["reward"].shape[0]
        idx = (self.ptr + torch.arange(n, device=self.device)) % self.capacity
        for key in self.fields:
            self.data[key][idx] = rows[key].reshape(n, *self.data[key].shape[1:]).to(self.device, self.data[key].dtype)
        if self.next_chunks:  # a new row has no a' yet; a terminal one needs none
            self.data["next_chunk_made"][idx] = torch.where(self.data["terminal"][idx], NOT_NEEDED, MISSING)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.capacity, self.size + n)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        if not self.next_chunks:
            idx = randint(self.size, (batch_size,), generator, self.device)
        else:  # rows whose a' exists (or is not needed)
            ready = (self.data["next_chunk_made"][: self.size] != MISSING).nonzero().squeeze(-1)
            if len(ready) == 0:
                raise RuntimeError("no replay row has its TD bootstrap chunk yet (made in the collection's base call)")
            idx = ready[randint(len(ready), (batch_size,), generator, self.device)]
        return {k: v[idx] for k, v in self.data.items()}

    def stale_rows(self, count: int, missing_only: bool = False) -> Tensor:
        """Up to `count` rows whose a' should be made next: those without one first, then (unless `missing_only`)
        the oldest (next_chunks)."""
        made = self.data["next_chunk_made"][: self.size]
        idx = torch.topk(made, min(count, self.size), largest=False).indices  # NOT_NEEDED sorts last
        return idx[made[idx] == MISSING] if missing_only else idx[made[idx] != NOT_NEEDED]

    def set_next_chunks(self, idx: Tensor, chunks: Tensor, made: int, updates: int = 0) -> None:
        """a' of rows idx [R] (chunks [R, chunk_dim]), made at refresh count `made` and (next_chunk_updates) after
        `updates` learner updates."""
        self.data["next_chunk"][idx] = chunks.reshape(len(idx), -1).to(self.data["next_chunk"].dtype)
        self.data["next_chunk_made"][idx] = made
        if UPDATES_FIELD in self.data:
            self.data[UPDATES_FIELD][idx] = updates

    def state_dict(self) -> dict[str, Tensor]:
        """The first `size` rows of every field and the write pointer, as CPU tensors (for the checkpoints)."""
        return {**{k: v[: self.size].to(CPU, copy=True) for k, v in self.data.items()},
                "ptr": torch.tensor(self.ptr, device=CPU)}
