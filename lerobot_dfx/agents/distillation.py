"""Distillation pairs for DSRL-NA's noise critic: (w ~ N(0, I), a = pi_dp(s, w)), P of them made once per replay row.

Q^W(s, w) regresses on Q^A(s, pi_dp(s, w)) over w ~ N(0, I). The frozen base pi_dp never changes, so a pair
(w, pi_dp(s, w)) drawn when a row is stored stays an exact sample of that expectation for the row's whole life in
the buffer: the distillation steps then need no base call. The price is P fixed noises per state instead of a
fresh one at every use (the same expectation over the buffer, fewer distinct noises per state); each distillation
step draws one of a row's P pairs at random. `distill_source="base"` keeps the paper's fresh draws.

Where they are made: in the collector's own base call of a decision (`sample_with_pairs`), P more rows per deciding
agent appended to its candidates, so they cost the marginal rows of a call the fleet makes anyway (the base is
latency-bound at fleet batch sizes; scripts/bench_learner.py charges that marginal cost). The collector carries them
with the decision until its replay row is stored (`lerobot_dfx.rl.collector`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_dfx.devices import randint, randn
from lerobot_dfx.rl.buffer import DISTILL_FIELDS

__all__ = ["DISTILL_FIELDS", "collection_call", "distillation_pairs", "has_pairs", "pick_pairs", "sample_with_pairs"]


def _pair_noise(n: int, pairs: int, noise_shape: tuple[int, int], device, generator) -> Tensor:
    """w ~ N(0, I) [n, P, H, A], unclipped (the base was trained on N(0, I))."""
    return randn((n, pairs, *noise_shape), generator, device)


@torch.no_grad()
def distillation_pairs(base, s: Tensor, noise_shape: tuple[int, int], generator: torch.Generator | None = None,
                       pairs: int = 1) -> dict[str, Tensor]:
    """For observation features s [n, C]: {"distill_noise": w [n, P, H*A] ~ N(0, I), "distill_chunk":
    pi_dp(s, w) [n, P, n_act*A]} in one batched base call (sample_with_pairs without candidates)."""
    no_candidates = torch.empty((s.shape[0], 0, *noise_shape), device=s.device)
    return sample_with_pairs(base, s, no_candidates, torch.arange(s.shape[0], device=s.device), pairs, generator)[1]


@torch.no_grad()
def sample_with_pairs(base, s: Tensor, noises: Tensor, pair_rows: Tensor, pairs: int,
                      generator: torch.Generator | None = None, extra: tuple[Tensor, Tensor] | None = None):
    """The candidates' chunks and the distillation pairs of the rows `pair_rows` of s, in one base call.

    s [n, C], noises [n, M, H, A] -> chunks [n, M, n_act, A] (what base.sample_conditioned(s, noises) gives) and
    the pairs of s[pair_rows] as `distillation_pairs` returns them (None when pairs is 0). `extra` = (conditions
    [R, C], noises [R, H, A]) rides along in the same call (td_bootstrap='refreshed': lerobot_dfx.agents.bootstrap):
    then a third item, their chunks [R, n_act, A], is returned."""
    n, m = noises.shape[:2]
    w = _pair_noise(len(pair_rows), pairs, noises.shape[2:], noises.device, generator) if pairs else None
    conds, flat_noises = [s.repeat_interleave(m, 0)], [noises.flatten(0, 1)]
    if w is not None:
        conds.append(s[pair_rows].repeat_interleave(pairs, 0))
        flat_noises.append(w.flatten(0, 1))
    if extra is not None:
        conds.append(extra[0])
        flat_noises.append(extra[1])
    flat = base.sample_conditioned(torch.cat(conds), torch.cat(flat_noises))
    sizes = [n * m, len(pair_rows) * pairs if pairs else 0, len(extra[0]) if extra is not None else 0]
    chunks, pair_chunks, extra_chunks = flat.split(sizes)
    made = None if w is None else {
        "distill_noise": w.flatten(2), "distill_chunk": pair_chunks.reshape(len(pair_rows), pairs, -1)}
    out = chunks.reshape(n, m, *flat.shape[1:]), made
    return out if extra is None else (*out, extra_chunks)


def collection_call(base, s: Tensor, noises: Tensor, pair_rows: Tensor, pairs: int,
                    generator: torch.Generator | None = None, refresher=None) -> tuple[Tensor, dict[str, Tensor] | None]:
    """The collector's one base call of a decision: the candidates' chunks, the deciding rows' distillation pairs
    (`sample_with_pairs`) and the rows a `NextChunkRefresher` asks for (their a' written back to its buffer).
    Returns (chunks [n, M, n_act, A], pairs or None)."""
    refresh = refresher.requests() if refresher is not None else None
    made = sample_with_pairs(base, s, noises, pair_rows, pairs, generator, extra=refresh)
    if refresh is not None:
        refresher.store(made[2])
    return made[0], made[1]


def pick_pairs(batch: dict[str, Tensor], generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """One of each row's P stored pairs, drawn uniformly: (w [B, H*A], pi_dp(s, w) [B, n_act*A])."""
    w, a = batch["distill_noise"], batch["distill_chunk"]  # [B, P, .]
    j = randint(w.shape[1], (w.shape[0],), generator, w.device)
    rows = torch.arange(w.shape[0], device=w.device)
    return w[rows, j], a[rows, j]


def has_pairs(batch: dict[str, Tensor]) -> bool:
    return all(k in batch for k in DISTILL_FIELDS)
