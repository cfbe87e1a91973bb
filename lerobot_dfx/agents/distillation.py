"""Distillation pairs for DSRL-NA's noise critic: (w ~ N(0, I), a = pi_dp(s, w)), made once per replay row.

Q^W(s, w) regresses on Q^A(s, pi_dp(s, w)) over w ~ N(0, I). The frozen base pi_dp never changes, so a pair
(w, pi_dp(s, w)) drawn when a row is stored stays a valid sample of that expectation for the row's whole life in
the buffer: the distillation steps then need no base call. The price is one fixed w per row instead of a fresh one
at every use (the same expectation over the buffer, fewer distinct noises per state); `distill_source="base"`
keeps the paper's fresh draws.

Wiring (the trainer/collector): when decision rows with observation features `obs` [n, C] are stored, call

    rows.update(agent.distillation_pairs(rows["obs"], base, generator))   # adds DISTILL_FIELDS
    buffer.add(**rows)                                                      # buffer made with distill_pairs=True

Cheapest is to put the n pair noises into the collector's candidate call of the base (one call, n more rows).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_dfx.devices import randn
from lerobot_dfx.rl.buffer import DISTILL_FIELDS

__all__ = ["DISTILL_FIELDS", "distillation_pairs", "has_pairs"]


@torch.no_grad()
def distillation_pairs(base, s: Tensor, noise_shape: tuple[int, int],
                       generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """For observation features s [n, C]: {"distill_noise": w [n, H*A] ~ N(0, I) (unclipped, noise_shape (H, A)),
    "distill_chunk": pi_dp(s, w) [n, n_act*A]} in one batched base call."""
    w = randn((s.shape[0], *noise_shape), generator, s.device)
    a = base.sample_conditioned(s, w)
    return {"distill_noise": w.flatten(1), "distill_chunk": a.flatten(1)}


def has_pairs(batch: dict[str, Tensor]) -> bool:
    return all(k in batch for k in DISTILL_FIELDS)
