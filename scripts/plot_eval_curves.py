"""Eval-success curves of finetune runs (one line per run folder, its 95% interval shaded), e.g. runs that
`lerobot-dfx report` skips because they did not finish:

    .venv/bin/python scripts/plot_eval_curves.py --out docs/results/lift_learner/robomimic_lift.png \\
        s0=docs/results/lift_learner/runs/s0 earlier=docs/results/lift_learner/earlier/exact_s0
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="label=run_folder (a folder with metrics.jsonl)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--title", default="")
    parser.add_argument("--ref", action="append", default=[], help="label=value: a dashed reference line (e.g. the base's success); repeatable")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for spec in args.runs:
        label, folder = spec.split("=", 1)
        rows = [json.loads(line) for line in (Path(folder) / "metrics.jsonl").read_text().splitlines()]
        steps = [r["env_steps"] for r in rows]
        ax.plot(steps, [r["eval_success_rate"] for r in rows], marker="o", label=label)
        ax.fill_between(steps, [r["eval_success_lo"] for r in rows], [r["eval_success_hi"] for r in rows], alpha=0.2)
    for spec in args.ref:
        label, value = spec.rsplit("=", 1)
        ax.axhline(float(value), linestyle="--", linewidth=1, color="gray")
        ax.annotate(label, (0, float(value)), textcoords="offset points", xytext=(2, 3), fontsize=7, color="gray")
    ax.set(xlabel="env steps", ylabel="eval success (95% interval)", ylim=(-0.02, 1.02), title=args.title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
