"""`lerobot-dfx report`: learning curves and tables of finetune runs over seeds, with intervals and comparisons.

    lerobot-dfx report --runs=outputs/sweeps/builtin_main --out=docs/results/builtin_main [--baseline=vanilla]

Finds every finished run folder under --runs (a folder with metrics.jsonl, summary.json and the sweep's sweep_run.json
or the run's run_config.json, for its task, seed and label;
`lerobot-dfx sweep` makes them; unfinished runs are skipped with a warning), groups them by task and method (the
sweep's label, else the preset) and writes to --out:

- `<task>.png`: eval success (or return, for dense-reward tasks) vs env steps, the interquartile mean (IQM) over
  seeds per eval point with its 95% stratified-bootstrap interval shaded, next to the success of the collected
  (training) episodes: what the exploration itself achieved;
- `report.md`: per task a table of the final eval score, the area under the eval curve (the curve's average over
  the budget: sample efficiency), the env steps to reach `threshold` success (mean over the seeds that reach it,
  and how many do) and the success rate of the collected episodes over the run, each mean ± std over seeds, and
  for the final score and the AUC the IQM over seeds with rliable's 95% stratified-bootstrap interval;
  then, where the task has the --baseline method, a "vs <baseline>" table: per method the probability of
  improvement P(method > baseline) (rliable, with its interval), the paired per-seed difference method - baseline
  on the seeds both ran (same seed: same initial networks and eval episodes) with a 95% percentile-bootstrap
  interval, on the final score and on the AUC, and the ratio of env steps to threshold;
- `report.json`: the same numbers, per seed too; `runs/`: a copy of each run's metrics and config (with --copy_runs;
  a run already in its place there is not copied onto itself).

Std is the sample standard deviation over seeds (ddof 1; 0 for a single seed); one seed gives degenerate
intervals [x, x], marked so in report.md. Every bootstrap uses --bootstrap_reps resamples and --seed: the same
numbers every time. Curves are compared on the eval points every seed of a method has, up to the smallest budget
of all runs of the task (or --max_env_steps).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import at_least, in_range, output_folder, recheck, require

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
    # Each method is compared with this one where a task has it (P(improvement), paired per-seed differences).
    baseline: str = "vanilla"
    # Bootstrap resamples of every interval (rliable's stratified bootstrap and the paired one).
    bootstrap_reps: int = 2000
    # Seed of those resamples (fixed: the same report every time).
    seed: int = 0

    def __post_init__(self):
        require(self, "runs", not (self.runs and Path(self.runs).expanduser().is_file()),
                "a folder holding run folders, not a file")
        output_folder(self, "out")
        in_range(self, "threshold", 0, 1, low_open=True)
        at_least(self, "max_env_steps", 0)  # 0: the smallest final budget
        at_least(self, "bootstrap_reps", 1)
        at_least(self, "seed", 0)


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
        record = folder / "sweep_run.json"
        # A run's task, seed and label: the sweep's record of it, else the run's own config.
        source = record if record.is_file() else folder / "run_config.json"
        if not source.is_file():
            continue
        if not (folder / "summary.json").is_file():  # still running, or crashed: its curve is not the budget's
            log.warning("skipping %s: no summary.json (unfinished run)", folder)
            continue
        cfg = json.loads(source.read_text())
        label = cfg["label"] if source == record else (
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


def _rliable():
    """rliable's library and metrics modules (imported on first use: arch and statsmodels take ~3 s to import).
    Its bootstrap logs one INFO line per call through absl: kept out of the CLI's INFO log."""
    from rliable import library, metrics

    logging.getLogger("absl").setLevel(logging.WARNING)
    return library, metrics


@contextmanager
def seeded_global_rng(seed: int):
    """rliable 1.2.0's stratified bootstraps draw their resampling indices from NumPy's *global* RNG
    (np.random.choice; the `random_state` argument only seeds arch's unused generator, and warns): seed the global
    RNG for a reproducible interval, and give the caller's RNG state back afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed per side; rliable's aggregate_iqm)."""
    return float(_rliable()[1].aggregate_iqm(np.asarray(x, dtype=float)))


