"""The frozen base's sampling through torch.compile (--compile_base) against the traced U-Net (the default), per
batch size a run uses, on the device asked for: the GPU check's base-inference figure (scripts/gpu_check.sh).

    .venv/bin/python scripts/bench_compiled_base.py [--device cuda] [--base docs/results/lift_compare/base] \
        [--rounds 30] [--backend inductor]

Both bases sample the same noise for the same observations, in turn (interleaved calls, medians), after warm-up
calls that trace the one and compile the other (on CUDA, mode reduce-overhead: CUDA graphs); the script stops if
their chunks differ by more than 1e-5. Batch sizes: the evaluation's 10, the collection's 12 and 20, the exact TD
target's 128. On the CPU inductor is slower than the trace (lerobot_dfx/policies/compiled_base.py), which is why
compiling is opt-in. Last line: `compiled base speedup (B=128): <x>x`.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

BATCHES = (10, 12, 20, 128)


def timed(fn, device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - start


def main():
    from lerobot_dfx.policies.frozen_base import FrozenBase

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--backend", default="inductor")
    args = parser.parse_args()
    torch.set_num_threads(1)
    bases = {"traced": FrozenBase.from_pretrained(args.base, device=args.device),
             "compiled": FrozenBase.from_pretrained(args.base, device=args.device, compile_backend=args.backend)}
    bases["traced"]._unet.trace_after = 0  # the steady state of a run, which traces in its first seconds
    device, ratios = bases["traced"].device, {}
    print(f"base: {args.base}; device {device}; DDIM {bases['traced'].num_inference_steps}; backend {args.backend}")
    for rows in BATCHES:
        g = torch.Generator().manual_seed(rows)
        base = bases["traced"]
        cond = base.condition({k: torch.randn(rows, base.n_obs_steps, *base.feature_shapes()[k], generator=g)
                               for k in base.observation_keys})
        noise = torch.randn((rows, *base.noise_shape), generator=g).to(device)
        calls = {name: (lambda b=b: b.sample_conditioned(cond, noise)) for name, b in bases.items()}
        warm = {name: [fn() for _ in range(3)][-1] for name, fn in calls.items()}  # trace, compile, capture
        gap = (warm["traced"] - warm["compiled"]).abs().max().item()
        if not gap <= 1e-5:
            raise SystemExit(f"B={rows}: the compiled base's chunks differ from the traced one's by {gap:.1e}")
        times = {name: [] for name in calls}
        with torch.no_grad():
            for _ in range(args.rounds):
                for name, fn in calls.items():
                    times[name].append(timed(fn, device))
        ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
        ratios[rows] = ms["traced"] / ms["compiled"]
        print(f"B={rows:4d}: traced {ms['traced']:7.2f} ms, compiled {ms['compiled']:7.2f} ms ({ratios[rows]:.2f}x), "
              f"max |diff| {gap:.1e}")
    print(f"compiled base speedup (B=128): {ratios[128]:.2f}x")


if __name__ == "__main__":
    main()
