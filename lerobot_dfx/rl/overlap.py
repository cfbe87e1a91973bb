"""Collection and learning overlapped (`lerobot-dfx finetune --overlap_learning=true`): the learner's round runs
in a thread of its own while the fleet steps its chunks.

Sequentially, a decision round goes: the fleet decides (the base, one torch thread), the envs step the chunk (in
their subprocesses), the learner runs its round (one torch thread), and each waits for the others; on 2 cores one
core idles through most of the learner's round. Overlapped, the round starts right after the fleet's decision and
runs beside the chunk's env steps; the loop waits for it (part `learner_wait` of the collect phase) only when the
next decision is due.

What changes, with its bound:
- **policy lag**: a decision is made by the actor and critics of before the last round's updates, so they are at
  most one round (`gradient_steps` updates per decision round) behind the sequential loop's;
- **rows**: a row finished while a round runs waits here and enters the buffer when the round is joined, before
  the next decision (at most chunk - 1 env steps late), so a round samples the rows it would sequentially;
- **evaluations and checkpoints**: the loop first joins the round and runs the updates still owed, so every
  evaluation sees a learner that has learned from every row collected before it, as sequentially.
Nothing else is shared while a round runs: it reads the buffer and the frozen base and writes the agent, while the
env steps read neither the buffer nor the agent. The base is shared read-only, with one caveat: a sampling call
swaps the traced U-Net in for its duration (lerobot_internals.conditional_sample), so the loop's thread must not
sample while a round runs; between decisions it only conditions observations (a chunk's end rows). A seed
therefore repeats its curve; the curve differs from the sequential loop's, whose decisions see other actors.

Scheduling is the kernel's: the learner's thread and the fleet's env processes share the cores. Lowering the env
processes' priority (nice 5), so that the learner kept its core, was measured slower (scripts/bench_overlap.py,
docs/benchmarks.md): the env steps are the loop's critical path, the round has slack.

One process only (under torchrun a round's gradient all-reduces would race the collection's collectives), with
learner_threads equal to torch_threads (torch's thread count belongs to the process). It pays where the envs step
in subprocesses (robosuite); the built-in task's envs step in the loop's own thread, which then holds the GIL.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from lerobot_dfx.errors import ConfigError


def check_overlap(world_size: int, learner_threads: int, torch_threads: int) -> None:
    """ConfigError unless --overlap_learning can run here: one process, and one torch thread count for both."""
    if world_size > 1:
        raise ConfigError(f"--overlap_learning=true runs in one process, not under torchrun (world size {world_size}):"
                          " a background round's gradient all-reduces would race the collection's; pass "
                          "--overlap_learning=false")
    if learner_threads != torch_threads:
        raise ConfigError(f"--overlap_learning=true: --learner_threads={learner_threads} must equal --torch_threads="
                          f"{torch_threads} (the learner's round and the collection share the process's torch threads)")


class BackgroundRound:
    """At most one learner round at a time in a thread of its own; `join` waits for it and raises its error."""

    def __init__(self):
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(self, round_fn: Callable[[], None]) -> None:
        if self._thread is not None:
            raise RuntimeError("a learner round is already running: join it first")

        def run() -> None:
            try:
                round_fn()
            except BaseException as err:  # noqa: BLE001 - re-raised in the loop's thread by join()
                self._error = err

        self._thread = threading.Thread(target=run, name="lerobot-dfx learner round", daemon=True)
        self._thread.start()

    def join(self) -> bool:
        """Wait for the running round (if any); True if there was one. Its error, if it raised, is raised here."""
        if self._thread is None:
            return False
        self._thread.join()
        self._thread, error, self._error = None, self._error, None
        if error is not None:
            raise error
        return True

