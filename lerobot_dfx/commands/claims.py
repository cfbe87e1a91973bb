"""`lerobot-dfx claims`: judge the paper's claims on the committed results, in one command.

    lerobot-dfx claims --spec=configs/claims.yaml --out=docs/results/claims.md

The spec (YAML) lists result folders (`docs/results/<experiment>/`, holding runs under
`runs/<task>/<label>/s<seed>/`, as `report --copy_runs=true` writes them) and claims (a method against a baseline,
on the AUC and/or the final score). The command first re-runs `report` on each folder's `runs/` (out: the folder
itself, copy_runs false; a folder whose report was computed from the same runs, settings and report code, as its
`report_inputs.sha256` records, keeps it: builtin_compare's 115 runs took minutes to re-report), then judges every claim on every task of its folders from the reports' per-seed
numbers, and writes `claims.md` (a table per claim: per task, comparison and metric the seeds paired, the effect,
P(improvement) and the verdict) and a short table to paste into a README (`claims_summary.md`, next to it).

Effect: the mean over the seeds both methods ran of the per-seed difference method - baseline (the same seed means
the same initial networks and eval episodes: common random numbers), with a 95% percentile-bootstrap interval over
those seeds. P(improvement): P(a seed of the method scores above a seed of the baseline), rliable's, with its
stratified-bootstrap interval.

Verdict rule (on the effect's 95% interval [lo, hi]):
- "supported": the interval lies entirely on the claimed side of 0 (lo > 0 for direction greater, hi < 0 for less);
- "contradicted": it lies entirely on the other side (hi < 0 for greater, lo > 0 for less);
- "not shown": otherwise, or with fewer than `min_seeds` paired seeds (one seed's interval is degenerate);
- "not run": either method (or the folder, or the task) has no runs there.
Direction no_difference (e.g. "M saturates"): "supported" where the interval lies within [-margin, +margin],
"contradicted" where it lies entirely outside it (lo > margin or hi < -margin), "not shown" otherwise.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import (
    FieldError,
    at_least,
    config_mapping,
    in_range,
    non_negative,
    one_of,
    output_file,
    recheck,
    require,
    unwritable,
)

log = logging.getLogger(__name__)

DIRECTIONS = ("greater", "less", "no_difference")
METRICS = ("auc", "final")
VERDICT_RULE = (
    "Verdict rule, on the 95% interval [lo, hi] of the paired per-seed difference method - baseline: "
    "**supported** where it lies entirely on the claimed side of 0 (lo > 0 for a claimed gain, hi < 0 for a claimed "
    "loss), **contradicted** where it lies entirely on the other side, **not shown** otherwise (or with fewer than "
    "{min_seeds} paired seeds: a percentile bootstrap over so few seeds is too narrow to trust), **not run** where either method has no runs "
    "there. A claim of no difference is supported where the interval lies within ±margin, contradicted where it "
    "lies entirely outside it.")


@dataclass
class ClaimsConfig:
    # The claims and the result folders they are judged on (YAML, e.g. configs/claims.yaml).
    spec: str = "configs/claims.yaml"
    # The claims' tables (Markdown).
    out: str = "docs/results/claims.md"
    # A short table (claim | task | effect [CI] | verdict) to paste into a README ("": claims_summary.md next to --out).
    summary_out: str = ""
    # Re-run `report` on each result folder's runs/ first (rewrites its report.md, report.json and plots).
    rerun_reports: bool = True
    # Bootstrap resamples of every interval (rliable's stratified bootstrap and the paired one).
    bootstrap_reps: int = 2000
    # Seed of those resamples (fixed: the same verdicts every time).
    seed: int = 0

    def __post_init__(self):
        output_file(self, "out")
        output_file(self, "summary_out")
        at_least(self, "bootstrap_reps", 1)
        at_least(self, "seed", 0)


def _labels(value) -> list[str] | None:
    """A label or a list of labels as a list (None if it is neither)."""
    value = [value] if isinstance(value, str) else value
    ok = isinstance(value, list) and value and all(isinstance(v, str) and v.strip() for v in value)
    return list(value) if ok else None


@dataclass
class Claim:
    # What is claimed, in words (the table's title).
    name: str
    # The method(s) the claim is about, and the baseline(s) each is compared with (every pair is judged).
    method: list[str]
    baseline: list[str]
    # greater: method above baseline; less: below; no_difference: within ±margin.
    direction: str = "greater"
    metrics: list[str] = field(default_factory=lambda: list(METRICS))
    # no_difference only: the largest |effect| (in score units, e.g. success rate) that counts as no difference.
    margin: float = 0.0
    # The result folders (names or paths from the spec's results) it is judged on; empty: all of them.
    results: list[str] = field(default_factory=list)
    # The tasks it is judged on; empty: every task of those folders.
    tasks: list[str] = field(default_factory=list)
    # What the design cannot separate (e.g. a confound), printed with the claim's table and marked in the summary.
    caveat: str = ""

    def __post_init__(self):
        require(self, "name", isinstance(self.name, str) and bool(self.name.strip()), "a non-empty string")
        for name in ("method", "baseline"):
            require(self, name, _labels(getattr(self, name)) is not None, "a method label or a list of labels")
            setattr(self, name, _labels(getattr(self, name)))
        one_of(self, "direction", DIRECTIONS)
        require(self, "caveat", isinstance(self.caveat, str), "a string")
        require(self, "metrics", isinstance(self.metrics, list) and bool(self.metrics)
                and set(self.metrics) <= set(METRICS), "a non-empty list of " + ", ".join(METRICS))
        non_negative(self, "margin")
        require(self, "margin", self.direction != "no_difference" or self.margin > 0,
                "a number > 0 for direction no_difference")
        for name in ("results", "tasks"):
            require(self, name, isinstance(getattr(self, name), list), "a list")


@dataclass
class ClaimsSpec:
    # Result folders, each holding runs/<task>/<label>/s<seed>/ (a missing one: its claims are "not run").
    results: list[str]
    claims: list[Claim]
    # Fewer paired seeds than this: "not shown" whatever the interval (a percentile bootstrap over 2-4 seeds is
    # too narrow: with 2 seeds its interval is the range of two numbers).
    min_seeds: int = 5
    # The report's threshold (env steps to this success rate) when it is re-run.
    threshold: float = 0.8

    def __post_init__(self):
        require(self, "results", _labels(self.results) is not None, "a non-empty list of result folders")
        require(self, "claims", isinstance(self.claims, list) and bool(self.claims), "a non-empty list of claims")
        at_least(self, "min_seeds", 1)
        in_range(self, "threshold", 0, 1, low_open=True)  # the report's own check, named in the spec

    def folders(self, claim: Claim) -> list[str]:
        """The claim's result folders (all, where it names none); a name is a folder's last path part."""
        return [r for r in self.results if not claim.results or r in claim.results or Path(r).name in claim.results]


def _build(cls, data, where: str):
    """A dataclass from a YAML mapping, with one-line ConfigErrors naming where and which field is wrong."""
    names = [f.name for f in dataclasses.fields(cls)]
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping with keys {', '.join(names)}; got {type(data).__name__}")
    if unknown := [k for k in data if k not in names]:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; expected one of {', '.join(names)}")
    required = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING]
    if missing := [k for k in required if k not in data]:
        raise ConfigError(f"{where}: missing field {missing[0]!r}")
    try:
        return cls(**data)
    except FieldError as err:
        raise ConfigError(err.message(f"{where}: ")) from None


def load_spec(path: Path) -> ClaimsSpec:
    data = config_mapping(path, [f.name for f in dataclasses.fields(ClaimsSpec)])
    spec = _build(ClaimsSpec, data, str(path))
    spec.claims = [_build(Claim, c, f"{path}: claims[{i}]" + (f" ({c['name']!r})" if isinstance(c, dict)
                                                                 and "name" in c else ""))
                   for i, c in enumerate(spec.claims)]
    known = set(spec.results) | {Path(r).name for r in spec.results}
    for i, claim in enumerate(spec.claims):
        if bad := [r for r in claim.results if r not in known]:
            raise ConfigError(f"{path}: claims[{i}] ({claim.name!r}): results={bad[0]!r} is not one of the spec's "
                              f"results ({', '.join(spec.results)})")
    return spec


def verdict(ci, direction: str, margin: float = 0.0, seeds: int = 5, min_seeds: int = 5) -> str:
    """The verdict of one effect interval (see the module docstring)."""
    if ci is None or seeds < min_seeds:
        return "not shown"
    lo, hi = ci
    if direction == "no_difference":
        if -margin <= lo and hi <= margin:
            return "supported"
        return "contradicted" if lo > margin or hi < -margin else "not shown"
    if direction == "less":  # mirror: a claimed loss is a claimed gain of -effect
        lo, hi = -hi, -lo
    if lo > 0:
        return "supported"
    return "contradicted" if hi < 0 else "not shown"


def load_reports(spec: ClaimsSpec, cfg: ClaimsConfig) -> dict[str, dict | None]:
    """Each result folder's report (task -> label -> summary), re-running it first; None where it has no runs."""
    from lerobot_dfx.commands.report import ReportConfig, report

    reports = {}
    for folder in map(Path, spec.results):
        if cfg.rerun_reports and (folder / "runs").is_dir():
            try:
                report(ReportConfig(runs=str(folder / "runs"), out=str(folder), copy_runs=False,
                                    threshold=spec.threshold, bootstrap_reps=cfg.bootstrap_reps, seed=cfg.seed),
                       unchanged_ok=True)  # a folder whose runs did not change keeps its report (minutes saved)
            except ConfigError as err:
                if "no finetune runs" not in str(err):
                    raise
        path = folder / "report.json"
        reports[str(folder)] = json.loads(path.read_text()) if path.is_file() else None
        if reports[str(folder)] is None:
            log.warning("%s: no runs (no report.json); its claims are 'not run'", folder)
    return reports


