"""scripts/screenshot_rerun_viewer.py without a browser: its arguments, the clear error when Chromium is missing,
the finetune command it records with, and the blueprint check of the recording it shows (the screenshot itself
needs Chromium and minutes of software rendering: run by hand, see docs/rerun.md, "The screenshot")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "screenshot_rerun_viewer.py"


@pytest.fixture(scope="module")
def shot():
    spec = importlib.util.spec_from_file_location("screenshot_rerun_viewer", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def saved_rrd(tmp_path_factory):
    """What `lerobot-dfx finetune --rerun.mode=save` starts its recording with: our blueprint."""
    path = tmp_path_factory.mktemp("rrd") / "exploration.rrd"
    RerunStream(RerunConfig(mode="save", path=str(path)), task="two_route", n_agents=2).close()
    return path


@pytest.mark.parametrize("argv,message", [
    (["--size=1600"], "--size must be WIDTHxHEIGHT"),
    (["--size=10x10"], "--size must be between"),
    (["--rrd=/nonexistent/x.rrd"], "no such file"),
    (["--base=/nonexistent"], "not a base policy folder"),
    (["--timeout=0"], "--timeout must be > 0"),
    (["--colors=1"], "--colors must be 0"),
])
def test_bad_arguments(shot, argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        shot.parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_arguments(shot, saved_rrd):
    args = shot.parse_args([f"--rrd={saved_rrd}", "--size=1280x720", "--out=x.png"])
    assert (args.width, args.height, args.rrd, args.out, args.colors) == (1280, 720, saved_rrd, Path("x.png"), 256)


def test_missing_chromium_says_how_to_install_it(shot, saved_rrd, monkeypatch, capsys):
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CHROMIUM", raising=False)
    with pytest.raises(shot.ScreenshotError, match="apt-get install -y chromium"):
        shot.find_chromium()
    with pytest.raises(shot.ScreenshotError, match="'nope' is not an executable"):
        shot.find_chromium("nope")
    # main fails at once (before recording or serving anything), with one error line and status 1
    assert shot.main([f"--rrd={saved_rrd}", "--out=/nonexistent/x.png"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: Chromium not found") and "sudo apt-get install -y chromium" in err


def test_the_recording_carries_our_blueprint(shot, saved_rrd, tmp_path):
    names = shot.blueprint_view_names(saved_rrd)
    assert set(shot.EXPECTED_VIEWS) <= set(names)
    assert {"agent 1 candidate paths", "v_bar", "success rates"} <= set(names)
    shot.check_blueprint(saved_rrd)

    import rerun as rr

    bare = tmp_path / "bare.rrd"  # a recording saved without a blueprint: the viewer would guess a layout
    rec = rr.RecordingStream("lerobot_dfx", make_default=False, make_thread_default=False)
    rec.save(bare)
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    with pytest.raises(shot.ScreenshotError, match="does not carry the exploration blueprint"):
        shot.check_blueprint(bare)


def test_the_builtin_run(shot, tmp_path):
    """The short run saves its stream; without --base it leaves the built-in base to finetune's default."""
    cmd = shot.finetune_command(None, tmp_path / "run")
    assert cmd[1:4] == ["-m", "lerobot_dfx.cli", "finetune"] and "--rerun.mode=save" in cmd
    assert not any(a.startswith("--base.path=") for a in cmd)
    assert shot.finetune_command(tmp_path, tmp_path / "run")[-1] == f"--base.path={tmp_path.resolve()}"
    from lerobot_dfx.cli import parse_config
    from lerobot_dfx.commands.finetune import FinetuneConfig

    cfg = parse_config(FinetuneConfig, cmd[4:], "lerobot-dfx finetune")  # every option it passes exists and is valid
    assert cfg.rerun.mode == "save" and cfg.total_env_steps == 800 and cfg.base.path == "outputs/bases/two_route"
