"""Collection and learning, sequential against overlapped (--overlap_learning, lerobot_dfx/rl/overlap.py): the
Lift CPU config's loop on the pinned Lift base, side by side in one process, in turn.

    .venv/bin/python scripts/bench_overlap.py [--config configs/dsrl/lift_cpu.yaml] \
        [--base docs/results/lift_compare/base] [--steps 3000] [--rounds 2] [--reversed] [-- <more finetune flags>]

Each side is `lerobot-dfx finetune` of the config with the same seed for `--steps` env steps, learning from the
100th replay row on (the config's learning_starts of 1,000 rows would leave 4,000 env steps without a learner:
a run's first 13%, the rest of it learns), evaluated only at its ends on one episode (the evaluations are not what is
compared) and without held-out evaluations. Compared: the loop's wall time, i.e. the run's wall time less its
evaluations, checkpoints and saves, per 1,000 env steps. Rounds alternate the order of the sides. Prints each
run's loop seconds, its learner and env seconds and the overlapped run's wait for the learner, then
`collection/learning overlap speedup: <x>x` (the median of the rounds' ratios).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_runs import run_finetune  # noqa: E402

SIDES = {"sequential": "false", "overlapped": "true"}


def run_side(config: str, base: str, steps: int, overlapped: str, out: Path, extra: list[str]) -> dict:
    return run_finetune([f"--config_path={config}", f"--base.path={base}", f"--total_env_steps={steps}",
                         f"--eval_every={steps}", "--eval_episodes=1", "--final_eval_episodes=0",
                         f"--checkpoint_every={10 * steps}", "--learning_starts=100", f"--overlap_learning={overlapped}",
                         *extra], out)


def timed_side(side: str, args, out: Path) -> dict:
    return run_side(args.config, args.base, args.steps, SIDES[side], out, args.extra)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/dsrl/lift_cpu.yaml")
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--reversed", action="store_true", help="start with the sides in reverse order")
    parser.add_argument("extra", nargs="*", help="more finetune flags (after --), given to both sides")
    args = parser.parse_args()
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            sides = list(SIDES)
            got = {side: timed_side(side, args, Path(tmp) / f"side{i}_round{r}")
                   for i, side in enumerate(sides if (r + args.reversed) % 2 == 0 else reversed(sides))}
            for side, t in got.items():
                wait = t.get("time_collect_learner_wait_s", 0.0)
                print(f"round {r} {side:>10}: loop {t['loop_s']:7.1f} s ({1000 * t['loop_s'] / args.steps:5.1f} s per "
                      f"1k env steps), learner {t.get('time_learn_s', 0.0):6.1f} s, collection env "
                      f"{t.get('time_collect_env_s', 0.0):6.1f} s, waiting for the learner {wait:6.1f} s, "
                      f"{t['updates']} updates")
            ratios.append(got["sequential"]["loop_s"] / got["overlapped"]["loop_s"])
    print(f"collection/learning overlap speedup: {statistics.median(ratios):.2f}x")


if __name__ == "__main__":
    main()
