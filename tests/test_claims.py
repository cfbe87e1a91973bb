"""The report's statistics (rliable's IQM intervals and P(improvement), paired differences, steps-to-threshold ratio)
and `lerobot-dfx claims` (verdicts, both files, malformed specs) on small synthetic runs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml
from test_report import write_run

from lerobot_dfx.cli import main
from lerobot_dfx.commands import report as rep
from lerobot_dfx.commands.claims import load_spec, verdict
from lerobot_dfx.errors import ConfigError

STEPS = [0, 1000, 2000, 3000]


def test_iqm_and_its_interval_are_rliables_on_a_known_array():
    from rliable import library, metrics

    x = np.array([0.1, 0.3, 0.35, 0.5, 0.6, 0.62, 0.7, 0.9])
    np.random.seed(123)
    outside = np.random.get_state()[1].copy()
    lo, hi = rep.iqm_interval(x, reps=300, seed=7)
    assert np.array_equal(np.random.get_state()[1], outside)  # the caller's global RNG is left as it was
    np.random.seed(7)  # rliable 1.2.0 resamples with NumPy's global RNG
    point, interval = library.get_interval_estimates({"x": x[:, None]}, lambda s: np.array([metrics.aggregate_iqm(s)]),
                                                     reps=300)
    assert rep.iqm(x) == pytest.approx(point["x"][0]) == pytest.approx(np.mean(np.sort(x)[2:6]))
    assert (lo, hi) == pytest.approx((interval["x"][0, 0], interval["x"][1, 0]))
    assert rep.iqm_interval(x, reps=300, seed=7) == (lo, hi)  # seeded: the same interval every time
    assert rep.iqm_interval(np.array([0.4]), reps=50) == (0.4, 0.4)  # one seed: degenerate, no crash


def test_probability_of_improvement_is_one_when_every_method_seed_is_above_and_a_half_for_identical_samples():
    p, ci = rep.probability_of_improvement([0.6, 0.7, 0.8], [0.1, 0.2, 0.5], reps=200)
    assert p == 1.0 and ci == (1.0, 1.0)  # every resample keeps every method seed above every baseline seed
    p, (lo, hi) = rep.probability_of_improvement([0.3, 0.5, 0.7], [0.3, 0.5, 0.7], reps=200)
    assert p == 0.5 and lo < 0.5 < hi
    assert rep.probability_of_improvement([0.2], [0.5], reps=50) == (0.0, (0.0, 0.0))  # one seed each


def test_paired_differences_use_the_seeds_both_methods_ran_only():
    seeds, d = rep.paired_differences([0, 1, 2, 3], [0.9, 0.8, 0.7, 0.6], [5, 2, 1], [0.0, 0.5, 0.6])
    assert seeds == [1, 2] and d == pytest.approx([0.2, 0.2])
    mean, ci = rep.mean_interval(d, reps=100)
    assert mean == pytest.approx(0.2) and ci == pytest.approx((0.2, 0.2))
    mean, (lo, hi) = rep.mean_interval(np.array([0.1, -0.1, 0.3, 0.0]), reps=500, seed=1)
    assert mean == pytest.approx(0.075) and -0.1 <= lo < mean < hi <= 0.3
    assert rep.mean_interval(np.array([]), reps=10) == (None, None)
    assert rep.paired_differences([0, 1], [0.5, 0.5], [2, 3], [0.1, 0.1])[0] == []


def test_steps_to_threshold_ratio_of_means_over_the_seeds_reaching_it(tmp_path):
    runs = {("dfexpense", 0): [0.5, 0.8, 0.9, 0.9], ("dfexpense", 1): [0.5, 0.6, 0.85, 0.9],  # 1000, 2000: 1500
            ("vanilla", 0): [0.5, 0.6, 0.7, 0.8], ("vanilla", 1): [0.5, 0.6, 0.7, 0.7]}  # 3000 and never: 3000
    for (label, seed), curve in runs.items():
        write_run(tmp_path / "runs" / label / f"s{seed}", "two_route", label, seed, curve, STEPS)
    result = rep.report(rep.ReportConfig(runs=str(tmp_path / "runs"), out=str(tmp_path / "out"), copy_runs=False,
                                         bootstrap_reps=50))
    vs = result_json(tmp_path / "out")["two_route"]["dfexpense"]["vs_baseline"]
    assert vs["steps_to_threshold_ratio"] == pytest.approx(0.5)
    assert vs["reached"] == "2/2" and vs["baseline_reached"] == "1/2" and vs["baseline"] == "vanilla"
    assert "0.50 (2/2 vs 1/2 seeds reach it)" in result["markdown"]
    assert rep.steps_ratio({"steps_to_threshold_mean": 1000.0}, {"steps_to_threshold_mean": None}) is None


def result_json(folder):
    import json

    return json.loads((folder / "report.json").read_text())


def test_verdicts_follow_the_interval_of_the_paired_difference():
    assert verdict((0.1, 0.3), "greater") == "supported" and verdict((0.1, 0.3), "less") == "contradicted"
    assert verdict((-0.3, -0.1), "greater") == "contradicted" and verdict((-0.3, -0.1), "less") == "supported"
    assert verdict((-0.1, 0.2), "greater") == "not shown" and verdict((0.0, 0.2), "greater") == "not shown"
    assert verdict((0.1, 0.3), "greater", seeds=1) == "not shown"  # one seed: a degenerate interval proves nothing
    assert verdict((0.1, 0.3), "greater", seeds=4) == "not shown" and verdict((0.1, 0.3), "greater", seeds=5) == "supported"
    assert verdict((-0.02, 0.03), "no_difference", 0.05) == "supported"
    assert verdict((0.1, 0.2), "no_difference", 0.05) == "contradicted"
    assert verdict((0.0, 0.1), "no_difference", 0.05) == "not shown"
    assert verdict(None, "greater") == "not shown"


def _results(root):
    """Three seeds of: vanilla; dfexpense clearly better; maxq clearly worse; noisy, sometimes better sometimes
    worse (indistinguishable); dfexpense_M7, within 0.01 of vanilla."""
    base = [[0.3, 0.4, 0.5, 0.5], [0.2, 0.4, 0.4, 0.6], [0.3, 0.3, 0.5, 0.4]]
    shift = {"vanilla": [0, 0, 0], "dfexpense": [0.3, 0.35, 0.4], "maxq": [-0.2, -0.15, -0.2],
             "noisy": [0.2, -0.2, 0.05], "dfexpense_M7": [0.01, -0.01, 0.0]}
    for label, per_seed in shift.items():
        for seed, (curve, s) in enumerate(zip(base, per_seed, strict=True)):
            write_run(root / "runs" / "two_route" / label / f"s{seed}", "two_route", label, seed,
                      [v + s for v in curve], STEPS)


def _spec(path, results):
    claims = [{"name": "dfexpense beats vanilla", "method": "dfexpense", "baseline": "vanilla"},
              {"name": "maxq beats vanilla", "method": "maxq", "baseline": "vanilla", "metrics": ["final"]},
              {"name": "maxq below vanilla", "method": "maxq", "baseline": "vanilla", "direction": "less"},
              {"name": "noisy beats vanilla", "method": "noisy", "baseline": "vanilla", "metrics": ["auc"]},
              {"name": "ghost beats vanilla", "method": "ghost", "baseline": "vanilla", "metrics": ["auc"]},
              {"name": "M saturates", "method": "dfexpense_M7", "baseline": "vanilla", "direction": "no_difference",
               "margin": 0.05, "results": ["compare"], "caveat": "budget-bound"}]
    path.write_text(yaml.safe_dump({"results": results, "claims": claims, "min_seeds": 3}))  # 3 synthetic seeds
    return path


def test_claims_command_reruns_the_reports_and_writes_the_verdicts(tmp_path, capsys):
    _results(tmp_path / "compare")
    spec = _spec(tmp_path / "claims.yaml", [str(tmp_path / "compare"), str(tmp_path / "not_yet")])
    out = tmp_path / "docs" / "claims.md"
    assert main(["claims", f"--spec={spec}", f"--out={out}", "--bootstrap_reps=200"]) == 0
    assert (tmp_path / "compare" / "report.json").is_file() and (tmp_path / "compare" / "two_route.png").is_file()
    assert not (tmp_path / "compare" / "runs" / "two_route" / "two_route").exists()  # nothing copied
    md, summary = out.read_text(), (tmp_path / "docs" / "claims_summary.md").read_text()
    assert "Verdict rule" in md and "supported" in summary.splitlines()[2]
    verdicts = {}
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 8 and "compare" in cells[1]:
            verdicts[cells[0], cells[3]] = cells[-1].strip("*")
    assert verdicts[("dfexpense beats vanilla", "auc")] == verdicts[("dfexpense beats vanilla", "final")] == "supported"
    assert verdicts[("maxq beats vanilla", "final")] == "contradicted"
    assert verdicts[("maxq below vanilla", "auc")] == "supported"
    assert verdicts[("noisy beats vanilla", "auc")] == "not shown"
    assert verdicts[("ghost beats vanilla", "auc")] == "not run"
    assert verdicts[("M saturates", "auc")] == "supported"
    assert "| dfexpense beats vanilla | - (not_yet) | auc no runs in" in summary  # a missing folder: not run
    assert "+0.350 [+0.300, +0.400]" in md  # dfexpense's final: the mean of the per-seed differences [interval]
    assert "**Caveat:** budget-bound" in md and "\\* M saturates: budget-bound" in summary  # marked, explained
    assert "| supported* |" in summary and "| not run* |" not in summary
    assert "claim rows written to" in capsys.readouterr().out


def test_claims_keeps_a_report_whose_runs_did_not_change_and_redoes_one_whose_runs_did(tmp_path):
    from lerobot_dfx.commands.report import ReportConfig, report

    _results(tmp_path / "compare")
    cfg = ReportConfig(runs=str(tmp_path / "compare" / "runs"), out=str(tmp_path / "compare"), copy_runs=False,
                       bootstrap_reps=50)
    assert "unchanged" not in report(cfg, unchanged_ok=True)  # no report yet: made
    made = (tmp_path / "compare" / "report.json").stat().st_mtime_ns
    assert report(cfg, unchanged_ok=True)["unchanged"]
    assert (tmp_path / "compare" / "report.json").stat().st_mtime_ns == made
    assert "unchanged" not in report(dataclasses.replace(cfg, bootstrap_reps=60), unchanged_ok=True)  # settings
    write_run(tmp_path / "compare" / "runs" / "two_route" / "vanilla" / "s3", "two_route", "vanilla", 3,
              [0.1, 0.2, 0.3, 0.4], STEPS)  # a new run
    assert "unchanged" not in report(dataclasses.replace(cfg, bootstrap_reps=60), unchanged_ok=True)
    assert json.loads((tmp_path / "compare" / "report.json").read_text())["two_route"]["vanilla"]["seeds"] == [0, 1, 2, 3]
    assert "unchanged" not in report(dataclasses.replace(cfg, bootstrap_reps=60))  # plain `report` always redoes


@pytest.mark.parametrize("spec, message", [
    ([1, 2], r"claims\.yaml: expected a mapping with keys results, claims, min_seeds, threshold; got list$"),
    ({"results": ["a"], "claims": [{"name": "x", "methd": "a", "baseline": "b"}]},
     r"claims\[0\] \('x'\): unknown key 'methd'; expected one of name, method, baseline"),
    ({"results": ["a"], "claims": [{"name": "x", "method": "a"}]}, r"claims\[0\] \('x'\): missing field 'baseline'$"),
    ({"results": ["a"], "claims": [{"name": "x", "method": "a", "baseline": "b", "direction": "up"}]},
     r"claims\[0\] \('x'\): direction='up': must be one of 'greater', 'less', 'no_difference'$"),
    ({"results": ["a"], "claims": [{"name": "x", "method": "a", "baseline": "b", "results": ["c"]}]},
     r"claims\[0\] \('x'\): results='c' is not one of the spec's results \(a\)$"),
    ({"claims": []}, r"claims\.yaml: missing field 'results'$"),
], ids=["not_a_mapping", "unknown_key", "missing_field", "bad_direction", "unknown_results_folder", "no_results"])
def test_a_malformed_spec_is_a_one_line_error_naming_the_field(tmp_path, capsys, spec, message):
    path = tmp_path / "claims.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(ConfigError, match=message):
        load_spec(path)
    assert main(["claims", f"--spec={path}", f"--out={tmp_path / 'claims.md'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("lerobot-dfx claims: error: ")


def test_the_committed_claims_spec_loads():
    from pathlib import Path

    spec = load_spec(Path(__file__).resolve().parents[1] / "configs" / "claims.yaml")
    assert {c.name for c in spec.claims} >= {"DF-ExpEnse beats vanilla DSRL", "M saturates", "N<4 worse"}
    assert all(c.metrics == ["auc", "final"] for c in spec.claims)
