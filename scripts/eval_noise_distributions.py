"""The frozen base's success when fed initial noise from other distributions than N(0, I).

DSRL-NA steers a base through its initial noise, so what the base does with noise it was not trained on is part of
what any finetune can reach. An actor that only maximizes entropy over w in [-b, b]^D tends to U[-b, b]^D, whose
variance b^2 / 3 (0.75 at b = 1.5) is below N(0, I)'s; this measures each distribution on the same eval seeds.

    .venv/bin/python scripts/eval_noise_distributions.py --base outputs/bases/robomimic_lift --task robomimic_lift \
        --episodes 100 --dists normal:1.0 uniform:1.5 normal:0.866 --out docs/results/lift_learner/noise_dists.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from lerobot_dfx.envs import make_vector_env
from lerobot_dfx.policies.frozen_base import FrozenBase
from lerobot_dfx.rl.rollout import BasePolicy, run_episodes, summarize


class NoisePolicy(BasePolicy):
    """The base fed noise 'normal:<sigma>' (sigma N(0, I)) or 'uniform:<b>' (U[-b, b]) per dimension."""

    def __init__(self, base: FrozenBase, dist: str, seed: int):
        kind, scale = dist.split(":")
        if kind not in ("normal", "uniform"):
            raise SystemExit(f"--dists: {dist!r}: want normal:<sigma> or uniform:<b>")
        super().__init__(base, seed)
        self.kind, self.scale = kind, float(scale)

    def initial_noise(self, batch: int) -> torch.Tensor:
        shape = (batch, *self.base.noise_shape)
        if self.kind == "normal":
            noise = self.scale * torch.randn(shape, generator=self.generator)
        else:
            noise = self.scale * (2 * torch.rand(shape, generator=self.generator) - 1)
        return noise.to(self.base.device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--task", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--n_envs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10000)
    parser.add_argument("--dists", nargs="+", default=["normal:1.0", "uniform:1.5"])
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    torch.set_num_threads(1)
    base = FrozenBase.from_pretrained(args.base)
    report = {}
    venv = make_vector_env(args.task, args.n_envs)  # run_episodes resets it with the same seed for every distribution
    for dist in args.dists:
        results = run_episodes(NoisePolicy(base, dist, args.seed), venv, args.episodes, seed=args.seed,
                               obs_keys=tuple(base.observation_keys))
        report[dist] = summarize(results)
        lo, hi = report[dist]["success_ci95"]
        print(f"{dist:>14}: success {report[dist]['success_rate']:.2f} ({lo:.2f}-{hi:.2f}) over {args.episodes} episodes",
              flush=True)
    venv.close()
    if args.out:
        Path(args.out).write_text(json.dumps({"base": args.base, "task": args.task, "seed": args.seed, **report}, indent=2))


if __name__ == "__main__":
    main()
