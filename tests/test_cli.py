"""End-to-end runs of the CLI on the built-in task: demos -> pretrain -> eval, plus help and bad arguments."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field

import pytest

from lerobot_dfx.cli import COMMANDS, main, parse_config
from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import in_range, positive


def test_demos_pretrain_eval_end_to_end(tmp_path, capsys):
    demos, base, report = tmp_path / "demos", tmp_path / "base", tmp_path / "eval.json"
    assert main(["demos", "--num_episodes=3", f"--output_dir={demos}", "--seed=1"]) == 0
    info = json.loads((demos / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 3 and info["codebase_version"].startswith("v3")
    assert not list(demos.rglob("*.mp4"))  # no videos for state tasks
    assert main([
        "pretrain", f"--dataset.root={demos}", "--dataset.repo_id=local/two_route", f"--output_dir={base}",
        "--steps=5", "--batch_size=16", "--warmup_steps=1", "--model.down_dims=[16,32]",
        "--model.diffusion_step_embed_dim=16",
    ]) == 0
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (base / name).is_file()
    assert main(["eval", f"--policy.path={base}", "--episodes=4", "--n_envs=2", f"--output={report}"]) == 0
    out = json.loads(report.read_text())
    assert out["episodes"] == 4 and 0.0 <= out["success_rate"] <= 1.0
    lo, hi = out["success_ci95"]
    assert lo <= out["success_rate"] <= hi
    assert "success" in capsys.readouterr().out


def test_eval_repeats_with_the_same_seed(tiny_base_dir, tmp_path):
    from lerobot_dfx.commands.evaluate import EvalConfig, evaluate
    from lerobot_dfx.config_types import PolicyRef

    runs = [evaluate(EvalConfig(policy=PolicyRef(str(tiny_base_dir)), episodes=6, n_envs=3, seed=s, output=""))
            for s in (7, 7)]
    assert runs[0]["success_rate"] == runs[1]["success_rate"] and runs[0]["length_mean"] == runs[1]["length_mean"]


def test_config_path_file(tmp_path, tiny_base_dir):
    cfg = tmp_path / "eval.yaml"
    cfg.write_text(f"policy:\n  path: {tiny_base_dir}\nepisodes: 2\nn_envs: 2\noutput: {tmp_path / 'r.json'}\n")
    assert main(["eval", f"--config_path={cfg}"]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["episodes"] == 2


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_help_exits_0_and_explains_fields(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.count("--") >= 3 and "usage:" in text


def test_help_explains_fields(capsys):
    with pytest.raises(SystemExit):
        main(["pretrain", "--help"])
    text = capsys.readouterr().out
    assert "U-Net channel widths" in text and "--steps" in text
    assert main([]) == 0 and "pretrain" in capsys.readouterr().out


@dataclass
class _Inner:
    # A comment with a percent sign: 10% of the time, %(prog)s and %o stay literal.
    lr: float = 1e-3

    def __post_init__(self):
        positive(self, "lr")


@dataclass
class _Outer:
    agent: _Inner = field(default_factory=_Inner)
    # Fraction kept, in %.
    keep: float = 0.5

    def __post_init__(self):
        in_range(self, "keep", 0, 1)


def test_help_strings_with_percent_signs_do_not_break_argparse(capsys):
    with pytest.raises(SystemExit) as exit_:
        parse_config(_Outer, ["--help"], "test")
    assert exit_.value.code == 0
    assert "10% of the time, %(prog)s and %o stay literal" in " ".join(capsys.readouterr().out.split())


def test_field_errors_name_the_full_field_path_the_value_and_what_is_allowed():
    with pytest.raises(ConfigError, match=r"^--agent\.lr=0\.0: must be a finite number > 0$"):
        parse_config(_Outer, ["--agent.lr=0"], "test")
    with pytest.raises(ConfigError, match=r"^--agent\.lr=nan: must be a finite number > 0$"):
        parse_config(_Outer, ["--agent.lr=nan"], "test")
    with pytest.raises(ConfigError, match=r"^--keep=1\.5: must be a number in \[0, 1\]$"):
        parse_config(_Outer, ["--keep=1.5"], "test")
    assert parse_config(_Outer, ["--agent.lr=0.01"], "test").agent.lr == 0.01


def test_bad_arguments_get_clear_errors(tmp_path, capsys):
    assert main(["finetune-all"]) == 2
    assert "unknown command" in capsys.readouterr().err
    assert main(["pretrain", "--model.type=gan", f"--output_dir={tmp_path / 'o'}"]) == 2
    assert "model.type must be 'diffusion' or 'flow'" in capsys.readouterr().err
    assert main(["pretrain", "--model.horizon=6", f"--output_dir={tmp_path / 'o'}"]) == 2
    assert "multiple of 2**len(down_dims)" in capsys.readouterr().err
    assert main(["eval", f"--policy.path={tmp_path / 'missing'}", "--output="]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", "--task=nope", "--output="]) == 2


def test_existing_outputs_are_never_overwritten_silently(tmp_path, capsys):
    out = tmp_path / "demos"
    out.mkdir()
    (out / "keep.txt").write_text("user data")
    assert main(["demos", f"--output_dir={out}", "--num_episodes=1"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "user data"


def test_without_a_display_the_cli_renders_offscreen_unless_the_user_chose(monkeypatch):
    from lerobot_dfx.cli import headless_rendering_default

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM"):
        monkeypatch.delenv(var, raising=False)
    headless_rendering_default()
    assert os.environ["MUJOCO_GL"] == "egl" and os.environ["PYOPENGL_PLATFORM"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    headless_rendering_default()
    assert os.environ["MUJOCO_GL"] == "osmesa" and os.environ["PYOPENGL_PLATFORM"] == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    headless_rendering_default()
    assert "MUJOCO_GL" not in os.environ


# The console of a command: robosuite's warnings, the datasets library's progress bars and other libraries' INFO
# lines only with --verbose, silenced at their sources and only while the command runs.
ROBOSUITE_NOISE = ("No private macro file found", "Could not import robosuite_models", "mink-based whole-body IK",
                   'The config has defined for the controller "left"', "Loading controller configuration")


@pytest.mark.parametrize("verbose", [False, True], ids=["quiet", "verbose"])
def test_robosuite_warnings_only_with_verbose(verbose, tiny_base_dir, tmp_path):
    # A fresh process, so that robosuite is imported (and warns) inside the command. eval makes the envs (quiet: 2,
    # in subprocesses), then stops on the two_route base's features, before any episode.
    args = [sys.executable, "-m", "lerobot_dfx", *(["--verbose"] if verbose else []), "eval",
            f"--policy.path={tiny_base_dir}", "--task=robomimic_lift", "--episodes=2",
            f"--n_envs={1 if verbose else 2}", "--output="]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and lines, proc.stderr
    assert lines[-1].startswith("lerobot-dfx eval: error: the base policy does not fit this env"), proc.stderr
    if verbose:
        assert all(text in proc.stderr for text in ROBOSUITE_NOISE), proc.stderr
    else:
        assert lines == lines[-1:], proc.stderr  # the one-line error, nothing else


@pytest.mark.skipif("HF_DATASETS_DISABLE_PROGRESS_BARS" in os.environ, reason="the user chose datasets' bars")
def test_datasets_progress_bars_only_with_verbose(tmp_path, capsys):
    import datasets

    from lerobot_dfx.cli import console_is_quiet

    assert main(["demos", "--num_episodes=1", f"--output_dir={tmp_path / 'quiet'}"]) == 0
    quiet = capsys.readouterr().err
    assert main(["--verbose", "demos", "--num_episodes=1", f"--output_dir={tmp_path / 'verbose'}"]) == 0
    verbose = capsys.readouterr().err
    assert "Map:" not in quiet and "demos two_route" in quiet  # lerobot-dfx's own progress bar stays
    assert "Map:" in verbose
    # after a command, as they were: lerobot_dfx used as a library is not silenced
    assert not datasets.utils.are_progress_bars_disabled() and not console_is_quiet()


def test_verbose_is_a_flag_of_every_command(capsys):
    assert main(["--verbose"]) == 0 and "usage: lerobot-dfx [--verbose] <command>" in capsys.readouterr().out
    assert main(["eval", "--verbose", "--episodes=0", "--output="]) == 2  # taken out before the command's own parser
    assert capsys.readouterr().err.strip() == "lerobot-dfx eval: error: --episodes=0: must be an integer >= 1"


def test_memoized_draccus_help_gives_draccus_own_help_text(monkeypatch, capsys):
    """memoize_draccus_help caches draccus's help-text lookup per (class, field): every command's --help and a
    LeRobot policy config's fields read the same with the cache as without it."""
    from draccus.argparsing import ArgumentParser
    from draccus.wrappers import docstring
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from lerobot_dfx.draccus_help import memoize_draccus_help

    memoize_draccus_help()
    memoized = docstring.get_attribute_docstring
    assert hasattr(memoized, "cache_info")  # parse_config and lerobot_dfx.policies apply it

    def help_texts():
        texts = []
        for command in COMMANDS:
            with pytest.raises(SystemExit) as done:  # argparse's --help exits 0
                main([command, "--help"])
            assert done.value.code == 0
            texts.append(capsys.readouterr().out)
        return texts + [ArgumentParser(config_class=DiffusionConfig, prog="diffusion").parser.format_help()]

    cached = help_texts()
    assert memoized.cache_info().hits > 0
    monkeypatch.setattr(docstring, "get_attribute_docstring", memoized.__wrapped__)  # draccus's own lookup
    assert help_texts() == cached
    assert "CPU threads for torch" in cached[list(COMMANDS).index("finetune")]  # a field's comment, as help
