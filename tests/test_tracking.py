"""Experiment tracking (issue 15): a tiny finetune run, resumed once, logged to W&B (offline: wandb's local run
files, read back with wandb's own record reader) and to TensorBoard (event files read back with tensorboard's
EventAccumulator). Both hold the scalars of metrics.jsonl at step = env_steps; the resumed run logs into the same W&B
run; nothing of the W&B key is written anywhere."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.cli import main

# Never a real key: wandb never reads it offline; it is here to show that no file the run writes holds it.
FAKE_KEY = "dfx0fake0key0" + "0123456789" * 3
# One worker for the module: its fixture (two finetunes, W&B + TensorBoard) is most of its cost, and once is enough.
pytestmark = pytest.mark.xdist_group("tracking")


@pytest.fixture(scope="module")
def tracked_run(tiny_base_dir, tmp_path_factory) -> SimpleNamespace:
    """48 env steps (evals and checkpoints every 24) logged to W&B offline and TensorBoard, then resumed to 72."""
    root = tmp_path_factory.mktemp("tracking")
    out = root / "run"
    args = [f"--eval_every={24}", "--checkpoint_every=24", SHORT_EPISODES, "--wandb.enable=true",
            "--wandb.notes=tiny run", "--tensorboard.enable=true"]
    with pytest.MonkeyPatch.context() as env:
        # wandb's own folders (cache, settings, artifacts) under tmp too; WANDB_MODE picks offline (no --wandb.mode)
        for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
            env.setenv(var, str(root / var.lower()))
        env.setenv("WANDB_MODE", "offline")
        env.setenv("WANDB_ERROR_REPORTING", "false")  # tests reach no server, wandb's error reports included
        env.setenv("WANDB_API_KEY", FAKE_KEY)
        assert main(tiny_args(tiny_base_dir, out, steps=48) + args) == 0
        assert main(tiny_args(tiny_base_dir, out, steps=72) + args + ["--resume=true"]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [0, 24, 48, 72]
    return SimpleNamespace(root=root, dir=out, rows=rows)


def logged_series(rows: list[dict]) -> dict[str, list[tuple[int, float]]]:
    """Every numeric column of metrics.jsonl as (env_steps, value) points: what each tracker must hold."""
    series: dict[str, list] = {}
    for row in rows:
        for key, value in row.items():
            if isinstance(value, int | float):
                series.setdefault(key, []).append((row["env_steps"], float(value)))
    return series


def assert_same_series(got: dict, expected: dict, rtol: float = 0.0) -> None:
    assert sorted(got) == sorted(expected)
    for key, points in expected.items():
        assert [s for s, _ in got[key]] == [s for s, _ in points], key
        np.testing.assert_allclose([v for _, v in got[key]], [v for _, v in points], rtol=rtol, err_msg=key)


def wandb_records(path: Path):
    """The records of a .wandb run file, through wandb's own reader (the format `wandb sync` uploads)."""
    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(path))
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        yield record


def test_wandb_offline_run_holds_the_metrics_rows_and_the_resumed_run_continues_it(tracked_run):
    sessions = sorted((tracked_run.dir / "wandb").glob("offline-run-*"))
    assert len(sessions) == 2  # the run, then its resumption
    run_files = [next(s.glob("run-*.wandb")) for s in sessions]
    run_ids = {f.stem.removeprefix("run-") for f in run_files}
    assert len(run_ids) == 1, run_ids  # one W&B run: the resumed session logs into the same id
    history: dict[str, list] = {}
    for path in run_files:
        for record in wandb_records(path):
            kind = record.WhichOneof("record_type")
            if kind == "history":
                items = {item.key or "/".join(item.nested_key): json.loads(item.value_json)
                         for item in record.history.item}
                step = items.pop("_step")
                for key, value in items.items():
                    if not key.startswith("_"):  # wandb's own _timestamp, _runtime
                        history.setdefault(key, []).append((step, float(value)))
            elif kind == "run":
                run = record.run
                config = {item.key: json.loads(item.value_json) for item in run.config.update}
    assert_same_series(history, logged_series(tracked_run.rows))
    assert run.run_id in run_ids and run.project == "lerobot-dfx" and run.notes == "tiny run"
    assert set(run.tags) == {"algo:dsrl", "exploration:dfexpense", "task:two_route", "seed:0"}
    saved = json.loads((tracked_run.dir / "run_config.json").read_text())
    assert config["task"] == "two_route" and config["finetune_config"] == saved["finetune_config"]


def test_tensorboard_events_hold_the_metrics_rows(tracked_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tracked_run.dir / "tensorboard"))
    events.Reload()
    got = {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}
    assert_same_series(got, logged_series(tracked_run.rows), rtol=1e-6)  # TensorBoard stores float32