def check_result_folders(spec: ClaimsSpec, cfg: ClaimsConfig, spec_path: Path) -> None:
    """Each result folder whose report is re-run can be written into (found now, not after other folders' reports
    were rewritten)."""
    for folder in spec.results:
        if cfg.rerun_reports and (Path(folder) / "runs").is_dir() and (why := unwritable(folder)) is not None:
            raise ConfigError(f"{spec_path}: results folder {folder} cannot be written, so its report cannot be re-run "
                              f"({why}); pass --rerun_reports=false to judge its report.json as it is")


def claim_cells(claim: Claim, spec: ClaimsSpec, reports: dict) -> list[tuple[str, str]]:
    """(folder, task) pairs a claim is judged on: its tasks in each of its folders that has them (a task no
    folder has: one "not run" cell), or, where it names no tasks, every task of each folder (a folder without
    runs: one "not run" cell)."""
    folders = spec.folders(claim)
    if claim.tasks:
        cells = [(f, t) for t in claim.tasks for f in folders if t in (reports.get(f) or {})]
        return cells + [(folders[0] if len(folders) == 1 else "-", t) for t in claim.tasks
                        if not any(task == t for _, task in cells)]
    return [(f, t) for f in folders for t in (sorted(reports[f]) if reports.get(f) else ["-"])]


