"""n-step returns for a fleet: one queue per agent, so N > 1 agents never mix their experience.

A decision row of agent j (from the collector: obs s_t, chunk a_t, reward r_t summed over the chunk's steps,
next obs, terminal, truncated) becomes, once n later decisions of the *same agent* are known,

    R^(n)_t = r_t + gamma r_{t+1} + ... + gamma^(n-1) r_{t+n-1},   next obs s_{t+n},   nsteps = n

and the TD target is R^(n)_t + gamma^nsteps (1 - terminal) Q(s_{t+nsteps}, .). At an episode end (terminal or time
limit) inside the window, every pending row of that agent is emitted with the window cut there: nsteps < n, next
obs the episode's final observation, terminal only if the episode really terminated (a time limit bootstraps from
the final observation). The reference ResFiT code handles one env only; this is the fleet version.
"""

from __future__ import annotations

from collections import deque

import torch
from torch import Tensor


class NStepAccumulator:
    def __init__(self, n: int, gamma: float, n_agents: int):
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n, self.gamma = n, gamma
        self.pending: list[deque[dict]] = [deque() for _ in range(n_agents)]

    def add(self, rows: dict[str, Tensor]) -> dict[str, Tensor] | None:
        """Feed the collector's rows (with their `agent` ids); returns the n-step rows completed by them, or None."""
        if self.n == 1:  # one-step rows are complete as they come (DSRL): no per-row work on the collection path
            return rows
        done_rows: list[dict] = []
        for i, agent in enumerate(rows["agent"].tolist()):
            row = {k: v[i] for k, v in rows.items()}
            queue = self.pending[agent]
            for p in queue:  # extend every pending window of this agent by this decision
                p["reward"] = p["reward"] + self.gamma ** p["nsteps"] * row["reward"]
                p["nsteps"] = p["nsteps"] + 1
                p["next_obs"], p["terminal"], p["truncated"] = row["next_obs"], row["terminal"], row["truncated"]
            # The decision's own fields (obs, noise, chunk, executed and any the agent stores with its row, e.g. base
            # chunks at s) pass through; the window's are extended as later decisions come.
            queue.append({**row, "reward": row["reward"].clone(), "nsteps": torch.ones_like(row["nsteps"])})
            while queue and queue[0]["nsteps"] >= self.n:
                done_rows.append(queue.popleft())
            if bool(row["terminal"]) or bool(row["truncated"]):  # the episode ended: cut every window here
                done_rows.extend(queue)
                queue.clear()
        if not done_rows:
            return None
        return {k: torch.stack([r[k] for r in done_rows]) for k in done_rows[0]}
