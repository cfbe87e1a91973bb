"""`lerobot-dfx report` on synthetic metrics, and `lerobot-dfx sweep` (parallel, resumable) on the tiny base."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from lerobot_dfx.cli import main
from lerobot_dfx.commands.report import ReportConfig, report
from lerobot_dfx.commands.sweep import SweepConfig, expand, load_experiment, sweep
from lerobot_dfx.errors import ConfigError


def write_run(folder, task, label, seed, curve, steps, collect=None, key="eval_success_rate"):
    folder.mkdir(parents=True)
    rows = [{"env_steps": s, key: v, "train_success_rate": (collect or curve)[i]} for i, (s, v) in
            enumerate(zip(steps, curve, strict=True))]
    (folder / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    (folder / "run_config.json").write_text(json.dumps({"task": task, "preset": label, "seed": seed, "algo": "dsrl"}))
    (folder / "sweep_run.json").write_text(json.dumps({"task": task, "preset": label, "label": label, "seed": seed}))
    (folder / "summary.json").write_text("{}")


def test_report_tables_and_curves_from_synthetic_runs(tmp_path):
    steps = [0, 1000, 2000, 3000]
    curves = {"dfexpense": [[0.5, 0.7, 0.9, 1.0], [0.5, 0.8, 0.8, 0.9], [0.4, 0.6, 0.7, 0.8]],
              "vanilla": [[0.5, 0.5, 0.6, 0.7], [0.5, 0.6, 0.7, 0.6], [0.4, 0.5, 0.5, 0.5]]}
    for label, per_seed in curves.items():
        for seed, curve in enumerate(per_seed):
            write_run(tmp_path / "runs" / label / f"s{seed}", "two_route", label, seed, curve, steps)
    # a longer run is compared on the common budget (3000) only
    write_run(tmp_path / "runs" / "maxq" / "s0", "two_route", "maxq", 0, [0.5, 0.9, 0.9, 0.9, 0.1],
              steps + [4000])
    write_run(tmp_path / "runs" / "hop" / "s0", "hopper", "dfexpense", 0, [10.0, 50.0, 90.0], [0, 100, 200],
              collect=[0.0, 0.0, 0.0], key="eval_return")
    out = tmp_path / "report"
    result = report(ReportConfig(runs=str(tmp_path / "runs"), out=str(out), threshold=0.8, bootstrap_reps=200))
    df = json.loads((out / "report.json").read_text())["two_route"]["dfexpense"]
    final = np.array([1.0, 0.9, 0.8])
    assert df["final_mean"] == pytest.approx(final.mean()) and df["final_std"] == pytest.approx(final.std(ddof=1))
    auc0 = np.trapezoid([0.5, 0.7, 0.9, 1.0], steps) / 3000
    assert df["auc"][0] == pytest.approx(auc0)
    assert df["steps_to_threshold"] == [2000.0, 1000.0, 3000.0] and df["reached"] == "3/3"
    vanilla = result["markdown"].split("| vanilla |")[1].splitlines()[0]
    assert "not reached (0/3)" in vanilla
    maxq = json.loads((out / "report.json").read_text())["two_route"]["maxq"]
    assert maxq["env_steps"] == steps and maxq["final"] == [0.9] and maxq["final_std"] == 0.0
    hopper = json.loads((out / "report.json").read_text())["hopper"]["dfexpense"]
    assert hopper["final_mean"] == 90.0 and "steps_to_threshold" not in hopper
    md = (out / "report.md").read_text()
    assert md.index("| dfexpense |") < md.index("| vanilla |") < md.index("| maxq |")  # the configured order
    assert "final eval return" in md and "env steps to 80%" in md
    assert (out / "two_route.png").stat().st_size > 10_000 and (out / "hopper.png").is_file()
    assert (out / "runs" / "two_route" / "dfexpense" / "s2" / "metrics.jsonl").is_file()
    # the "vs vanilla" table where the task has vanilla (hopper has none: no table); one seed: degenerate intervals
    assert "**two_route: vs vanilla**" in md and "hopper: vs" not in md
    assert maxq["vs_baseline"]["final"]["paired_seeds"] == [0] and "(1 seed: degenerate)" in md
    assert maxq["final_iqm_ci95"] == [0.9, 0.9] and len(df["curve_iqm_ci95"][0]) == len(steps)
    # a report of the runs/ it copied, into the same folder: nothing is copied onto itself
    assert report(ReportConfig(runs=str(out / "runs"), out=str(out), bootstrap_reps=20))["runs"] == 8
    with pytest.raises(ConfigError, match="would copy .* inside --runs"):  # copies among the runs reported
        report(ReportConfig(runs=str(tmp_path / "runs"), out=str(tmp_path / "runs" / "report"), bootstrap_reps=20))
    write_run(tmp_path / "runs" / "vanilla" / "s9", "two_route", "vanilla", 9, [0.0, 0.0], [0, 1000])
    (tmp_path / "runs" / "vanilla" / "s9" / "summary.json").unlink()  # unfinished: left out of the report
    assert report(ReportConfig(runs=str(tmp_path / "runs"), out=str(out), bootstrap_reps=20))["runs"] == 8
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no finetune runs"):
        report(ReportConfig(runs=str(tmp_path / "empty"), out=str(out)))
    with pytest.raises(ConfigError, match="no such folder"):
        report(ReportConfig(runs=str(tmp_path / "nothing"), out=str(out)))


def test_sweep_runs_in_parallel_skips_finished_runs_and_guards_changed_ones(tiny_base_dir, tmp_path, capsys):
    spec = {"name": "tiny", "output_dir": str(tmp_path / "sweep"),
            "tasks": {"two_route": {"base.path": str(tiny_base_dir)}}, "presets": ["dfexpense"],
            "seeds": [0], "common": {"total_env_steps": 16, "eval_every": 16, "eval_episodes": 2, "eval_n_envs": 2,
                                     "learning_starts": 8, "env_kwargs": {"max_episode_steps": 10},
                                     "buffer_capacity": 1000,
                                     "algorithm": {"hidden": 16, "layers": 2, "ensemble_size": 3, "batch_size": 8,
                                               "noise_critic_steps": 1}},
            "variants": {"": {}, "k2": {"algorithm.ensemble_size": 2}}}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(spec))
    runs = expand(load_experiment(path))
    assert [r.name for r in runs] == ["two_route/dfexpense/s0", "two_route/dfexpense_k2/s0"]
    assert "--algorithm.ensemble_size=2" in runs[-1].args and "--algorithm.hidden=16" in runs[-1].args
    assert '--env_kwargs={"max_episode_steps":10}' in runs[0].args
    assert main(["sweep", f"--experiment={path}", "--jobs=2"]) == 0
    assert all((r.folder / "summary.json").is_file() and (r.folder / "sweep_run.json").is_file() for r in runs)
    stamp = (runs[0].folder / "summary.json").stat().st_mtime
    summary = sweep(SweepConfig(experiment=str(path), jobs=2))  # resumable: nothing left to run
    assert summary["ran"] == 0 and (runs[0].folder / "summary.json").stat().st_mtime == stamp

    spec["common"]["eval_episodes"] = 3
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(ConfigError, match="other arguments"):
        sweep(SweepConfig(experiment=str(path)))
    assert (runs[0].folder / "summary.json").stat().st_mtime == stamp  # kept
    spec["common"].update(eval_episodes=2, total_env_steps=24)  # only a larger budget: both runs would be extended
    path.write_text(yaml.safe_dump(spec))
    assert sweep(SweepConfig(experiment=str(path), dry_run=True))["todo"] == 2
    assert (runs[0].folder / "summary.json").stat().st_mtime == stamp
    assert main(["report", f"--runs={tmp_path / 'sweep'}", f"--out={tmp_path / 'report'}", "--bootstrap_reps=50"]) == 0
    assert "| dfexpense_k2 |" in (tmp_path / "report" / "report.md").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**spec, "presets": ["nope"]}))
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        sweep(SweepConfig(experiment=str(bad), dry_run=True))


def test_iqm_is_the_mean_of_the_middle_half_and_its_bootstrap_interval_covers_it():
    from lerobot_dfx.commands.report import iqm, iqm_interval

    assert iqm(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])) == pytest.approx(3.5)  # 2..5: outliers cut
    assert iqm(np.array([0.2, 0.4])) == pytest.approx(0.3)
    x = np.array([0.1, 0.5, 0.6, 0.7, 0.9])
    lo, hi = iqm_interval(x)
    assert lo <= iqm(x) <= hi and 0.1 <= lo < hi <= 0.9
    assert iqm_interval(x) == (lo, hi)  # seeded: the same interval every time
    assert iqm_interval(np.array([0.5, 0.5, 0.5])) == (0.5, 0.5)


def test_a_sweep_seed_by_seed_starts_every_methods_seed_before_the_next_seed():
    from lerobot_dfx.commands.sweep import launch_order

    experiment = Path(__file__).resolve().parents[1] / "configs" / "experiments" / "builtin_compare.yaml"
    runs = expand(load_experiment(experiment))
    by_seed = launch_order(runs, "seeds")
    assert [r.seed for r in by_seed] == sorted(r.seed for r in runs)
    assert [r.label for r in by_seed[:6]] == ["vanilla", "dfexpense", "maxq", "maxq_bcsr", "e3b_state", "plan2explore"]
    assert launch_order(runs, "grid") == runs and len(by_seed) == 60
    with pytest.raises(ConfigError, match="order"):
        SweepConfig(experiment=str(experiment), order="random")


def test_a_sweep_run_without_its_run_config_is_found_by_its_sweep_record(tmp_path):
    # Results committed from a sweep may keep only the metrics, the summary and the sweep's record of the run.
    from lerobot_dfx.commands.report import find_runs

    write_run(tmp_path / "a" / "s3", "robomimic_lift", "dfexpense_nobcsr", 3, [0.3, 0.9], [0, 5000])
    (tmp_path / "a" / "s3" / "run_config.json").unlink()
    write_run(tmp_path / "b" / "s0", "two_route", "vanilla", 0, [0.5, 0.6], [0, 4000])
    (tmp_path / "b" / "s0" / "sweep_run.json").unlink()  # a plain finetune: its config names the preset
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "metrics.jsonl").write_text("{}\n")  # neither record: not a run
    runs = {(r.task, r.label, r.seed) for r in find_runs(tmp_path)}
    assert runs == {("robomimic_lift", "dfexpense_nobcsr", 3), ("two_route", "vanilla", 0)}
