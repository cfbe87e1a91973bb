"""A Rerun viewer that cannot be reached never holds a run (issue 28): nothing listening at the address (a closed
port) is a warning at the start and the run goes on without the stream; a viewer that takes the connection but
never answers (a socket that listens and never reads) gets `--rerun.timeout_s` at the connection and at close, then
a warning, and the process still exits (rerun-sdk's at-exit shutdown would wait on it forever). A viewer that is there (`rerun --save`,
Rerun's own server writing what it receives) still gets the whole stream."""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream, load_scalars

# The viewer binary itself: `.venv/bin/rerun` is a Python wrapper whose child would outlive a terminate().
RERUN_BINARY = Path(importlib.util.find_spec("rerun_cli").origin).parent / "rerun"
REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 1.0
# Thread start and join: 4.8 s were seen for a 1 s timeout with a Lift run and a second pytest beside it. What the
# tests check is that the wait is bounded (without the timeout it never ends), not how fast the machine is.
MARGIN_S = 6.0


def closed_port() -> int:
    """A port nothing listens on: bound, then released."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def silent_viewer():
    """A port that takes TCP connections (the kernel's backlog) and never answers: a viewer that hangs."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        yield s.getsockname()[1]


def url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def log_some(stream: RerunStream, n: int = 20) -> None:
    for step in range(n):
        stream.log_scalars({"env_steps": step, "loss": 0.5 * step})
        stream._scalar("fleet/agent_0/chosen", step, step % 3)  # a buffered column (as decisions are): close() sends it


def test_nothing_listening_is_a_warning_at_the_start_and_no_wait(caplog):
    address = url(closed_port())
    start = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="lerobot_dfx.viz.rerun_stream"):
        stream = RerunStream(RerunConfig(mode="connect", address=address, timeout_s=TIMEOUT_S), task="two_route")
        log_some(stream)
        stream.close()
    assert time.monotonic() - start < TIMEOUT_S + MARGIN_S
    assert not stream.enabled and stream.rec is None
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and address in warnings[0] and "without its Rerun stream" in warnings[0], warnings


# In a process of its own: its exit (rerun-sdk's at-exit shutdown) is part of what is checked.
SILENT_VIEWER_RUN = textwrap.dedent("""
    import logging, sys, time
    from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream
    logging.basicConfig(level=logging.WARNING)
    start = time.monotonic()
    stream = RerunStream(RerunConfig(mode="connect", address=sys.argv[1], timeout_s=float(sys.argv[2])))
    print(f"start took {time.monotonic() - start:.3f} s", flush=True)
    for step in range(20):
        stream.log_scalars({"env_steps": step, "loss": 0.5 * step})
        stream._scalar("fleet/agent_0/chosen", step, step % 3)
    start = time.monotonic()
    stream.close()
    print(f"close took {time.monotonic() - start:.3f} s", flush=True)
""")
# Where rerun-sdk waits on a viewer that took the TCP connection and never answers varies from run to run: in
# connect_grpc (then the stream is off from the start) or in the flush / disconnect of close().
NO_ANSWER = ("without its Rerun stream", "did not take the end of the stream")


def seconds(stdout: str, what: str) -> float:
    return float(stdout.split(f"{what} took ")[1].split()[0])


def test_a_viewer_that_never_answers_gets_timeout_s_and_the_process_exits():
    with silent_viewer() as port:
        start = time.monotonic()
        proc = subprocess.run([sys.executable, "-c", SILENT_VIEWER_RUN, url(port), str(TIMEOUT_S)], capture_output=True,
                              text=True, timeout=60, cwd=REPO)
        wall = time.monotonic() - start
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert seconds(proc.stdout, "start") < TIMEOUT_S + MARGIN_S and seconds(proc.stdout, "close") < TIMEOUT_S + MARGIN_S
    assert wall < 30, wall  # imports and start-up; an exit waiting on the viewer would run into the timeout
    warning = [line for line in proc.stderr.splitlines() if line.startswith("WARNING")]
    assert len(warning) == 1 and url(port) in warning[0] and any(w in warning[0] for w in NO_ANSWER), (
        proc.stderr[-3000:])


