"""Benchmark of the frozen base's sampling as LeRobot's modules run it and with lerobot_dfx's fast sampling (a
vectorized Mish and a frozen trace of the U-Net, its convolutions as matmuls at small batches,
lerobot_dfx/policies/fast_sampling.py), side by side in one process, interleaved call by call, with the largest
difference between their chunks. A third side is the fast sampling with oneDNN's convolutions at every batch size
(the matmul convolutions' own share).

    .venv/bin/python scripts/bench_base_kernels.py [--base outputs/bases/two_route] [--steps 4] [--threads 1]

Batch sizes: the collection's N x M candidates (4 x 3 = 12), with the refreshed rows' a' of the default learner (20),
a learner batch (128: the TD target's a'), and ten eval envs (10). Prints one line per batch size and, last, `base sampling speedup (B=128): <x>x`. With no base folder, both sides
are the untrained default architecture.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import base_arguments, make_base  # noqa: E402

from lerobot_dfx.allocator import keep_freed_memory  # noqa: E402
from lerobot_dfx.policies.finetuned import agent_dims  # noqa: E402


def timed(fn, calls: int) -> float:
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return time.perf_counter() - t


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    base_arguments(parser)
    parser.add_argument("--rounds", type=int, default=30, help="timed rounds per batch size")
    args = parser.parse_args()
    keep_freed_memory()  # as the CLI does (lerobot_dfx/allocator.py); LEROBOT_DFX_MALLOC=0 leaves glibc's defaults
    torch.set_num_threads(args.threads)
    fast, source = make_base(args.base, args.steps)
    reference = make_base(args.base, args.steps, fast_sampling=False)[0]
    onednn = make_base(args.base, args.steps)[0]
    onednn._unet.matmul_conv_max_batch = 0  # every trace keeps oneDNN's convolutions
    print(f"base: {source}; DDIM {fast.num_inference_steps}; torch threads {torch.get_num_threads()}")
    obs_dim = agent_dims(fast)["obs_dim"]
    g = torch.Generator().manual_seed(0)
    speedup = {}
    for batch in (12, 20, 128, 10):
        cond = torch.randn(batch, obs_dim, generator=g)
        noise = torch.randn(batch, *fast.noise_shape, generator=g)
        sides = {"lerobot": lambda: reference.sample_conditioned(cond, noise),
                 "fast": lambda: fast.sample_conditioned(cond, noise),
                 "onednn": lambda: onednn.sample_conditioned(cond, noise)}
        diff = max((sides[s]() - sides["lerobot"]()).abs().max().item() for s in ("fast", "onednn"))
        spent = dict.fromkeys(sides, 0.0)
        for fn in sides.values():
            timed(fn, 3)  # warm-up
        for _ in range(args.rounds):
            for name, fn in sides.items():
                spent[name] += timed(fn, 1)
        ms = {n: t / args.rounds * 1e3 for n, t in spent.items()}
        speedup[batch] = ms["lerobot"] / ms["fast"]
        print(f"B={batch:>4}: LeRobot's modules {ms['lerobot']:6.2f} ms, fast sampling {ms['fast']:6.2f} ms "
              f"({speedup[batch]:.2f}x; with oneDNN's convolutions {ms['onednn']:6.2f} ms); largest chunk difference "
              f"{diff:.1e}")
    print(f"base sampling speedup (B=128): {speedup[128]:.2f}x")


if __name__ == "__main__":
    main()