def test_no_file_the_run_writes_holds_the_wandb_key(tracked_run):
    files = [p for p in tracked_run.root.rglob("*") if p.is_file()]
    assert any(p.suffix == ".wandb" for p in files)
    assert not [p for p in files if FAKE_KEY.encode() in p.read_bytes()]


def test_push_leaves_the_trackers_files_out(tracked_run, tmp_path):
    """W&B's run metadata (host, user, command line) and the event files stay local: `lerobot-dfx push` and
    --push_to_hub upload the policy, its metrics and its card only."""
    from lerobot_dfx.hub.push import files_to_upload

    run = tmp_path / "run"
    shutil.copytree(tracked_run.dir, run)
    # an online W&B run also writes these JSON files next to what the offline run wrote
    files = next((run / "wandb").glob("offline-run-*")) / "files"
    for name in ("wandb-metadata.json", "wandb-summary.json"):
        (files / name).write_text("{}")
    uploaded = files_to_upload(run)
    assert "config.json" in uploaded and "metrics.jsonl" in uploaded
    assert not [p for p in uploaded if p.startswith(("wandb/", "tensorboard/"))]


def test_a_resumed_tensorboard_log_hides_the_rows_logged_after_the_checkpoint(tmp_path):
    """A crash after the checkpoint at 24 lost the row at 48; the resumed run makes it again: TensorBoard shows the
    new row only (SummaryWriter's purge_step), not both."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from lerobot_dfx.rl.tracking import TensorBoardConfig, Trackers, WandBConfig

    def session(rows, resume_step=None):
        trackers = Trackers(WandBConfig(), TensorBoardConfig(enable=True), tmp_path, {}, name="run", tags=[],
                            resume_step=resume_step)
        for row in rows:
            trackers.log(row)
        trackers.close()

    session([{"env_steps": 0, "loss": 1.0}, {"env_steps": 24, "loss": 2.0}, {"env_steps": 48, "loss": 3.0}])
    session([{"env_steps": 48, "loss": 30.0}, {"env_steps": 72, "loss": 40.0}], resume_step=24)
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("loss")] == [(0, 1.0), (24, 2.0), (48, 30.0), (72, 40.0)]


def test_the_wandb_finish_wait_is_bounded(tiny_base_dir, tmp_path, capsys):
    """`run.finish()` waits at most --wandb.finish_timeout_s (wandb's finish_timeout; its default, 0,
    waits forever on a server that cannot be reached); 0 is refused like any bad field."""
    import wandb

    from lerobot_dfx.errors import ConfigError
    from lerobot_dfx.rl.tracking import WandBConfig, finish_timeout

    assert finish_timeout(wandb, 7.5) == {"finish_timeout": 7.5, "finish_timeout_raises": True}
    assert wandb.Settings(**finish_timeout(wandb, 7.5)).finish_timeout == 7.5  # a setting this wandb knows
    assert WandBConfig().finish_timeout_s > 0
    with pytest.raises(ConfigError, match=r"^finish_timeout_s=0: must be a finite number > 0$"):
        WandBConfig(finish_timeout_s=0)
    assert main(tiny_args(tiny_base_dir, tmp_path / "run") + ["--wandb.finish_timeout_s=-1"]) == 2
    assert "--wandb.finish_timeout_s=-1.0: must be a finite number > 0" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_an_unreachable_wandb_server_is_a_quick_one_line_error(tiny_base_dir, tmp_path, monkeypatch, capsys):
    """wandb.init waits many minutes on a server that takes no connection: the run checks first, within seconds, and
    fails before anything is trained; offline runs and runs behind a proxy are not checked."""
    import socket
    import time

    from lerobot_dfx.errors import ConfigError
    from lerobot_dfx.rl.tracking import WandBConfig, check_wandb_server, wandb_online

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for var in ("WANDB_MODE", *("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy")):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("WANDB_BASE_URL", f"http://127.0.0.1:{port}")
    monkeypatch.setenv("WANDB_API_KEY", FAKE_KEY)
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    assert wandb_online(WandBConfig()) and not wandb_online(WandBConfig(mode="offline"))
    start = time.monotonic()
    with pytest.raises(ConfigError, match=rf"the W&B server http://127.0.0.1:{port} cannot be reached"):
        check_wandb_server(timeout_s=2)
    assert time.monotonic() - start < 5
    out = tmp_path / "run"
    assert main(tiny_args(tiny_base_dir, out) + ["--wandb.enable=true", "--wandb.mode=online"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--wandb.mode=offline" in err[0] and not out.exists()  # before anything is written
    monkeypatch.setenv("HTTPS_PROXY", "http://proxy.invalid:3128")
    check_wandb_server(timeout_s=2)  # behind a proxy: not this machine's connection to judge
