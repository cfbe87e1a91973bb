"""Small shared helpers: seeding and confidence intervals."""

from __future__ import annotations

import contextlib
import math
import os
import random
import zlib

import numpy as np
import torch


def stream_seed(seed: int, stream: str) -> int:
    """The seed of a run's named random stream (e.g. "distill_pairs", "explorer"): a function of the run's seed and
    the stream's name only, so a stream draws the same numbers whatever else the run does (common random numbers
    across exploration methods), and no two streams or seeds share one (seed + 1 of one run is not another's)."""
    return int(np.random.SeedSequence([seed, zlib.crc32(stream.encode())]).generate_state(1, np.uint64)[0] >> 1)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (well-behaved at 0% and 100%, unlike the normal one)."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def learner_threads(requested: int) -> int:
    """The torch threads of the learner's updates: `requested`, or for 0 OMP_NUM_THREADS where it is set (parallel
    runs set it to share the cores), else 2 where this process may run on two cores or more, else 1."""
    if requested > 0:
        return requested
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    return min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


@contextlib.contextmanager
def torch_threads(n: int):
    """torch.set_num_threads(n) inside the block, the previous count restored after (switching costs ~10 us; with
    the count already n, as by default in every update round, nothing is set)."""
    before = torch.get_num_threads()
    if n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def machine_record() -> dict:
    """What a run's float arithmetic depends on: the CPU model, the vector instructions torch's kernels use (e.g.
    AVX2, AVX512) and the torch version. The same seed repeats a curve bit for bit on one kind of machine; another
    CPU rounds differently, and chaotic episodes (contacts, success thresholds) then diverge."""
    import platform

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "cores": os.cpu_count(),
            "torch": torch.__version__}
