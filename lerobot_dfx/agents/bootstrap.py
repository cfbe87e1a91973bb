"""DSRL-NA's TD bootstrap chunks kept per replay row and refreshed in the collection's base call
(td_bootstrap='refreshed').

The TD target needs a' = pi_dp(s', w'), w' ~ pi_theta(s'), for every row of every batch: one base call over the
whole batch per gradient step, most of an update on a CPU. Here each replay row keeps one a', drawn with the actor
of when it was made, and the collector appends `refresh_rows` rows' (s', w') to the base call it makes at each
decision anyway (a call latency-bound at fleet batch sizes: the extra rows cost their marginal time only). Rows
without an a' go first (a new row gets its a' at the next decision of the fleet and is sampled from then on), then
the oldest. With the actor's current w' drawn at every refresh, a row's a' is a sample of the paper's target
policy as it was up to (rows in the buffer / refresh_rows) decisions ago: an approximation of the exact target
(the actor of now) that trades staleness for the base call. Terminal rows never bootstrap and are never refreshed.

ResFiT's base_chunks='stored' uses the same rows for its a_base(s') = pi_dp(s', w'), w' ~ N(0, I): that draw does
not depend on the learner, so it is made once per row (rows without one only) and is exact for the row's life.

That lag grows with the buffer, not with the learning: with 1M rows a row's a' can be thousands of updates old.
`refresh_max_age` caps it in updates, whatever the buffer holds: each row also keeps the learner's update count
when its a' was made (the refresher's `clock`), and in a gradient step the rows whose a' is older than the cap draw
a' through the base with the actor of now (`DSRLAgent.batch_td_target`), the paper's exact target for them. The
rows refreshed here stay the oldest first, so the cap costs base calls only where refreshing falls behind.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from lerobot_dfx.rl.buffer import NOT_NEEDED, UPDATES_FIELD, ReplayBuffer


class NextChunkRefresher:
    """Hands the collector the rows to refresh (`requests`) and writes their a' back (`store`)."""

    def __init__(self, agent, buffer: ReplayBuffer, rows: int, generator: torch.Generator | None = None,
                 clock: Callable[[], int] | None = None):
        """`clock`: the learner's update count now (stamped on the rows under next_chunk_updates)."""
        self.agent, self.buffer, self.rows, self.generator = agent, buffer, rows, generator
        self.clock = clock or (lambda: 0)
        self.count: int | None = None  # refreshes so far, read from the buffer at the first (a resumed run continues)
        self._pending: Tensor | None = None

    def _refreshes_so_far(self) -> int:
        made = self.buffer.data["next_chunk_made"][: self.buffer.size]
        made = made[made != NOT_NEEDED]
        return int(made.max()) + 1 if len(made) else 0

    @torch.no_grad()
    def requests(self) -> tuple[Tensor, Tensor] | None:
        """(s' [R, C], w' [R, H, A]) of the rows to refresh, w' drawn now (DSRL-NA: ~ pi_theta(s'); ResFiT: ~ N(0, I),
        rows without an a' only); None if none is due."""
        idx = self.buffer.stale_rows(self.rows, missing_only=not self.agent.bootstrap_goes_stale)
        if len(idx) == 0:
            return None
        if self.count is None:
            self.count = self._refreshes_so_far()
        self._pending = idx
        s_next = self.buffer.data["next_obs"][idx]
        return s_next, self.agent.bootstrap_noise(s_next, generator=self.generator)

    def store(self, chunks: Tensor) -> None:
        """The base's chunks [R, n_act, A] of the last requests, as those rows' a'."""
        self.buffer.set_next_chunks(self._pending, chunks, self.count, updates=self.clock())
        self.count += 1
        self._pending = None

    def _ready(self, field: str) -> Tensor:
        """`field` of the rows that bootstrap and have their a'."""
        made = self.buffer.data["next_chunk_made"][: self.buffer.size]
        return self.buffer.data[field][: self.buffer.size][(made != NOT_NEEDED) & (made >= 0)]

    def mean_age(self) -> float:
        """Refreshes since the rows' a' were made, averaged over the rows that bootstrap and have one (a metric)."""
        made = self._ready("next_chunk_made")
        return float((self.count or 0) - made.float().mean() - 1) if len(made) else float("nan")

    def mean_age_updates(self) -> float:
        """Learner updates since the rows' a' were made, averaged over the rows that bootstrap and have one (a metric
        of buffers that keep the update count; nan otherwise)."""
        if UPDATES_FIELD not in self.buffer.data:
            return float("nan")
        made = self._ready(UPDATES_FIELD)
        return float(self.clock() - made.float().mean()) if len(made) else float("nan")