def bootstrap_iqm(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over seeds of each column of `scores` [seeds, columns] (a column: one task, or one eval point of a
    curve) and its 95% stratified percentile-bootstrap interval (rliable: seeds resampled with replacement within
    each column). Returns (iqm, low, high), one value per column; one seed gives the degenerate [x, x]."""
    from scipy.stats import trim_mean

    library, _ = _rliable()
    scores = np.asarray(scores, dtype=float)
    with seeded_global_rng(seed):
        point, interval = library.get_interval_estimates(
            {"x": scores}, lambda s: trim_mean(s, 0.25, axis=0), reps=reps)
    return point["x"], interval["x"][0], interval["x"][1]


def iqm_interval(x: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% stratified-bootstrap interval (rliable) of the IQM of per-seed scores x (one task: a [seeds, 1] matrix)."""
    _, low, high = bootstrap_iqm(np.asarray(x, dtype=float).reshape(-1, 1), reps, seed)
    return float(low[0]), float(high[0])


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int = 2000,
                               seed: int = 0) -> tuple[float, tuple[float, float]]:
    """P(X > Y): the chance that a random seed of method X scores above a random seed of Y (ties count half; the
    Mann-Whitney U statistic over all pairs), with rliable's 95% interval (the seeds of X and of Y resampled
    independently). Does not need the same seeds; identical samples give 0.5."""
    library, metrics = _rliable()
    x, y = (np.asarray(a, dtype=float).reshape(-1, 1) for a in (x, y))
    with seeded_global_rng(seed):
        point, interval = library.get_interval_estimates(
            {"p": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=reps)
    return float(point["p"][0]), (float(interval["p"][0, 0]), float(interval["p"][1, 0]))


def paired_differences(seeds_x: list[int], x: list[float], seeds_y: list[int],
                       y: list[float]) -> tuple[list[int], np.ndarray]:
    """x - y on the seeds both methods ran. The same seed means the same initial networks and the same eval
    episodes (common random numbers), so the per-seed difference cancels what the seed alone decides."""
    by_seed = dict(zip(seeds_y, y, strict=True))
    common = [s for s in seeds_x if s in by_seed]
    xs = dict(zip(seeds_x, x, strict=True))
    return common, np.array([xs[s] - by_seed[s] for s in common], dtype=float)


def mean_interval(d: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float | None, tuple | None]:
    """Mean of d and its 95% percentile-bootstrap interval (seeds resampled with replacement; fixed RNG).
    None for no data; one value gives the degenerate [d, d]."""
    d = np.asarray(d, dtype=float)
    if len(d) == 0:
        return None, None
    means = d[np.random.default_rng(seed).integers(0, len(d), (reps, len(d)))].mean(axis=1)  # one resample per row
    return float(d.mean()), (float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5)))


def steps_ratio(method: dict, baseline: dict) -> float | None:
    """Env steps to threshold of the method over the baseline's (each the mean over its seeds that reach it; < 1:
    the method gets there sooner). None where either has no seed reaching it, or on return tasks."""
    a, b = method.get("steps_to_threshold_mean"), baseline.get("steps_to_threshold_mean")
    return a / b if a is not None and b else None


def compare_methods(method: dict, baseline: dict, reps: int = 2000, seed: int = 0) -> dict:
    """A method's summary (summarize_method) against a baseline's: P(improvement) and the paired per-seed
    difference, on the final score and on the AUC, and the steps-to-threshold ratio."""
    out = {}
    for metric in ("final", "auc"):
        p, p_ci = probability_of_improvement(method[metric], baseline[metric], reps, seed)
        seeds, diff = paired_differences(method["seeds"], method[metric], baseline["seeds"], baseline[metric])
        mean, ci = mean_interval(diff, reps, seed)
        out[metric] = {"p_improvement": p, "p_improvement_ci95": p_ci, "paired_seeds": seeds,
                       "paired_diff": diff.tolist(), "paired_diff_mean": mean, "paired_diff_ci95": ci}
    if "steps_to_threshold" in method and "steps_to_threshold" in baseline:
        out.update(steps_to_threshold_ratio=steps_ratio(method, baseline), reached=method["reached"],
                   baseline_reached=baseline["reached"])
    return out


def curve_on(rows: list[dict], steps: np.ndarray, key: str) -> np.ndarray:
    """The values of `key` at `steps` (NaN where missing; the collection success before any episode ended too)."""
    by_step = {r["env_steps"]: None if key == "train_success_rate" and r.get("train_episodes") == 0 else r.get(key)
               for r in rows}
    return np.array([np.nan if by_step.get(s) is None else float(by_step[s]) for s in steps])


