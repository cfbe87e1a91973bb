"""A whole Lift run before and after the run-cost changes, side by side in one process, in turn: issue 27's
"whole Lift run" figure.

    .venv/bin/python scripts/bench_lift_run.py [--base docs/results/lift_compare/base] [--seed 0] \
        [--after "<more finetune flags>"] [--both "<flags for both sides>"]

Both sides are `lerobot-dfx finetune --config_path=configs/dsrl/lift_cpu.yaml` from the pinned Lift base with the
same seed, on today's code; they differ in what the run-cost changes changed:
- before: robosuite's own control loop (`--env_kwargs={"fast_control": false}`), 100 episodes at each of the 7
  evaluations and 100 held-out ones, as the config was until 2026-12-23;
- after: the config as committed (the fast control loop, 50 episodes per evaluation, 100 held-out), plus `--after`
  (e.g. "--overlap_learning=true").
The episodes of both sides start from the same env seeds and the fast loop steps the same states, but the curves
differ (the evaluations' sizes differ and so do the policies they keep; with `--after` flags that change the
learner, the learning too), and an evaluation's cost depends on its curve (successful episodes end early): each
side's wall time, phases and curve are printed. Two runs of ~20-35 min on 2 cores. Last line:
`Lift run speedup: <x>x` (before's wall time over after's).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_runs import run_finetune  # noqa: E402

CONFIG = "configs/dsrl/lift_cpu.yaml"
BEFORE = ['--env_kwargs={"fast_control": false}', "--eval_episodes=100", "--final_eval_episodes=100"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--after", default="", help="more finetune flags for the after side")
    parser.add_argument("--both", default="", help="flags for both sides, last (e.g. a shorter budget to try it)")
    args = parser.parse_args()
    common = [f"--config_path={CONFIG}", f"--base.path={args.base}", f"--seed={args.seed}"]
    both = shlex.split(args.both)
    sides = {"before": common + BEFORE + both, "after": common + shlex.split(args.after) + both}
    got = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, flags in sides.items():
            got[name] = t = run_finetune(flags, Path(tmp) / name)
            phases = ", ".join(f"{p} {t.get(f'time_{p}_s', 0.0):.0f} s" for p in ("collect", "learn", "eval"))
            print(f"{name:>6}: {t['wall_s']:7.1f} s ({phases}; env stepping: collect "
                  f"{t.get('time_collect_env_s', 0.0):.0f} s, eval {t.get('time_eval_env_s', 0.0):.0f} s), "
                  f"final success {t['final']:.2f}, {t['updates']} updates; flags {' '.join(flags[1:])}")
    print(f"Lift run speedup: {got['before']['wall_s'] / got['after']['wall_s']:.2f}x")


if __name__ == "__main__":
    main()
