"""`lerobot-dfx sweep` decides whether a finished run is the experiment's run by the config its arguments resolve
to, not by the arguments' text: a pinned value the run already had keeps it finished, an edit to the config file
it points at that changes what it runs makes it changed."""

from __future__ import annotations

import json

import yaml

from lerobot_dfx.commands.sweep import expand, load_experiment, record_config, resolved_config, same_config, status


def write_experiment(tmp_path, task_fields: dict) -> list:
    spec = {"name": "guard", "output_dir": str(tmp_path / "sweep"), "tasks": {"two_route": task_fields},
            "presets": ["vanilla"], "seeds": [0]}
    path = tmp_path / "guard.yaml"
    path.write_text(yaml.safe_dump(spec))
    return expand(load_experiment(path))


def finish(run, config: dict | None) -> None:
    """The run's folder as a finished sweep run leaves it (its config recorded, or an older record without)."""
    run.folder.mkdir(parents=True, exist_ok=True)
    (run.folder / "summary.json").write_text("{}")
    record = run.record(config) if config is not None else {k: v for k, v in run.record({}).items() if k != "config"}
    (run.folder / "sweep_run.json").write_text(json.dumps(record))


def finetune_file(tmp_path, **fields) -> str:
    path = tmp_path / "finetune.yaml"
    path.write_text(yaml.safe_dump({"total_env_steps": 2000, "eval_episodes": 20, **fields}))
    return str(path)


def test_pinning_a_value_the_run_already_had_keeps_it_finished(tmp_path):
    config_path = finetune_file(tmp_path)
    (run,) = write_experiment(tmp_path, {"config_path": config_path})
    finish(run, resolved_config(run.args))
    # The file's evaluation size changes for users; the experiment pins the size its runs had.
    finetune_file(tmp_path, eval_episodes=10)
    (pinned,) = write_experiment(tmp_path, {"config_path": config_path, "eval_episodes": 20})
    assert pinned.args != run.args and status(pinned) == "finished"


def test_an_edit_to_the_config_file_that_changes_the_run_makes_it_changed(tmp_path):
    config_path = finetune_file(tmp_path)
    (run,) = write_experiment(tmp_path, {"config_path": config_path})
    finish(run, resolved_config(run.args))
    assert status(run) == "finished"
    finetune_file(tmp_path, eval_episodes=10)  # same arguments, another run
    assert status(run) == "changed"


def test_where_a_run_writes_is_not_part_of_its_config(tmp_path):
    (run,) = write_experiment(tmp_path, {})
    moved = [a if not a.startswith("--output_dir=") else f"--output_dir={tmp_path / 'elsewhere'}" for a in run.args]
    assert resolved_config(moved) == resolved_config(run.args)
    assert "output_dir" not in resolved_config(run.args) and resolved_config(run.args)["seed"] == 0


def test_a_field_the_code_gained_keeps_a_run_finished_and_one_it_lost_changes_it():
    recorded = {"seed": 0, "algorithm": {"lr": 3e-4}}
    assert same_config(recorded, {"seed": 0, "algorithm": {"lr": 3e-4, "new_field": 1}, "other": True})
    assert not same_config(recorded, {"seed": 0, "algorithm": {}})
    assert not same_config(recorded, {"seed": 0, "algorithm": {"lr": 1e-3}})


def test_an_older_record_compares_its_arguments_and_can_be_given_its_config(tmp_path):
    config_path = finetune_file(tmp_path)
    (run,) = write_experiment(tmp_path, {"config_path": config_path})
    finish(run, None)  # a record made before sweeps kept the config
    assert status(run) == "finished"
    (pinned,) = write_experiment(tmp_path, {"config_path": config_path, "eval_episodes": 20})
    assert status(pinned) == "changed"  # its arguments differ, and nothing says what they resolved to
    assert record_config(run) and not record_config(run)  # written once, from today's (unchanged) file
    assert json.loads((run.folder / "sweep_run.json").read_text())["config"]["eval_episodes"] == 20
    assert status(pinned) == "finished"
