"""Benchmark of the foundation: base sampling latency per batch size and the built-in task's env steps/s.

    .venv/bin/python scripts/bench_foundation.py [--base outputs/bases/two_route] [--threads 2]

Latency does not depend on the weights, so without a trained base the script builds an untrained policy of the
built-in default architecture. Results go in docs/benchmarks.md with the command that made them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def base_arguments(parser: argparse.ArgumentParser) -> None:
    """--base, --steps, --threads as the learner-side benchmarks take them (a finetune's defaults)."""
    parser.add_argument("--base", default="outputs/bases/two_route")
    parser.add_argument("--steps", type=int, default=4, help="DDIM steps (the finetune default is 4)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (finetune's default is 1)")


def algorithm_config(path: str | None, config_class, algorithm: str):
    """`config_class`, with the `algorithm:` section of a finetune YAML over its defaults (none: the defaults); a
    YAML whose algorithm.type is not `algorithm` stops the benchmark."""
    if path is None:
        return config_class()
    import yaml

    section = dict(yaml.safe_load(Path(path).read_text()).get("algorithm") or {})
    if section.pop("type", algorithm) != algorithm:
        raise SystemExit(f"{path}: this benchmark is {algorithm}'s, its algorithm.type must be {algorithm}")
    return config_class(**section)


def make_base(path: str | None, steps: int | None, fast_sampling: bool = True):
    """The base at `path` (or an untrained one of the default architecture) and its source. With fast sampling the
    U-Net is traced from its first call: benchmarks time a long run's steady state (a finetune traces after ~60
    samples)."""
    base, source = _load_base(path, steps, fast_sampling)
    if fast_sampling:
        base._unet.trace_after = 0
    return base, source


def _load_base(path: str | None, steps: int | None, fast_sampling: bool):
    from lerobot_dfx.policies.frozen_base import FrozenBase

    if path and Path(path).is_dir():
        return FrozenBase.from_pretrained(path, num_inference_steps=steps, fast_sampling=fast_sampling), path
    # Untrained default architecture, with identity-like stats.
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.processor import make_default_pre_post_processors

    from lerobot_dfx.commands.pretrain import PretrainConfig, build_policy_config

    feats = {k: {"dtype": "float32", "shape": (4,), "names": None} for k in ("observation.state", "observation.environment_state")}
    feats["action"] = {"dtype": "float32", "shape": (2,), "names": None}
    cfg = build_policy_config(PretrainConfig(), feats)
    stats = {k: {"min": -np.ones(f["shape"]), "max": np.ones(f["shape"])} for k, f in feats.items()}
    pre, post = make_default_pre_post_processors(cfg, dataset_stats=stats)
    return (FrozenBase(DiffusionPolicy(cfg), pre, post, num_inference_steps=steps, fast_sampling=fast_sampling),
            "untrained default architecture")


def time_it(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="outputs/bases/two_route")
    parser.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the checkpoint's)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    print(f"base: {source}; DDIM steps {base.num_inference_steps}; torch threads {args.threads}")
    print(f"{'batch':>6} {'latency ms':>11} {'ms / sample':>12}")
    for batch in (1, 4, 16, 64):
        obs = {k: torch.randn(batch, base.n_obs_steps, *base.feature_shapes()[k]) for k in base.observation_keys}
        noise = torch.randn(batch, *base.noise_shape)
        sec = time_it(lambda: base.sample(obs, noise), args.repeats)
        print(f"{batch:>6} {sec * 1e3:>11.1f} {sec * 1e3 / batch:>12.2f}")

    from lerobot_dfx.envs import make_env, make_vector_env

    env = make_env("two_route")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (20000, 2)).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    single = len(actions) / (time.perf_counter() - t)
    venv = make_vector_env("two_route", 4)
    venv.reset(seed=0)
    t = time.perf_counter()
    for i in range(5000):
        venv.step(np.broadcast_to(actions[i], (4, 2)))
    fleet = 4 * 5000 / (time.perf_counter() - t)
    print(f"two_route env steps/s: single env {single:,.0f}; sync vector env of 4 {fleet:,.0f} (total over agents)")


if __name__ == "__main__":
    main()