def _missing(reports: dict, folder: str, task: str, method: str, base: str) -> str:
    """Why a comparison cannot be made there ("" where it can)."""
    if folder == "-":
        return f"no {task} runs in its result folders"
    if not reports.get(folder):
        return f"no runs in {folder}"
    if task not in reports[folder]:
        return f"no {task} runs"
    absent = [m for m in (method, base) if m not in reports[folder][task]]
    return f"no runs of {', '.join(absent)}" if absent else ""


def judge(claim: Claim, cells: list, reports: dict, spec: ClaimsSpec, cfg: ClaimsConfig) -> list[dict]:
    """One row per (folder, task) cell, method/baseline pair and metric."""
    from lerobot_dfx.commands.report import compare_methods

    rows = []
    for (folder, task), (method, base) in itertools.product(cells, itertools.product(claim.method, claim.baseline)):
        methods = (reports.get(folder) or {}).get(task, {})
        missing = _missing(reports, folder, task, method, base)
        cmp = None if missing else compare_methods(methods[method], methods[base], cfg.bootstrap_reps, cfg.seed)
        for metric in claim.metrics:
            row = {"claim": claim.name, "folder": folder, "task": task, "method": method, "baseline": base,
                   "metric": metric, "direction": claim.direction}
            if missing:
                rows.append({**row, "verdict": "not run", "missing": missing, "seeds_paired": 0})
                continue
            c = cmp[metric]
            n = len(c["paired_seeds"])
            rows.append({**row, "seeds_paired": n, "effect": c["paired_diff_mean"], "effect_ci95": c["paired_diff_ci95"],
                         "p_improvement": c["p_improvement"], "p_improvement_ci95": c["p_improvement_ci95"],
                         "n_min": min(len(methods[method]["seeds"]), len(methods[base]["seeds"])),
                         "verdict": verdict(c["paired_diff_ci95"], claim.direction, claim.margin, n, spec.min_seeds)})
    return rows