@pytest.fixture()
def rerun_server(tmp_path):
    """Rerun's own gRPC server on a free port, writing every stream it receives to an .rrd."""
    port, rrd = closed_port(), tmp_path / "received.rrd"
    server = subprocess.Popen([str(RERUN_BINARY), "--port", str(port), "--save", str(rrd)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
                break
            time.sleep(0.1)
        yield port, rrd, server
    finally:
        server.terminate()
        server.wait(timeout=30)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # read while the server still writes it
def test_a_viewer_that_is_there_gets_the_whole_stream_and_no_warning(rerun_server, caplog):
    port, rrd, server = rerun_server
    with caplog.at_level(logging.WARNING, logger="lerobot_dfx.viz.rerun_stream"):
        stream = RerunStream(RerunConfig(mode="connect", address=url(port), timeout_s=10.0), task="two_route")
        assert stream.enabled
        log_some(stream)
        start = time.monotonic()
        stream.close()
    assert time.monotonic() - start < 10.0
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    got, deadline = {}, time.monotonic() + 15  # the server writes what it received a moment later
    while time.monotonic() < deadline and len(got.get("fleet/agent_0/chosen", ((),))[0]) < 20:
        time.sleep(0.2)
        got = load_scalars(rrd) if rrd.is_file() else {}
    assert list(got["train/loss"][0]) == list(range(20)) and got["train/loss"][1][-1, 0] == 0.5 * 19
    assert list(got["fleet/agent_0/chosen"][1][:, 0]) == [step % 3 for step in range(20)]  # close() sent the tail
    assert server.poll() is None


def test_a_finetune_streaming_to_a_viewer_that_never_answers_ends_and_saves_its_policy(tiny_base_dir, tmp_path):
    """`lerobot-dfx finetune --rerun.mode=connect` at a viewer that takes the connection and never answers: the
    process exits 0, in bounded time, with its policy and card saved and one warning about the stream."""
    out = tmp_path / "run"
    with silent_viewer() as port:
        args = tiny_args(tiny_base_dir, out, steps=16) + ["--eval_every=16", SHORT_EPISODES, "--rerun.mode=connect",
                                                          f"--rerun.address={url(port)}", f"--rerun.timeout_s={TIMEOUT_S}"]
        start = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "lerobot_dfx", *args], capture_output=True, text=True,
                              timeout=400, cwd=tmp_path)
        wall = time.monotonic() - start
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_policy_saved(out)
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("WARNING lerobot_dfx.viz")]
    assert len(warnings) == 1 and url(port) in warnings[0] and any(w in warnings[0] for w in NO_ANSWER), (
        proc.stderr[-3000:])
    assert wall < 300, wall


def test_a_finetune_streaming_to_a_closed_port_warns_once_and_saves_its_policy(tiny_base_dir, tmp_path, caplog):
    """The same at an address nothing listens on, in this process: the stream is off from the start, so there is no
    connection for the process's exit to wait on (test_nothing_listening_is_a_warning_at_the_start_and_no_wait);
    what is checked is the run's own end."""
    from lerobot_dfx.cli import main

    out, port = tmp_path / "run", closed_port()
    args = tiny_args(tiny_base_dir, out, steps=16) + ["--eval_every=16", SHORT_EPISODES, "--rerun.mode=connect",
                                                      f"--rerun.address={url(port)}", f"--rerun.timeout_s={TIMEOUT_S}"]
    start = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="lerobot_dfx.viz.rerun_stream"):
        assert main(args) == 0
    assert time.monotonic() - start < 300
    assert_policy_saved(out)
    warnings = [r.getMessage() for r in caplog.records if r.name == "lerobot_dfx.viz.rerun_stream"
                and r.levelno == logging.WARNING]
    assert len(warnings) == 1 and url(port) in warnings[0] and NO_ANSWER[0] in warnings[0], warnings


def assert_policy_saved(out: Path) -> None:
    for name in ("config.json", "model.safetensors", "README.md", "summary.json"):
        assert (out / name).is_file(), name