def summarize_method(runs: list[RunCurve], key: str, budget: int, threshold: float, reps: int = 2000,
                     seed: int = 0) -> dict:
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
    # One stratified bootstrap over the columns [final, AUC, each eval point] (rliable resamples the seeds of each
    # column independently, so each interval is the one of its own column; ~1 s of resampling, not three).
    mid, low, high = bootstrap_iqm(np.column_stack([final, auc, curves]), reps, seed)
    out = {"seeds": [run.seed for run in runs], "env_steps": steps.tolist(), "curve_mean": curves.mean(0).tolist(),
           "curve_std": [(_std(c)) for c in curves.T], "curve_iqm": mid[2:].tolist(),
           "curve_iqm_ci95": [low[2:].tolist(), high[2:].tolist()],
           "final": final.tolist(), "final_mean": float(final.mean()),
           "final_std": _std(final), "auc": auc.tolist(), "auc_mean": float(auc.mean()), "auc_std": _std(auc),
           "collect_curve_mean": [float(np.nanmean(c)) if np.isfinite(c).any() else None for c in collect.T],
           "collect_final": collect[:, -1].tolist(),
           "collect_final_mean": float(np.nanmean(collect[:, -1])), "collect_final_std": _std(collect[:, -1]),
           "final_iqm": float(mid[0]), "final_iqm_ci95": (float(low[0]), float(high[0])), "auc_iqm": float(mid[1]),
           "auc_iqm_ci95": (float(low[1]), float(high[1]))}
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
    head = [f"| method | seeds | final {score} | final IQM [95% stratified-bootstrap CI] | AUC ({score}, mean over the budget) |"
            " AUC IQM [95% CI] |"]
    sep = ["|---|---:|---:|---:|---:|---:|"]
    if key == "eval_success_rate":
        head[0] += f" env steps to {threshold:.0%} (seeds reaching it) |"
        sep[0] += "---:|"
    head[0] += " success of the collected episodes |"
    sep[0] += "---:|"
    lines = [f"**{task}** ({methods[next(iter(methods))]['env_steps'][-1]} env steps)", "", *head, *sep]
    for label, s in methods.items():
        n = len(s["seeds"])
        row = (f"| {label} | {n} | {s['final_mean']:.3f} ± {s['final_std']:.3f} | "
               f"{_ci(s['final_iqm'], s['final_iqm_ci95'], n)} | {s['auc_mean']:.3f} ± {s['auc_std']:.3f} | "
               f"{_ci(s['auc_iqm'], s['auc_iqm_ci95'], n)} |")
        if key == "eval_success_rate":
            mean = s["steps_to_threshold_mean"]
            row += (f" {mean:.0f} ± {s['steps_to_threshold_std']:.0f} ({s['reached']}) |" if mean is not None
                    else f" not reached ({s['reached']}) |")
        row += f" {s['collect_final_mean']:.3f} ± {s['collect_final_std']:.3f} |"
        lines.append(row)
    return "\n".join(lines)


def _ci(value: float | None, ci, n: int, signed: bool = False) -> str:
    """'0.412 [0.300, 0.520]', marked degenerate where one seed (or one pair) leaves no spread to resample."""
    if value is None:
        return "n/a (no paired seeds)"
    fmt = "{:+.3f}" if signed else "{:.3f}"
    text = f"{fmt.format(value)} [{fmt.format(ci[0])}, {fmt.format(ci[1])}]"
    return text + (" (1 seed: degenerate)" if n < 2 else "")


def _ratio_cell(c: dict) -> str:
    ratio = c["steps_to_threshold_ratio"]
    reached = f"({c['reached']} vs {c['baseline_reached']} seeds reach it)"
    return f" {ratio:.2f} {reached} |" if ratio is not None else f" n/a {reached} |"