def _where(row: dict) -> str:
    return row["task"] if row["folder"] == "-" else f"{row['task']} ({Path(row['folder']).name})"


def _effect(row: dict) -> str:
    from lerobot_dfx.commands.report import _ci

    if row["verdict"] == "not run":
        return row["missing"]
    return _ci(row["effect"], row["effect_ci95"], row["seeds_paired"], signed=True)


def _p(row: dict) -> str:
    from lerobot_dfx.commands.report import _ci

    return "-" if row["verdict"] == "not run" else _ci(row["p_improvement"], row["p_improvement_ci95"], row["n_min"])


def _statement(claim: Claim) -> str:
    side = {"greater": "above", "less": "below", "no_difference": f"within ±{claim.margin:g} of"}[claim.direction]
    return (f"{' / '.join(claim.method)} {side} {' / '.join(claim.baseline)} on {' and '.join(claim.metrics)} "
            "(effect: method - baseline, paired over seeds)")


def claim_table(claim: Claim, rows: list[dict]) -> str:
    caveat = [f"**Caveat:** {claim.caveat}", ""] if claim.caveat else []
    lines = [f"## {claim.name}", "", _statement(claim), "", *caveat,
             "| claim | task (results) | comparison | metric | seeds paired | effect: paired mean diff [95% CI] | "
             "P(improvement) [95% CI] | verdict |", "|---|---|---|---|---:|---:|---:|---|"]
    lines += [f"| {claim.name} | {_where(r)} | {r['method']} vs {r['baseline']} | {r['metric']} | "
              f"{r['seeds_paired']} | {_effect(r)} | {_p(r)} | **{r['verdict']}** |" for r in rows]
    return "\n".join(lines)


def summary_table(claims: list[Claim], rows: dict[str, list[dict]]) -> str:
    lines = ["| claim | task | effect [95% CI] | verdict |", "|---|---|---|---|"]
    for claim in claims:
        pairs = len(claim.method) * len(claim.baseline) > 1
        for r in rows[claim.name]:
            name = claim.name + (f" ({r['method']} vs {r['baseline']})" if pairs else "")
            mark = "*" if claim.caveat and r["verdict"] != "not run" else ""
            lines.append(f"| {name} | {_where(r)} | {r['metric']} {_effect(r)} | {r['verdict']}{mark} |")
    notes = [f"\n\n\\* {c.name}: {c.caveat}" for c in claims if c.caveat]
    return "\n".join(lines) + "".join(notes)


def claims(cfg: ClaimsConfig) -> dict:
    spec_path = Path(cfg.spec)
    if not spec_path.is_file():
        raise ConfigError(f"--spec={cfg.spec}: no such file (expected a claims spec, e.g. configs/claims.yaml)")
    recheck(cfg)
    spec = load_spec(spec_path)
    check_result_folders(spec, cfg, spec_path)
    reports = load_reports(spec, cfg)
    rows = {c.name: judge(c, claim_cells(c, spec, reports), reports, spec, cfg) for c in spec.claims}
    rule = VERDICT_RULE.format(min_seeds=spec.min_seeds)
    head = (f"# Claims\n\nGenerated by `lerobot-dfx claims --spec={cfg.spec}` from the result folders "
            f"{', '.join(f'`{r}`' for r in spec.results)} (their reports re-run first); do not edit by hand.\n\n"
            "Effect: the mean over the seeds both methods ran of the per-seed difference method - baseline (same "
            "seed: same initial networks and eval episodes), with a 95% percentile-bootstrap interval over those "
            "seeds. P(improvement): P(a seed of the method scores above a seed of the baseline) (rliable), with its "
            f"95% stratified-bootstrap interval. AUC: the eval curve's average over the budget.\n\n{rule}\n")
    out = Path(cfg.out)
    summary_out = Path(cfg.summary_out) if cfg.summary_out else out.with_name("claims_summary.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    summary_out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(head + "\n" + "\n\n".join(claim_table(c, rows[c.name]) for c in spec.claims) + "\n")
    summary = summary_table(spec.claims, rows)
    summary_out.write_text(summary + f"\n\n{rule} Details: {out.name}.\n")
    return {"out": str(out), "summary_out": str(summary_out), "rows": [r for c in spec.claims for r in rows[c.name]],
            "summary": summary}
