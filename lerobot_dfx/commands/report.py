"""`lerobot-dfx report`: learning curves and tables of finetune runs, mean and std over seeds.

    lerobot-dfx report --runs=outputs/sweeps/builtin_main --out=docs/results/builtin_main

Finds every finished run folder under --runs (a folder with metrics.jsonl, run_config.json and summary.json;
`lerobot-dfx sweep` makes them; unfinished runs are skipped with a warning), groups them by task and method (the sweep's label, else the preset) and writes to --out:

- `<task>.png`: eval success (or return, for dense-reward tasks) vs env steps, mean and std over seeds, next to the
  success of the collected (training) episodes: what the exploration itself achieved;
- `report.md`: per task a table of the final eval score, the area under the eval curve (the curve's average over
  the budget: sample efficiency), the env steps to reach `threshold` success (mean over the seeds that reach it,
  and how many do) and the success rate of the collected episodes over the run, each mean ± std over seeds, and
  for the final score and the AUC the interquartile mean over seeds with a 95% percentile-bootstrap interval;
- `report.json`: the same numbers, per seed too; `runs/`: a copy of each run's metrics and config (with --copy_runs).

Std is the sample standard deviation over seeds (ddof 1; 0 for a single seed). Curves are compared on the eval
points every seed of a method has, up to the smallest budget of all runs of the task (or --max_env_steps).
"""

from __future__ import annotations

import json
import logging
import shutil
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import at_least, in_range, not_a_file, recheck, require

log = logging.getLogger(__name__)

RUN_FILES = ("metrics.csv", "metrics.jsonl", "run_config.json", "summary.json", "sweep_run.json")


@dataclass
class ReportConfig:
    # Folder holding run folders (searched recursively), e.g. a sweep's output_dir.
    runs: str = ""
    # Where the report goes (e.g. docs/results/<experiment>).
    out: str = ""
    # Success rate whose first crossing is reported (env steps to threshold).
    threshold: float = 0.8
    # Compare curves up to this many env steps (0: the smallest final budget among a task's runs).
    max_env_steps: int = 0
    # Copy each run's metrics and config files into <out>/runs/<task>/<label>/s<seed>/.
    copy_runs: bool = True
    # Method order in tables and plots (others follow alphabetically).
    order: list[str] = field(default_factory=lambda: ["dfexpense", "vanilla", "maxq", "e3b_state", "plan2explore"])

    def __post_init__(self):
        require(self, "runs", not (self.runs and Path(self.runs).expanduser().is_file()),
                "a folder holding run folders, not a file")
        not_a_file(self, "out")
        in_range(self, "threshold", 0, 1, low_open=True)
        at_least(self, "max_env_steps", 0)  # 0: the smallest final budget


@dataclass
class RunCurve:
    task: str
    label: str
    seed: int
    folder: Path
    rows: list[dict]


def find_runs(root: Path) -> list[RunCurve]:
    runs = []
    for metrics in sorted(root.rglob("metrics.jsonl")):
        folder = metrics.parent
        if not (folder / "run_config.json").is_file():
            continue
        if not (folder / "summary.json").is_file():  # still running, or crashed: its curve is not the budget's
            log.warning("skipping %s: no summary.json (unfinished run)", folder)
            continue
        cfg = json.loads((folder / "run_config.json").read_text())
        record = folder / "sweep_run.json"
        label = json.loads(record.read_text())["label"] if record.is_file() else (
            cfg["preset"] if cfg.get("algo", "dsrl") == "dsrl" else f"{cfg['algo']}_{cfg['preset']}")
        rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
        if rows:
            runs.append(RunCurve(cfg["task"], label, int(cfg["seed"]), folder, rows))
    return runs


def metric_key(task: str) -> str:
    from lerobot_dfx.envs import TASKS

    spec = TASKS.get(task)
    return "eval_return" if spec is not None and spec.metric == "return" else "eval_success_rate"