def comparison_table(task: str, methods: dict[str, dict], baseline: str, key: str, threshold: float) -> str:
    """The "vs <baseline>" table of one task: P(improvement), paired differences, steps-to-threshold ratio."""
    head = ("| method | seeds paired | P(improvement) final [95% CI] | P(improvement) AUC [95% CI] | "
            "paired diff final [95% CI] | paired diff AUC [95% CI] |")
    sep = "|---|---:|---:|---:|---:|---:|"
    if key == "eval_success_rate":
        head += f" env steps to {threshold:.0%}: ratio to {baseline} |"
        sep += "---:|"
    n_base = len(methods[baseline]["seeds"])
    lines = [f"**{task}: vs {baseline}** (P(improvement): P(method seed > {baseline} seed); paired diff: method - "
             f"{baseline} on the same seeds)", "", head, sep]
    for label, s in methods.items():
        if label == baseline:
            continue
        c, n = s["vs_baseline"], min(len(s["seeds"]), n_base)
        f, a = c["final"], c["auc"]
        row = (f"| {label} | {len(f['paired_seeds'])} | {_ci(f['p_improvement'], f['p_improvement_ci95'], n)} | "
               f"{_ci(a['p_improvement'], a['p_improvement_ci95'], n)} | "
               f"{_ci(f['paired_diff_mean'], f['paired_diff_ci95'], len(f['paired_seeds']), signed=True)} | "
               f"{_ci(a['paired_diff_mean'], a['paired_diff_ci95'], len(a['paired_seeds']), signed=True)} |")
        lines.append(row + (_ratio_cell(c) if key == "eval_success_rate" else ""))
    return "\n".join(lines)


