"""Which policy a run keeps: the best of its evaluations, chosen so that noise does not pick it.

A run evaluates its policy every `eval_every` env steps on the same episodes (the selection episodes). The best
policy so far is replaced only by one whose evaluation's lower 95% bound beats the kept policy's own figure
(success: the Wilson interval's lower end above the kept success rate; return tasks: mean - 1.96 sd / sqrt(n) above
the kept mean return), so a lucky evaluation of a policy no better than the kept one does not replace it. Under
`policy_mode=best` each evaluation's modes compete the same way (the first of eval_modes wins ties).

Figures read on the episodes that chose a policy are biased upwards (the winner's curse): at the end of the run the
kept policies are evaluated once more on episodes of their own (`final_eval_episodes`, seeded apart from the
selection episodes), and those are the figures the summary, the card and the hub push report.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass
class Candidate:
    """One evaluation of one policy mode: its figure and the lower end of its 95% interval."""

    env_steps: int
    mode: str
    score: float  # success rate, or mean return on tasks scored by return
    lower: float
    success_rate: float
    success_lo: float
    success_hi: float
    return_mean: float


def candidate(env_steps: int, mode: str, ev: dict, metric: str) -> Candidate:
    """A Candidate from `summarize`'s evaluation dict."""
    lo, hi = ev["success_ci95"]
    if metric == "return":
        half = 1.96 * ev.get("return_std", 0.0) / math.sqrt(max(1, ev.get("episodes", 1)))
        score, lower = ev["return_mean"], ev["return_mean"] - half
    else:
        score, lower = ev["success_rate"], lo
    return Candidate(env_steps, mode, float(score), float(lower), float(ev["success_rate"]), float(lo), float(hi),
                     float(ev["return_mean"]))


def candidate_of_row(row: dict, mode: str, metric: str):
    """The keeper's Candidate of a metrics row's evaluation in `mode` (for the final policy)."""
    ev = {"success_rate": row[f"eval_{mode}_success_rate"], "return_mean": row[f"eval_{mode}_return"],
          "success_ci95": [row[f"eval_{mode}_success_lo"], row[f"eval_{mode}_success_hi"]],
          "return_std": row.get(f"eval_{mode}_return_std", 0.0), "episodes": row.get("eval_episodes", 1)}
    return candidate(row["env_steps"], mode, ev, metric)


def deployed_mode_of_row(row: dict, policy_mode: str, eval_modes: list[str], metric: str) -> str:
    """How a saved policy acts: `policy_mode`, or for 'best' the evaluated mode with the higher figure in `row`
    (success, or return on tasks scored by return; ties go to the first of eval_modes)."""
    if policy_mode != "best":
        return policy_mode
    key = "return" if metric == "return" else "success_rate"
    scored = [m for m in eval_modes if f"eval_{m}_{key}" in row] or list(eval_modes)[:1]
    return max(scored, key=lambda m: (row.get(f"eval_{m}_{key}", 0.0), -scored.index(m)))


class BestPolicyKeeper:
    """The best (env steps, mode) of a run's evaluations; `state` round-trips through the run's checkpoints."""

    def __init__(self, modes: list[str], state: dict | None = None):
        self.modes = list(modes)
        self.best: Candidate | None = Candidate(**state) if state else None

    def offer(self, candidates: list[Candidate]) -> Candidate | None:
        """The evaluation's winning mode if it replaces the kept policy (then kept), else None."""
        challenger = max(candidates, key=lambda c: (c.lower, -self.modes.index(c.mode)))
        if self.best is None or challenger.lower > self.best.score:
            self.best = challenger
            return challenger
        return None

    def state(self) -> dict:
        return {} if self.best is None else asdict(self.best)
