"""`lerobot-dfx sweep`: a grid of finetune runs (tasks x presets x variants x seeds) from an experiment YAML,
as parallel processes, resumable.

    lerobot-dfx sweep --experiment=configs/experiments/builtin_main.yaml [--jobs=2] [--dry_run=true] [--only=maxq]
                      [--order=seeds]

An experiment file (see configs/experiments/):

    name: builtin_main
    output_dir: outputs/sweeps/builtin_main      # run folders: <output_dir>/<task>/<label>/s<seed>
    tasks:                                       # task -> finetune fields for that task (its base, budgets, ...)
      two_route: {base.path: outputs/bases/two_route}
    presets: [dfexpense, vanilla, maxq]
    seeds: [0, 1, 2]
    common: {total_env_steps: 12000}             # finetune fields for every run
    variants:                                    # optional ablation axis: name -> fields (label: <preset>_<name>)
      K2: {algorithm.ensemble_size: 2}

Fields are `lerobot-dfx finetune` fields, nested (`algorithm: {hidden: 64}`) or dotted (`algorithm.hidden: 64`). A run is
one `python -m lerobot_dfx finetune ...` process (one torch thread) logging to <output_dir>/logs/. A run is
finished when its folder holds summary.json and sweep_run.json with the same config: sweep_run.json keeps the
finetune config the run's arguments resolved to when it started (its --config_path file read then), and a run is
the same when its arguments resolve to that config now. So pinning a value the run already had (`eval_episodes:
100` in the experiment) keeps it finished, and an edit to the config file it points at that changes what it runs
makes it changed. Finished runs are skipped, so an interrupted sweep continues where it stopped; an unfinished run
that left a checkpoint continues from it (`finetune --resume=true`) instead of starting over. A finished run whose
config changed only by a larger total_env_steps is extended: it continues from its last checkpoint to the new
budget (its rows so far kept; its summary.json set aside as summary_<old budget>.json first, so an interrupted
extension resumes too). A finished run whose config changed otherwise is an error (its results are not
overwritten) unless --rerun_changed=true.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import (
    at_least,
    config_mapping,
    existing_file,
    one_of,
    output_folder,
    recheck,
    unwritable,
)

log = logging.getLogger(__name__)

EXPERIMENT_KEYS = {"name", "output_dir", "tasks", "presets", "seeds", "common", "variants", "description"}


@dataclass
class SweepConfig:
    # The experiment YAML (configs/experiments/*.yaml).
    experiment: str = ""
    # Parallel runs (0: one per CPU core).
    jobs: int = 0
    # Only runs whose name (<task>/<label>/s<seed>) contains this text.
    only: str = ""
    # Print the runs and their commands, run nothing.
    dry_run: bool = False
    # Rerun finished runs whose arguments changed in the YAML (their old results are replaced).
    rerun_changed: bool = False
    # Replaces the experiment's output_dir.
    output_dir: str = ""
    # The order runs start in: 'grid' (task, preset, variant, seed) or 'seeds' (seed by seed: every method's seed 0
    # first, so that the runs finished so far pair up across methods when a long sweep is cut short).
    order: str = "grid"

    def __post_init__(self):
        existing_file(self, "experiment", "experiment YAML file (configs/experiments/*.yaml)")
        at_least(self, "jobs", 0)  # 0: one per CPU core
        output_folder(self, "output_dir")
        one_of(self, "order", ("grid", "seeds"))


@dataclass
class Run:
    task: str
    preset: str
    variant: str
    seed: int
    label: str
    folder: Path
    args: list[str]

    @property
    def name(self) -> str:
        return f"{self.task}/{self.label}/s{self.seed}"

    def record(self, config: dict) -> dict:
        """sweep_run.json: the run's place in the grid, its arguments and the config they resolved to at its start."""
        return {"task": self.task, "preset": self.preset, "variant": self.variant, "label": self.label,
                "seed": self.seed, "args": self.args, "config": config}