def plot_task(task: str, methods: dict[str, dict], key: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    for label, s in methods.items():
        steps, mid = np.array(s["env_steps"]), np.array(s["curve_iqm"], dtype=float)
        low, high = (np.array(b, dtype=float) for b in s["curve_iqm_ci95"])
        (line,) = ax.plot(steps, mid, marker="o", ms=3, label=f"{label} (n={len(s['seeds'])})")
        ax.fill_between(steps, low, high, alpha=0.15, color=line.get_color())
        bx.plot(steps, np.array(s["collect_curve_mean"], dtype=float), marker="o", ms=3, color=line.get_color(), label=label)
    ax.set_title(f"{task}: evaluation (exploration off)\nIQM over seeds, shaded: 95% stratified-bootstrap CI",
                 fontsize=10)
    ax.set_ylabel("eval return" if key == "eval_return" else "eval success rate")
    bx.set_title("collected episodes: success so far (mean over seeds)", fontsize=10)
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


def _group(runs: list[RunCurve]) -> dict[str, dict[str, list[RunCurve]]]:
    """task -> label -> runs sorted by seed; one run per seed (paired comparisons match runs by seed)."""
    grouped: dict[str, dict[str, list[RunCurve]]] = defaultdict(lambda: defaultdict(list))
    seen: dict[tuple, Path] = {}
    for run in runs:
        if (first := seen.setdefault((run.task, run.label, run.seed), run.folder)) != run.folder:
            raise ConfigError(f"two runs of {run.task}/{run.label} seed {run.seed}: {first} and {run.folder}; "
                              "keep one (a report's runs/ copy under --runs counts twice)")
        grouped[run.task][run.label].append(run)
    return {task: {label: sorted(group, key=lambda r: r.seed) for label, group in labels.items()}
            for task, labels in grouped.items()}


def _copy_dest(out: Path, run: RunCurve) -> Path:
    return out / "runs" / run.task / run.label / f"s{run.seed}"


def check_copy_targets(runs: list[RunCurve], root: Path, out: Path) -> None:
    """--copy_runs must not write copies among the runs it reports (the next report would find each twice). A run
    already at its copy's place (a report of <out>/runs written earlier) is left as it is: not copied onto itself."""
    for run in runs:
        dest = _copy_dest(out, run).resolve()
        if dest != run.folder.resolve() and dest.is_relative_to(root.resolve()):
            raise ConfigError(f"--copy_runs=true would copy {run.folder} to {dest}, inside --runs={root}: the next "
                              "report would count it twice; pass --copy_runs=false or an --out outside --runs")


def copy_run_files(runs: list[RunCurve], out: Path) -> None:
    for run in runs:
        dest = _copy_dest(out, run)
        if dest.resolve() == run.folder.resolve():  # already there: never copy a run onto itself
            continue
        dest.mkdir(parents=True, exist_ok=True)
        for name in RUN_FILES:
            if (run.folder / name).is_file():
                shutil.copy2(run.folder / name, dest / name)


def summarize_task(groups: dict[str, list[RunCurve]], key: str, cfg: ReportConfig) -> dict[str, dict]:
    """Every method's summary of one task, each with its comparison to the baseline where the task has one."""
    budget = cfg.max_env_steps or min(run.rows[-1]["env_steps"] for group in groups.values() for run in group)
    methods = {label: summarize_method(groups[label], key, budget, cfg.threshold, cfg.bootstrap_reps, cfg.seed)
               for label in _ordered(groups, cfg.order)}
    if cfg.baseline in methods:
        for label, summary in methods.items():
            if label != cfg.baseline:
                summary["vs_baseline"] = {"baseline": cfg.baseline, **compare_methods(
                    summary, methods[cfg.baseline], cfg.bootstrap_reps, cfg.seed)}
    return methods


def task_section(task: str, methods: dict[str, dict], key: str, cfg: ReportConfig) -> str:
    text = markdown_table(task, methods, key, cfg.threshold)
    if cfg.baseline in methods and len(methods) > 1:  # no baseline in this task: no comparison table
        text += "\n\n" + comparison_table(task, methods, cfg.baseline, key, cfg.threshold)
    return text + f"\n\n![{task}]({task}.png)\n"


INPUTS_FILE = "report_inputs.sha256"  # beside report.json: what it was computed from (report(unchanged_ok=True))


def report_inputs(runs: list[RunCurve], cfg: ReportConfig) -> str:
    """A fingerprint of what a report is computed from: every run's files that the report reads, the report's
    settings (not where it goes) and this module's code."""
    digest = hashlib.sha256(Path(__file__).read_bytes())
    settings = {k: v for k, v in asdict(cfg).items() if k not in ("runs", "out", "copy_runs")}
    digest.update(json.dumps(settings, sort_keys=True).encode())
    for run in sorted(runs, key=lambda r: str(r.folder)):
        digest.update(f"{run.task}/{run.label}/s{run.seed}".encode())
        for name in RUN_FILES:
            if (run.folder / name).is_file():
                digest.update(name.encode() + (run.folder / name).read_bytes())
    return digest.hexdigest()


def report(cfg: ReportConfig, unchanged_ok: bool = False) -> dict:
    """The report of cfg.runs into cfg.out; with unchanged_ok, nothing is rewritten where cfg.out's report was
    computed from the same runs, settings and code (`claims` re-runs each folder's report this way)."""
    root, out = Path(cfg.runs), Path(cfg.out)
    if not root.is_dir():
        raise ConfigError(f"--runs: no such folder {root}")
    if not cfg.out:
        raise ConfigError("--out=<folder> is required (e.g. docs/results/<experiment>)")
    recheck(cfg)  # a config changed after it was made
    runs = find_runs(root)
    if not runs:
        raise ConfigError(f"no finetune runs under {root} (a run folder holds metrics.jsonl and run_config.json or a "
                          "sweep's sweep_run.json)")
    inputs = report_inputs(runs, cfg)
    if unchanged_ok and not cfg.copy_runs and (out / "report.json").is_file() and (out / "report.md").is_file() \
            and (out / INPUTS_FILE).is_file() and (out / INPUTS_FILE).read_text().strip() == inputs:
        log.info("%s: report up to date (the same %d runs, settings and code)", out, len(runs))
        return {"out": str(out), "tasks": sorted(json.loads((out / "report.json").read_text())), "runs": len(runs),
                "markdown": (out / "report.md").read_text(), "unchanged": True}
    grouped = _group(runs)
    if cfg.copy_runs:
        check_copy_targets(runs, root, out)
    out.mkdir(parents=True, exist_ok=True)
    result, sections = {}, []
    for task in sorted(grouped):
        key = metric_key(task)
        result[task] = methods = summarize_task(grouped[task], key, cfg)
        plot_task(task, methods, key, out / f"{task}.png")
        sections.append(task_section(task, methods, key, cfg))
    if cfg.copy_runs:
        copy_run_files(runs, out)
    (out / "report.json").write_text(json.dumps(result, indent=2))
    (out / "report.md").write_text("\n".join(sections))
    (out / INPUTS_FILE).write_text(inputs + "\n")
    return {"out": str(out), "tasks": sorted(result), "runs": len(runs), "markdown": "\n".join(sections)}
