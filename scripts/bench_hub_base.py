"""What a Hub-sized base costs here: LeRobot's DiffusionConfig defaults (the architecture of lerobot/diffusion_pusht:
ResNet-18 encoder, U-Net down_dims 512/1024/2048) made locally with untrained weights, then a short
`lerobot-dfx finetune --task=pusht` and `lerobot-eval` of its policy, each in its own process.

    .venv/bin/python scripts/bench_hub_base.py [--out outputs/hub_sized] [--device cpu] [--steps 64]

Printed: the parameter count, the base's time per decision (a fleet decision: N agents x M candidates through the
base, the DDIM steps the run uses), the finetune's time per decision and per update from its own time breakdown,
and the peak resident memory of each process. No download: the weights are the initialisation (timing does not
depend on them) and the normalization statistics come from random-action steps of the env. scripts/gpu_check.sh
runs it with --device cuda. The last line: `hub-sized base decision: <seconds> s`.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

TASK_FEATURES = {"observation.image": (3, 96, 96), "observation.state": (2,)}


def env_stats(steps: int = 64) -> dict:
    """Per-feature normalization statistics from random-action steps of LeRobot's PushT (images per channel)."""
    from lerobot_dfx.envs import make_env

    env = make_env("pusht")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    samples = {k: [v] for k, v in obs.items()} | {"action": []}
    for _ in range(steps):
        action = env.action_space.sample()
        obs, _, terminated, truncated, _ = env.step(action)
        samples["action"].append(action)
        for k, v in obs.items():
            samples[k].append(v)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    stats = {}
    for key, values in samples.items():
        x = np.stack(values).astype(np.float32)
        axes = (0, 2, 3) if x.ndim == 4 else 0
        keep = (lambda a: a[:, None, None]) if x.ndim == 4 else (lambda a: a)
        stats[key] = {"mean": keep(x.mean(axes)), "std": keep(x.std(axes)) + 1e-3, "min": keep(x.min(axes)),
                      "max": keep(x.max(axes)) + 1e-3}
    return stats


def make_base(out: Path) -> int:
    """The base folder (DiffusionConfig's defaults for PushT's features); returns its parameter count."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.processor import make_default_pre_post_processors

    features = {k: PolicyFeature(type=FeatureType.VISUAL if len(s) == 3 else FeatureType.STATE, shape=s)
                for k, s in TASK_FEATURES.items()}
    config = DiffusionConfig(input_features=features,
                             output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))},
                             pretrained_backbone_weights=None, device="cpu", push_to_hub=False)
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    pre, post = make_default_pre_post_processors(config, dataset_stats=env_stats())
    out.mkdir(parents=True, exist_ok=True)
    for part in (policy, pre, post):
        part.save_pretrained(out)
    return sum(p.numel() for p in policy.parameters())


def decision_seconds(base_dir: Path, device: str, batch: int, steps: int, rounds: int = 3) -> float:
    """Median seconds of one fleet decision through the base: conditioning + DDIM sampling of `batch` noises."""
    from lerobot_dfx.policies.frozen_base import FrozenBase

    base = FrozenBase.from_pretrained(base_dir, num_inference_steps=steps, device=device)
    obs = {k: torch.rand(batch, base.n_obs_steps, *s, device=device) for k, s in TASK_FEATURES.items()}
    times = []
    for _ in range(rounds + 1):
        start = time.perf_counter()
        base.sample(obs, torch.randn(batch, *base.noise_shape, device=device))
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """(wall seconds, peak resident GB, output) of a command run under /usr/bin/time -v."""
    start = time.perf_counter()
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    peak = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1)) / 1e6
    return wall, peak, proc.stdout + proc.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="outputs/hub_sized")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--steps", type=int, default=64, help="env steps of the short finetune (the fleet's)")
    parser.add_argument("--inference_steps", type=int, default=10)
    args = parser.parse_args()
    out = Path(args.out)
    base_dir, run_dir = out / "base", out / "run"
    params = make_base(base_dir)
    n_envs, m = 2, 3
    decision = decision_seconds(base_dir, args.device, n_envs * m, args.inference_steps, rounds=2)
    print(f"base: DiffusionConfig defaults for pusht, {params / 1e6:.1f} M parameters, {args.inference_steps} DDIM "
          f"steps, device {args.device}; one decision of {n_envs} x {m} candidates: {decision:.2f} s")
    bin_dir = Path(sys.executable).parent
    wall, peak, _ = timed([str(bin_dir / "lerobot-dfx"), "finetune", f"--base.path={base_dir}", "--task=pusht",
                           f"--device={args.device}", f"--num_inference_steps={args.inference_steps}",
                           f"--n_envs={n_envs}", f"--total_env_steps={args.steps}", "--learning_starts=2",
                           f"--eval_every={args.steps}", "--eval_episodes=1", "--eval_n_envs=1",
                           "--final_eval_episodes=0", "--eval_modes=[stochastic]", "--checkpoint_every=0",
                           '--env_kwargs={"episode_length": 16}', "--algorithm.batch_size=16",
                           "--buffer_capacity=4096",  # the default 1M rows of ~1k image features each: ~8 GB
                           f"--output_dir={run_dir}", "--overwrite=true"])
    row = json.loads((run_dir / "metrics.jsonl").read_text().splitlines()[-1])
    decisions, updates = max(1, row.get("decisions", 0)), max(1, row.get("updates", 0))
    print(f"finetune: {args.steps} env steps in {wall:.0f} s wall, peak memory {peak:.2f} GB; collection "
          f"{row.get('time_collect_s', 0):.1f} s for {decisions} decisions ({row.get('time_collect_s', 0) / decisions:.2f}"
          f" s each, the base {row.get('time_collect_base_s', 0):.1f} s), {row.get('updates', 0)} updates in "
          f"{row.get('time_learn_s', 0):.1f} s ({row.get('time_learn_s', 0) / updates:.3f} s each)")
    eval_wall, eval_peak, _ = timed([str(bin_dir / "lerobot-eval"), f"--policy.path={run_dir}",
                                     f"--policy.device={args.device}", "--env.type=pusht", "--env.episode_length=16",
                                     "--eval.n_episodes=1", "--eval.batch_size=1", "--seed=0",
                                     f"--output_dir={out / 'lerobot_eval'}"])
    print(f"lerobot-eval of the finetuned policy: 1 episode of 16 steps in {eval_wall:.0f} s wall, peak memory "
          f"{eval_peak:.2f} GB")
    print(f"hub-sized base decision: {decision:.2f} s")


if __name__ == "__main__":
    main()