# Finetune fields that say where a run writes and how it starts, not what it runs.
PLACEMENT_FIELDS = ("output_dir", "overwrite", "resume")


def resolved_config(args: list[str]) -> dict:
    """The finetune config a run's arguments resolve to (its --config_path file read now), as JSON data, without
    the fields that only place it."""
    from lerobot_dfx.cli import parse_config
    from lerobot_dfx.commands.finetune import FinetuneConfig

    data = json.loads(json.dumps(parse_config(FinetuneConfig, args[1:], "lerobot-dfx finetune").as_dict()))
    return {k: v for k, v in data.items() if k not in PLACEMENT_FIELDS}


def same_config(recorded, now) -> bool:
    """The recorded config holds now: every recorded field has the same value. Fields the code gained after the
    run was recorded are left out (their defaults keep what came before); a field the code lost is a change."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        return all(k in now and same_config(v, now[k]) for k, v in recorded.items())
    return recorded == now


def record_config(run: Run) -> bool:
    """Adds the resolved config to a finished run's sweep_run.json made before sweeps kept it (its arguments are
    the same as now, and are resolved against today's config files: run this before editing them). True when
    written."""
    path = run.folder / "sweep_run.json"
    record = json.loads(path.read_text())
    if "config" in record or record.get("args") != run.args:
        return False
    path.write_text(json.dumps({**record, "config": resolved_config(run.args)}, indent=2))
    return True


def flatten(fields: dict, prefix: str = "") -> dict[str, object]:
    """{'algorithm': {'hidden': 64}} -> {'algorithm.hidden': 64}; env_kwargs stays one JSON-valued field."""
    flat: dict[str, object] = {}
    for key, value in (fields or {}).items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and name != "env_kwargs":
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def cli_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def load_experiment(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file() and not path.is_dir():
        raise ConfigError(f"--experiment: no such file {path} (experiments live in configs/experiments/)")
    spec = config_mapping(path, sorted(EXPERIMENT_KEYS), "experiment")
    unknown = set(spec) - EXPERIMENT_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown keys {sorted(unknown)}; an experiment has {sorted(EXPERIMENT_KEYS)}")
    for key in ("tasks", "presets", "seeds"):
        if not spec.get(key):
            raise ConfigError(f"{path}: '{key}' must list at least one entry")
    if isinstance(spec["tasks"], list):
        spec["tasks"] = {task: {} for task in spec["tasks"]}
    check_experiment_types(spec, path)
    spec.setdefault("name", path.stem)
    return spec


def _fields_ok(value) -> bool:
    """Finetune fields: a mapping (nested or dotted) of field names, or nothing."""
    return value is None or (isinstance(value, dict) and all(isinstance(k, str) for k in value))


def check_experiment_types(spec: dict, path: Path) -> None:
    """Every key of an experiment holds what it must (one line naming the file and the key, before any run)."""
    def need(key: str, ok: bool, what: str) -> None:
        if not ok:
            raise ConfigError(f"{path}: {key}={spec[key]!r}: must be {what}")

    for key in ("name", "output_dir", "description"):
        if key in spec:
            need(key, isinstance(spec[key], str) and bool(spec[key].strip()), "a non-empty string")
    tasks = spec["tasks"]
    need("tasks", isinstance(tasks, dict) and all(isinstance(t, str) and _fields_ok(f) for t, f in tasks.items()),
         "a list of task names, or a mapping of task name -> finetune fields for that task")
    need("presets", isinstance(spec["presets"], list) and all(isinstance(p, str) for p in spec["presets"]),
         "a list of exploration presets, e.g. [dfexpense, vanilla]")
    need("seeds", isinstance(spec["seeds"], list) and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                                                         for x in spec["seeds"]), "a list of integers >= 0")
    if "common" in spec:
        need("common", _fields_ok(spec["common"]), "a mapping of finetune fields")
    if "variants" in spec:
        variants = spec["variants"]
        need("variants", variants is None or (isinstance(variants, dict) and all(
            isinstance(v, str) and _fields_ok(f) for v, f in variants.items())),
            "a mapping of variant name -> finetune fields")


def experiment_root(spec: dict, output_dir: str = "") -> Path:
    return Path(output_dir or spec.get("output_dir") or f"outputs/sweeps/{spec['name']}")


def expand(spec: dict, output_dir: str = "") -> list[Run]:
    """The grid of runs of an experiment, in a stable order (task, preset, variant, seed)."""
    from lerobot_dfx.envs import get_task
    from lerobot_dfx.exploration.config import methods

    root = experiment_root(spec, output_dir)
    variants = spec.get("variants") or {"": {}}
    runs = []
    for task, task_fields in spec["tasks"].items():
        get_task(task)  # an unknown task fails before anything runs
        for preset in spec["presets"]:
            if preset not in methods():
                raise ConfigError(f"unknown preset {preset!r} in the experiment; choose from {', '.join(methods())}")
            for variant, variant_fields in variants.items():
                label = f"{preset}_{variant}" if variant else preset
                for seed in spec["seeds"]:
                    folder = root / task / label / f"s{seed}"
                    fields = {**flatten(spec.get("common")), **flatten(task_fields), **flatten(variant_fields)}
                    fields.update(task=task, preset=preset, seed=int(seed), output_dir=str(folder), overwrite=True)
                    args = ["finetune", *(f"--{k}={cli_value(v)}" for k, v in fields.items())]
                    runs.append(Run(task, preset, variant, int(seed), label, folder, args))
    return runs


def launch_order(runs: list[Run], order: str) -> list[Run]:
    """The runs in the order they start: the grid's, or seed by seed (the grid's order within a seed)."""
    return sorted(runs, key=lambda r: r.seed) if order == "seeds" else list(runs)


def status(run: Run) -> str:
    """'finished' (same arguments), 'extend' (finished, and now with only a larger total_env_steps), 'changed'
    (finished with other arguments), 'resume' (unfinished, with a checkpoint to continue from) or 'todo'."""
    from lerobot_dfx.rl.checkpoint import has_checkpoint

    record, summary = run.folder / "sweep_run.json", run.folder / "summary.json"
    if not (record.is_file() and summary.is_file()):
        return "resume" if not summary.is_file() and has_checkpoint(run.folder) else "todo"
    recorded = json.loads(record.read_text())
    if "config" not in recorded:  # recorded before sweeps kept the config: the arguments must be the same
        return "finished" if recorded.get("args") == run.args else "changed"
    now = resolved_config(run.args)
    if same_config(recorded["config"], now):
        return "finished"
    return "extend" if grows_budget(recorded["config"], now) and has_checkpoint(run.folder) else "changed"


def grows_budget(recorded: dict, now: dict) -> bool:
    """The config now is the recorded one with a larger total_env_steps and nothing else changed."""
    before, after = recorded.get("total_env_steps"), now.get("total_env_steps")
    return (isinstance(before, int) and isinstance(after, int) and after > before
            and same_config({**recorded, "total_env_steps": after}, now))


def launch_args(run: Run) -> list[str]:
    """The run's finetune arguments; an unfinished run with a checkpoint, or a finished one whose budget grew,
    continues from its checkpoint instead of starting over."""
    return continued_args(run, status(run))


def continued_args(run: Run, state: str) -> list[str]:
    """The arguments of a run in `state` (status's): resumed from its checkpoint where it has one to go on from."""
    if state not in ("resume", "extend"):
        return run.args
    return [("--resume=true" if a == "--overwrite=true" else a) for a in run.args]


def set_aside_summary(run: Run) -> Path:
    """Before a finished run is extended: its summary.json becomes summary_<its budget>.json, so that the run
    counts as unfinished (and resumes) until the extension ends. The path it was moved to."""
    summary = run.folder / "summary.json"
    steps = json.loads(summary.read_text()).get("env_steps", "old")
    return summary.rename(run.folder / f"summary_{steps}.json")


def launch(run: Run, log_dir: Path) -> tuple[subprocess.Popen, object, dict]:
    """The run's process, its log file and the config its arguments resolve to as it starts."""
    config = resolved_config(run.args)
    log_dir.mkdir(parents=True, exist_ok=True)
    state = status(run)  # resolves the run's config: once per launch
    args = continued_args(run, state)
    if state == "extend":
        log.info("extending %s to total_env_steps=%s (its summary kept as %s)", run.name, config["total_env_steps"],
                 set_aside_summary(run).name)
    log_file = (log_dir / f"{run.task}_{run.label}_s{run.seed}.log").open("a" if args != run.args else "w")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "lerobot_dfx", *args], stdout=log_file,
                            stderr=subprocess.STDOUT, env=env)
    return proc, log_file, config