def _std(x: np.ndarray) -> float:
    return float(x.std(ddof=1)) if len(x) > 1 else 0.0


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (scipy's trim_mean with 25% cut per side, as rliable)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(x, dtype=float), 0.25))


def iqm_interval(x: np.ndarray, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the IQM over seeds (seeds resampled with replacement; fixed RNG)."""
    from scipy.stats import trim_mean

    x = np.asarray(x, dtype=float)
    samples = x[np.random.default_rng(seed).integers(0, len(x), (resamples, len(x)))]  # one resample per row
    stats = trim_mean(samples, 0.25, axis=1)
    return float(np.percentile(stats, 2.5)), float(np.percentile(stats, 97.5))


def curve_on(rows: list[dict], steps: np.ndarray, key: str) -> np.ndarray:
    """The values of `key` at `steps` (NaN where missing; the collection success before any episode ended too)."""
    by_step = {r["env_steps"]: None if key == "train_success_rate" and r.get("train_episodes") == 0 else r.get(key)
               for r in rows}
    return np.array([np.nan if by_step.get(s) is None else float(by_step[s]) for s in steps])


def summarize_method(runs: list[RunCurve], key: str, budget: int, threshold: float) -> dict:
    """The table row of one method: final score, AUC, steps to threshold, collection success, over seeds."""
    common = set.intersection(*({r["env_steps"] for r in run.rows if r["env_steps"] <= budget} for run in runs))
    steps = np.array(sorted(common))
    if len(steps) < 2:
        raise ConfigError(f"{runs[0].task}/{runs[0].label}: fewer than two eval points in common up to {budget} "
                          "env steps; cannot draw a curve")
    curves = np.stack([curve_on(run.rows, steps, key) for run in runs])  # [seeds, T]
    collect = np.stack([curve_on(run.rows, steps, "train_success_rate") for run in runs])
    final = curves[:, -1]
    auc = np.trapezoid(curves, steps, axis=1) / (steps[-1] - steps[0])
    out = {"seeds": [run.seed for run in runs], "env_steps": steps.tolist(), "curve_mean": curves.mean(0).tolist(),
           "curve_std": [(_std(c)) for c in curves.T], "final": final.tolist(), "final_mean": float(final.mean()),
           "final_std": _std(final), "auc": auc.tolist(), "auc_mean": float(auc.mean()), "auc_std": _std(auc),
           "collect_curve_mean": [float(np.nanmean(c)) if np.isfinite(c).any() else None for c in collect.T],
           "collect_final": collect[:, -1].tolist(),
           "collect_final_mean": float(np.nanmean(collect[:, -1])), "collect_final_std": _std(collect[:, -1]),
           "final_iqm": iqm(final), "final_iqm_ci95": iqm_interval(final), "auc_iqm": iqm(auc),
           "auc_iqm_ci95": iqm_interval(auc)}
    if key == "eval_success_rate":
        reached = [float(steps[np.argmax(c >= threshold)]) if (c >= threshold).any() else None for c in curves]
        hit = np.array([s for s in reached if s is not None])
        out.update(steps_to_threshold=reached, steps_to_threshold_mean=float(hit.mean()) if len(hit) else None,
                   steps_to_threshold_std=_std(hit) if len(hit) else None, reached=f"{len(hit)}/{len(runs)}")
    return out


def _ordered(labels, order) -> list[str]:
    first = [m for m in order if m in labels]
    return first + sorted(set(labels) - set(first))


def markdown_table(task: str, methods: dict[str, dict], key: str, threshold: float) -> str:
    score = "eval return" if key == "eval_return" else "eval success"
    head = [f"| method | seeds | final {score} | final IQM [95% bootstrap CI] | AUC ({score}, mean over the budget) |"
            " AUC IQM [95% CI] |"]
    sep = ["|---|---:|---:|---:|---:|---:|"]
    if key == "eval_success_rate":
        head[0] += f" env steps to {threshold:.0%} (seeds reaching it) |"
        sep[0] += "---:|"
    head[0] += " success of the collected episodes |"
    sep[0] += "---:|"
    lines = [f"**{task}** ({methods[next(iter(methods))]['env_steps'][-1]} env steps)", "", *head, *sep]
    for label, s in methods.items():
        ci, auc_ci = s["final_iqm_ci95"], s["auc_iqm_ci95"]
        row = (f"| {label} | {len(s['seeds'])} | {s['final_mean']:.3f} ± {s['final_std']:.3f} | "
               f"{s['final_iqm']:.3f} [{ci[0]:.3f}, {ci[1]:.3f}] | {s['auc_mean']:.3f} ± {s['auc_std']:.3f} | "
               f"{s['auc_iqm']:.3f} [{auc_ci[0]:.3f}, {auc_ci[1]:.3f}] |")
        if key == "eval_success_rate":
            mean = s["steps_to_threshold_mean"]
            row += (f" {mean:.0f} ± {s['steps_to_threshold_std']:.0f} ({s['reached']}) |" if mean is not None
                    else f" not reached ({s['reached']}) |")
        row += f" {s['collect_final_mean']:.3f} ± {s['collect_final_std']:.3f} |"
        lines.append(row)
    return "\n".join(lines)


def plot_task(task: str, methods: dict[str, dict], key: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    for label, s in methods.items():
        steps, mean, std = np.array(s["env_steps"]), np.array(s["curve_mean"]), np.array(s["curve_std"])
        (line,) = ax.plot(steps, mean, marker="o", ms=3, label=f"{label} (n={len(s['seeds'])})")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=line.get_color())
        bx.plot(steps, np.array(s["collect_curve_mean"], dtype=float), marker="o", ms=3, color=line.get_color(), label=label)
    ax.set_title(f"{task}: evaluation (exploration off), mean ± std over seeds")
    ax.set_ylabel("eval return" if key == "eval_return" else "eval success rate")
    bx.set_title("collected episodes: success so far (mean over seeds)")
    bx.set_ylabel("success rate of training episodes")
    for a in (ax, bx):
        a.set_xlabel("env steps")
        a.grid(alpha=0.3)
        if key != "eval_return" or a is bx:
            a.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(cfg: ReportConfig) -> dict:
    root, out = Path(cfg.runs), Path(cfg.out)
    if not root.is_dir():
        raise ConfigError(f"--runs: no such folder {root}")
    if not cfg.out:
        raise ConfigError("--out=<folder> is required (e.g. docs/results/<experiment>)")
    recheck(cfg)  # a config changed after it was made
    runs = find_runs(root)
    if not runs:
        raise ConfigError(f"no finetune runs under {root} (a run folder holds metrics.jsonl and run_config.json)")
    grouped: dict[str, dict[str, list[RunCurve]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        grouped[run.task][run.label].append(run)
    out.mkdir(parents=True, exist_ok=True)
    result, sections = {}, []
    for task in sorted(grouped):
        key = metric_key(task)
        budget = cfg.max_env_steps or min(run.rows[-1]["env_steps"] for group in grouped[task].values()
                                          for run in group)
        methods = {label: summarize_method(sorted(grouped[task][label], key=lambda r: r.seed), key, budget,
                                           cfg.threshold)
                   for label in _ordered(grouped[task], cfg.order)}
        result[task] = methods
        plot_task(task, methods, key, out / f"{task}.png")
        sections.append(markdown_table(task, methods, key, cfg.threshold) + f"\n\n![{task}]({task}.png)\n")
        if cfg.copy_runs:
            for label, group in grouped[task].items():
                for run in group:
                    dest = out / "runs" / task / label / f"s{run.seed}"
                    dest.mkdir(parents=True, exist_ok=True)
                    for name in RUN_FILES:
                        if (run.folder / name).is_file():
                            shutil.copy2(run.folder / name, dest / name)
    (out / "report.json").write_text(json.dumps(result, indent=2))
    (out / "report.md").write_text("\n".join(sections))
    return {"out": str(out), "tasks": sorted(result), "runs": len(runs), "markdown": "\n".join(sections)}
