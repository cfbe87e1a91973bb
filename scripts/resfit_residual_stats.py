"""How much of its bound a finetuned ResFiT policy's residual uses, on the states its own episodes visit.

    .venv/bin/python scripts/resfit_residual_stats.py <policy folder> [<policy folder> ...] [--episodes 10]

Each folder (a ResFiT run folder, its `best/`, or a pushed policy) runs `--episodes` episodes of its task with
exploration off (the reference's deterministic mode unless --mode says otherwise), and every decision's residual
r = action_scale * tanh(f(s, a_base)) is recorded. Printed per folder: the success rate, mean |r| / action_scale,
and the share of r's entries at >= 95% of the bound. A share near 1 says the tanh is saturated: the bound, not
the critic, decides how far the policy moves from the base (a run with a larger `--algorithm.action_scale` would
tell whether more room helps).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from lerobot_dfx.agents.resfit import ResFiTConfig, share_at_bound
from lerobot_dfx.envs import make_vector_env
from lerobot_dfx.policies.finetuned import load_finetuned
from lerobot_dfx.rl.rollout import run_episodes, summarize


def residual_stats(folder: str, episodes: int, n_envs: int, seed: int, mode: str) -> dict:
    policy = load_finetuned(folder, seed=seed, mode=mode)
    if not isinstance(policy.agent.cfg, ResFiTConfig):
        raise SystemExit(f"error: {folder} is not a ResFiT policy (its residual is what this script measures)")
    task = json.loads((Path(folder) / "config.json").read_text())["task"]  # the dfx_finetuned config names it
    scale = policy.agent.actor.action_scale
    residuals: list[torch.Tensor] = []
    hook = policy.agent.actor.register_forward_hook(lambda _m, _i, out: residuals.append(out.detach().abs() / scale))
    venv = make_vector_env(task, n_envs)
    try:
        results = run_episodes(policy, venv, episodes, seed=seed, obs_keys=tuple(policy.base.observation_keys))
    finally:
        venv.close()
        hook.remove()
    r = torch.cat([x.flatten() for x in residuals])  # |r| / action_scale
    return {"folder": folder, "task": task, "mode": mode, "action_scale": scale, "decisions": len(residuals),
            "success_rate": summarize(results)["success_rate"], "mean_abs_over_bound": float(r.mean()),
            "share_at_bound": share_at_bound(r, 1.0)}  # the agent's own rule, on residuals already over the bound


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--n_envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=100_000)  # away from the runs' own evaluation seeds
    parser.add_argument("--mode", default="deterministic", choices=("deterministic", "stochastic"))
    args = parser.parse_args()
    for name in ("episodes", "n_envs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)}: must be an integer >= 1")
    torch.set_num_threads(1)
    for folder in args.folders:
        s = residual_stats(folder, args.episodes, args.n_envs, args.seed, args.mode)
        print(f"{s['folder']}: {s['task']}, {args.episodes} episodes "
              f"({s['mode']}), success {s['success_rate']:.2f}, {s['decisions']} actor calls; "
              f"mean |r| / bound {s['mean_abs_over_bound']:.3f}, entries at >= 95% of the bound "
              f"{s['share_at_bound']:.3f} (action_scale {s['action_scale']})")


if __name__ == "__main__":
    main()
