#!/usr/bin/env python
"""Train a "medium" stable-baselines3 expert on a gymnasium locomotion task and record its demos as a LeRobotDataset.

    .venv/bin/python scripts/make_locomotion_demos.py --task hopper --train_steps 60000 --episodes 50 \
        --output_dir outputs/demos/hopper --repo_id local/hopper

The expert is trained on the flat env (`gym.make("Hopper-v5")`) and saved to <output_dir>/expert/<algo>_<task>.zip;
the demos are recorded through `lerobot_dfx.envs.make_env(task)` with the deterministic expert action plus
N(0, action_noise^2) Gaussian noise (clipped to the bounds). A JSON summary is printed and written to
<output_dir>/locomotion_demos_summary.json. See lerobot_dfx/datasets/locomotion_demos.py and docs/zoo_locomotion.md.
"""

from __future__ import annotations

import argparse
import json
import sys


def parse_args(argv=None):
    from lerobot_dfx.datasets.locomotion_demos import TASK_ENV_IDS, LocomotionDemosConfig

    d = LocomotionDemosConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(TASK_ENV_IDS), default=d.task)
    p.add_argument("--algo", choices=("sac", "td3"), default=d.algo)
    p.add_argument("--train_steps", type=int, default=d.train_steps, help="env steps of expert training (the budget)")
    p.add_argument("--learning_starts", type=int, default=d.learning_starts, help="random steps before updates")
    p.add_argument("--episodes", type=int, default=d.episodes, help="episodes recorded into the dataset")
    p.add_argument("--output_dir", default=None, help="dataset folder (default outputs/demos/<task>)")
    p.add_argument("--repo_id", default=None, help="dataset name in its metadata (default local/<task>)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--action_noise", type=float, default=d.action_noise,
                   help="std of the Gaussian noise added to the deterministic expert action (0: deterministic)")
    p.add_argument("--expert_path", default=None, help="reuse a saved SB3 expert zip (no training)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output_dir")
    p.add_argument("--device", default=d.device)
    p.add_argument("--log_every", type=int, default=d.log_every, help="print training progress every N steps")
    p.add_argument("--torch_threads", type=int, default=1)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from lerobot_dfx.datasets.locomotion_demos import LocomotionDemosConfig, make_locomotion_demos
    from lerobot_dfx.errors import ConfigError

    try:
        if args.torch_threads < 1:
            raise ConfigError(f"torch_threads={args.torch_threads}: must be an integer >= 1")
        torch.set_num_threads(args.torch_threads)
        cfg = LocomotionDemosConfig(
            task=args.task, algo=args.algo, train_steps=args.train_steps, learning_starts=args.learning_starts,
            episodes=args.episodes, output_dir=args.output_dir or f"outputs/demos/{args.task}",
            repo_id=args.repo_id or f"local/{args.task}", seed=args.seed, action_noise=args.action_noise,
            expert_path=args.expert_path, overwrite=args.overwrite, device=args.device, log_every=args.log_every,
        )
        summary = make_locomotion_demos(cfg)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    short = {k: v for k, v in summary.items() if k not in ("episode_returns", "episode_lengths", "first_actions")}
    print(json.dumps(short, indent=2))
    print(f"expert return {summary['expert_return_mean']:.1f} ± {summary['expert_return_std']:.1f} over "
          f"{summary['episodes']} episodes, {summary['frames']} frames -> {summary['dataset']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
