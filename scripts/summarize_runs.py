"""Summarize finetune runs: final eval success (mean, std over seeds) per preset, a table and a learning-curve plot.

    .venv/bin/python scripts/summarize_runs.py outputs/finetune/two_route_*_s* --out docs/results/builtin_main

Each run folder holds metrics.jsonl (written by `lerobot-dfx finetune`). Writes <out>.json, <out>.md and <out>.png.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np


def load(run: Path) -> tuple[str, int, list[dict]]:
    cfg = json.loads((run / "run_config.json").read_text())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return cfg["preset"], cfg["seed"], rows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    by_preset: dict[str, list] = defaultdict(list)
    for run in args.runs:
        if (run / "metrics.jsonl").is_file():
            preset, seed, rows = load(run)
            by_preset[preset].append((seed, rows))
    summary = {}
    for preset, runs in sorted(by_preset.items()):
        final = np.array([rows[-1]["eval_success_rate"] for _, rows in runs])
        initial = np.array([rows[0]["eval_success_rate"] for _, rows in runs])
        wall = np.array([rows[-1]["wall_s"] for _, rows in runs])
        # Area under the success curve, normalized by the budget (trapezoid over the eval points): sample efficiency.
        auc = np.array([np.trapezoid([r["eval_success_rate"] for r in rows], [r["env_steps"] for r in rows])
                        / rows[-1]["env_steps"] for _, rows in runs])
        summary[preset] = {
            "seeds": sorted(s for s, _ in runs), "env_steps": runs[0][1][-1]["env_steps"],
            "final_success_mean": float(final.mean()), "final_success_std": float(final.std()),
            "final_success_per_seed": final.tolist(), "initial_success_mean": float(initial.mean()),
            "wall_s_mean": float(wall.mean()), "auc_mean": float(auc.mean()), "auc_std": float(auc.std()),
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    lines = ["| preset | seeds | env steps | eval success at 0 | final eval success (mean ± std) | per seed | "
             "area under the curve (mean ± std) | wall s |",
             "|---|---|---:|---:|---:|---|---:|---:|"]
    for preset, s in summary.items():
        lines.append(f"| {preset} | {len(s['seeds'])} | {s['env_steps']} | {s['initial_success_mean']:.3f} | "
                     f"{s['final_success_mean']:.3f} ± {s['final_success_std']:.3f} | "
                     f"{', '.join(f'{x:.2f}' for x in s['final_success_per_seed'])} | "
                     f"{s['auc_mean']:.3f} ± {s['auc_std']:.3f} | {s['wall_s_mean']:.0f} |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for preset, runs in sorted(by_preset.items()):
        steps = np.array([r["env_steps"] for r in runs[0][1]])
        curves = np.array([[r["eval_success_rate"] for r in rows][: len(steps)] for _, rows in runs])
        mean, std = curves.mean(0), curves.std(0)
        ax.plot(steps, mean, label=f"{preset} (n={len(runs)})")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval success rate (exploration off)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out.with_suffix(".png"), dpi=120)


if __name__ == "__main__":
    main()