def sweep(cfg: SweepConfig) -> dict:
    recheck(cfg)  # a config changed after it was made
    spec = load_experiment(cfg.experiment)
    root = experiment_root(spec, cfg.output_dir)
    if not cfg.dry_run and (why := unwritable(root)) is not None:  # --output_dir itself was checked when parsed
        raise ConfigError(f"{cfg.experiment}: output_dir={str(root)!r}: must be a folder that can be created and "
                          f"written into; {why} (or pass --output_dir=<another folder>)")
    runs = [r for r in expand(spec, cfg.output_dir) if cfg.only in r.name]
    states = {r.name: status(r) for r in runs}
    changed = [r.name for r in runs if states[r.name] == "changed"]
    if changed and not cfg.rerun_changed:
        raise ConfigError(f"{len(changed)} finished runs were made with other arguments than the experiment now "
                          f"gives ({', '.join(changed[:3])}{', ...' if len(changed) > 3 else ''}); their results are "
                          "kept: pass --rerun_changed=true to replace them, or point --output_dir elsewhere")
    if not cfg.dry_run and (kept := sum(record_config(r) for r in runs if states[r.name] == "finished")):
        log.info("recorded the config of %d finished runs made before sweeps kept it (resolved now: their config "
                 "files are taken to be unchanged since)", kept)
    todo = launch_order([r for r in runs if states[r.name] != "finished"], cfg.order)
    jobs = cfg.jobs or os.cpu_count() or 1
    log.info("sweep %s: %d runs, %d finished, %d to run, %d at a time", spec["name"], len(runs),
             len(runs) - len(todo), len(todo), jobs)
    if cfg.dry_run:
        for r in runs:
            print(f"{states[r.name]:>8}  {r.name}  lerobot-dfx {' '.join(r.args[1:])}")
        return {"runs": len(runs), "todo": len(todo), "failed": [], "dry_run": True}

    log_dir = experiment_root(spec, cfg.output_dir) / "logs"
    pending, running, failed, done = list(todo), [], [], 0
    t0 = time.time()
    while pending or running:
        while pending and len(running) < jobs:
            run = pending.pop(0)
            running.append((run, *launch(run, log_dir)))
            log.info("started %s", run.name)
        time.sleep(0.5)
        for item in list(running):
            run, proc, log_file, config = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log_file.close()
            if proc.returncode == 0 and (run.folder / "summary.json").is_file():
                (run.folder / "sweep_run.json").write_text(json.dumps(run.record(config), indent=2))
                done += 1
                log.info("finished %s (%d/%d, %.0f s)", run.name, done, len(todo), time.time() - t0)
            else:
                failed.append(run.name)
                log.error("FAILED %s (exit %s), see %s", run.name, proc.returncode, log_file.name)
    return {"runs": len(runs), "ran": done, "failed": failed, "wall_s": round(time.time() - t0, 1),
            "output_dir": str(log_dir.parent)}
