"""Where a run's wall time goes: the phases of the loop and the parts charged to each.

A finetune's loop runs in phases (`collect`, `learn`, `eval`, `checkpoint`, `save`); inside a phase, the costly parts
say what they are (`base`: the frozen base's calls, `env`: env stepping, `scoring`: the candidates' critic scores),
so a phase's time splits into its parts and the rest (the learner's network steps, the collector's bookkeeping).

    timer = RunTimer()
    with use_timer(timer):            # the process's active timer (one run per process)
        with timer.phase("collect"):
            with charge("env"):       # anywhere below, e.g. in the collector, the base, the rollout
                venv.step(...)
    timer.snapshot()  # {"time_collect_s": ..., "time_collect_env_s": ..., "time_collect_frac": ..., ...}

`charge` is a no-op when no timer is active (the base and the envs are also used outside a finetune), and only the
outermost part counts, so a part inside another is not charged twice. A phase opened inside another (saving the
best policy during an evaluation) counts for itself, not for the outer one.

Each thread has its own open phase and part: with `--overlap_learning` the learner's rounds run in a thread of
their own (`lerobot_dfx.rl.overlap`), as phase `learn`, while the loop's thread collects. The phases then overlap
in wall time (their fractions of the wall sum to more than 1), and the collection's wait for a round still running
when the fleet decides is its part `learner_wait`.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager

PHASES = ("collect", "learn", "eval", "checkpoint", "save")
PARTS = ("base", "env", "scoring", "learner_wait")
_ACTIVE: RunTimer | None = None


class RunTimer:
    """Seconds per phase and per (phase, part); `offset` holds a resumed run's earlier totals."""

    def __init__(self, offset: dict[str, float] | None = None):
        self.seconds: dict[str, float] = defaultdict(float, offset or {})
        self._lock = threading.Lock()  # threads add to `seconds` (a learner thread beside the loop's)
        self._local = threading.local()  # per thread: its open phase, whether a part is open, its open phases

    @property
    def _state(self):
        local = self._local
        if not hasattr(local, "open"):
            local.phase, local.part_open, local.open = None, False, []  # (phase, start) of each open phase
        return local

    def _add(self, key: str, seconds: float) -> None:
        with self._lock:
            self.seconds[key] += seconds

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        if name not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {name!r}")
        state = self._state
        outer, state.phase, part_open = state.phase, name, state.part_open
        state.part_open, start = False, time.perf_counter()
        state.open.append((name, start))
        try:
            yield
        finally:
            elapsed = time.perf_counter() - start
            state.open.pop()
            self._add(name, elapsed)
            if outer is not None:  # a phase inside another (saving the best policy during an evaluation): its own
                self._add(outer, -elapsed)
            state.phase, state.part_open = outer, part_open

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        state = self._state
        if state.phase is None or state.part_open:
            yield
            return
        state.part_open, start, phase = True, time.perf_counter(), state.phase
        try:
            yield
        finally:
            self._add(f"{phase}/{name}", time.perf_counter() - start)
            state.part_open = False

    def totals(self) -> dict[str, float]:
        """Seconds so far, the calling thread's open phases' time up to now included (a snapshot taken during an
        evaluation counts the evaluation so far, as its parts do)."""
        with self._lock:
            seconds = defaultdict(float, self.seconds)
        now, inner = time.perf_counter(), 0.0
        for name, start in reversed(self._state.open):
            elapsed = now - start
            seconds[name] += elapsed - inner
            inner = elapsed
        return dict(seconds)

    def snapshot(self, wall_s: float | None = None) -> dict[str, float]:
        """time_<phase>_s, time_<phase>_<part>_s and each phase's fraction of `wall_s` (default: the phases' sum)."""
        seconds = self.totals()
        phases = {p: seconds.get(p, 0.0) for p in PHASES}
        wall = wall_s if wall_s and wall_s > 0 else sum(phases.values()) or 1.0
        row = {}
        for p, s in phases.items():
            if not s:
                continue
            row[f"time_{p}_s"] = round(s, 3)
            row[f"time_{p}_frac"] = round(s / wall, 4)
            for part in PARTS:
                if (ps := seconds.get(f"{p}/{part}", 0.0)) > 0:
                    row[f"time_{p}_{part}_s"] = round(ps, 3)
        return row


@contextmanager
def use_timer(timer: RunTimer | None) -> Iterator[RunTimer | None]:
    """Make `timer` the process's active timer for the block (the previous one after it)."""
    global _ACTIVE
    outer, _ACTIVE = _ACTIVE, timer
    try:
        yield timer
    finally:
        _ACTIVE = outer


@contextmanager
def charge(part: str) -> Iterator[None]:
    """Charge the block's time to `part` of the active timer's current phase (nothing when none is active)."""
    timer = _ACTIVE
    if timer is None:
        yield
        return
    with timer.part(part):
        yield


def breakdown_table(row: dict) -> list[str]:
    """Markdown rows `| phase | part | seconds | share |` of a snapshot (for the model card and the README)."""
    lines = []
    for p in PHASES:
        if f"time_{p}_s" not in row:
            continue
        total = row[f"time_{p}_s"]
        lines.append(f"| {p} | all | {total:.1f} | {100 * row[f'time_{p}_frac']:.0f}% |")
        rest = total
        for part in PARTS:
            if (s := row.get(f"time_{p}_{part}_s")) is not None:
                lines.append(f"| {p} | {part} | {s:.1f} | {100 * s / total if total else 0:.0f}% of {p} |")
                rest -= s
        if rest < total:
            lines.append(f"| {p} | other | {max(rest, 0.0):.1f} | {100 * max(rest, 0.0) / total if total else 0:.0f}% of {p} |")
    return lines
