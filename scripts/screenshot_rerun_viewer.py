"""A screenshot of the real Rerun viewer showing an exploration recording with our blueprint (the README picture).

The rerun-sdk wheel bundles Rerun's web viewer: `rerun --serve-web` serves it and the recording on localhost, and
headless Chromium renders it with WebGL in software (SwiftShader), so no display or GPU is needed. The page is
driven over the Chrome DevTools Protocol: the viewer's wasm takes far longer to start than a fixed
`--virtual-time-budget` covers, so we wait for its canvas to appear and for the picture to stop changing.

    .venv/bin/python scripts/screenshot_rerun_viewer.py                     # record a short built-in run first
    .venv/bin/python scripts/screenshot_rerun_viewer.py --rrd RUN_DIR/exploration.rrd --out docs/images/x.png

Needs Chromium (Debian/Ubuntu: `sudo apt-get install -y chromium`; or --chromium PATH / $CHROMIUM).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "images" / "rerun_viewer.png"
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = ("install it with `sudo apt-get install -y chromium` (Debian/Ubuntu), or pass --chromium PATH "
                "(or set $CHROMIUM) to a Chromium/Chrome binary")
# The views our blueprint must carry (lerobot_dfx.viz.rerun_stream.exploration_blueprint, fleet section).
EXPECTED_VIEWS = ("agent 0 candidate paths", "e", "chosen candidate (index, BC-SR)", "executed actions", "training",
                  "episodes", "episode log")
# The short built-in run: long enough that the critic trains and episodes end, short enough for a 2-core machine.
RUN_ARGS = ("--total_env_steps=800", "--eval_every=400", "--eval_episodes=4", "--learning_starts=64",
            "--rerun.mode=save", "--rerun.every=2")


class ScreenshotError(RuntimeError):
    """A failure with a message meant for the user (printed without a traceback)."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rrd", type=Path, help="the recording to show (default: record a short built-in run first)")
    p.add_argument("--base", type=Path, help="the base policy of the built-in run (default: lerobot-dfx's built-in "
                   "base, outputs/bases/two_route, which finetune pretrains on first use)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG to write")
    p.add_argument("--size", default="1600x900", help="browser window WIDTHxHEIGHT in CSS pixels")
    p.add_argument("--chromium", default=os.environ.get("CHROMIUM", ""), help="Chromium binary (default: on PATH)")
    p.add_argument("--timeout", type=float, default=240.0, help="seconds to wait for the viewer to render")
    p.add_argument("--settle", type=float, default=6.0,
                   help="seconds the picture must stay unchanged before it is taken (data still streaming in "
                        "changes it)")
    p.add_argument("--colors", type=int, default=256,
                   help="quantize the PNG to this many colours (the viewer's flat UI loses nothing visible at 256 and "
                        "the file shrinks ~3x); 0 keeps full colour")
    p.add_argument("--keep", action="store_true", help="keep the temporary run dir and browser profile")
    args = p.parse_args(argv)
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must be WIDTHxHEIGHT, e.g. 1600x900; got {args.size!r}")
    if not (320 <= w <= 4096 and 240 <= h <= 4096):
        p.error(f"--size must be between 320x240 and 4096x4096; got {args.size!r}")
    args.width, args.height = w, h
    if args.rrd is not None and not args.rrd.is_file():
        p.error(f"--rrd {args.rrd}: no such file")
    if args.rrd is None and args.base is not None and not (args.base / "config.json").is_file():
        p.error(f"--base {args.base}: not a base policy folder (no config.json); pass --rrd or --base")
    if args.timeout <= 0 or args.settle < 0:
        p.error("--timeout must be > 0 and --settle >= 0")
    if not (args.colors == 0 or 2 <= args.colors <= 256):
        p.error(f"--colors must be 0 (full colour) or 2..256; got {args.colors}")
    return args


def find_chromium(explicit: str = "") -> str:
    """The browser binary, or a ScreenshotError that says how to install one."""
    if explicit:
        found = shutil.which(explicit)
        if found is None:
            raise ScreenshotError(f"--chromium {explicit!r} is not an executable; {INSTALL_HINT}")
        return found
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    raise ScreenshotError(f"Chromium not found (looked for {', '.join(BROWSERS)} on PATH); {INSTALL_HINT}")


def rerun_cli() -> str:
    """The `rerun` CLI of this interpreter's rerun-sdk (the viewer must match the SDK that wrote the .rrd)."""
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if not found:
        raise ScreenshotError("the `rerun` CLI was not found; install rerun-sdk (it ships the CLI and web viewer)")
    return found


def finetune_command(base: Path | None, run_dir: Path) -> list[str]:
    """The short built-in run; no --base.path: finetune's default, the built-in base (relative to the repo root)."""
    cmd = [sys.executable, "-m", "lerobot_dfx.cli", "finetune", f"--output_dir={run_dir}", *RUN_ARGS]
    return cmd if base is None else [*cmd, f"--base.path={base.resolve()}"]


def record_builtin_run(base: Path | None, work: Path) -> Path:
    """A short `lerobot-dfx finetune` of the built-in task saved to <work>/run/exploration.rrd."""
    run_dir = work / "run"
    cmd = finetune_command(base, run_dir)
    print("recording:", " ".join(cmd[2:]), flush=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    rrd = run_dir / "exploration.rrd"
    if proc.returncode != 0 or not rrd.is_file():
        raise ScreenshotError(f"the built-in run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return rrd


def blueprint_view_names(rrd: Path) -> list[str]:
    """The display names of the views in the recording's blueprint (what the viewer lays out)."""
    from lerobot_dfx.viz.rerun_stream import rrd_reader

    reader = rrd_reader(rrd)
    names = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                names += [v[0] for v in batch.column("ViewBlueprint:display_name").to_pylist() if v]
    return names


def check_blueprint(rrd: Path) -> None:
    missing = [v for v in EXPECTED_VIEWS if v not in blueprint_view_names(rrd)]
    if missing:
        raise ScreenshotError(f"{rrd} does not carry the exploration blueprint (views missing: {missing}); record "
                              "it with `lerobot-dfx finetune --rerun.mode=save`")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(check, timeout: float, what: str, proc: subprocess.Popen | None = None, every: float = 0.5):
    """Poll check() until it returns something truthy; fail after `timeout` s or when `proc` exits."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise ScreenshotError(f"{what}: the process exited with status {proc.returncode}")
        try:
            value = check()
        except OSError:
            value = None
        if value:
            return value
        time.sleep(every)
    raise ScreenshotError(f"timed out after {timeout:.0f} s waiting for {what}")


def serve(rrd: Path, log) -> tuple[subprocess.Popen, str]:
    """`rerun --serve-web` of the recording; returns the process and the viewer URL that loads it."""
    web, grpc = free_port(), free_port()
    proc = subprocess.Popen([rerun_cli(), "--serve-web", f"--web-viewer-port={web}", f"--port={grpc}", str(rrd)],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{web}"
    wait_for(lambda: urllib.request.urlopen(url, timeout=2).status == 200, 30, "the Rerun web viewer server", proc)
    # persist=false: no stored UI state from an earlier session overrides the recording's blueprint.
    query = urllib.parse.urlencode({"url": f"rerun+http://127.0.0.1:{grpc}/proxy", "persist": "false",
                                    "renderer": "webgl"})
    return proc, f"{url}/?{query}"


def launch_chromium(binary: str, width: int, height: int, profile: Path, log) -> tuple[subprocess.Popen, str]:
    """Headless Chromium with WebGL in software and a DevTools port; returns the process and the page's socket."""
    args = [binary, "--headless", "--no-sandbox", "--no-first-run", "--no-default-browser-check",
            "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--remote-debugging-port=0",
            # SwiftShader: WebGL on the CPU (no GPU, no display); Chromium refuses it unless told it is wanted.
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
            f"--window-size={width},{height}", "--hide-scrollbars", "--force-device-scale-factor=1", "about:blank"]
    proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    port_file = profile / "DevToolsActivePort"
    port = wait_for(lambda: port_file.is_file() and port_file.read_text().split("\n")[0], 60,
                    "Chromium's DevTools port", proc)

    def page_socket():
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        return pages[0]["webSocketDebuggerUrl"] if pages else None

    return proc, wait_for(page_socket, 30, "Chromium's page", proc)


class DevTools:
    """The few Chrome DevTools Protocol calls we need, over aiohttp's websocket client (a dependency of
    lerobot's datasets stack already in the environment)."""

    def __init__(self, ws):
        self.ws, self.next_id = ws, 0

    async def call(self, method: str, **params):
        self.next_id += 1
        await self.ws.send_json({"id": self.next_id, "method": method, "params": params})
        while True:
            msg = json.loads((await self.ws.receive()).data)
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise ScreenshotError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})

    async def evaluate(self, expression: str):
        return (await self.call("Runtime.evaluate", expression=expression, returnByValue=True))["result"].get("value")

    async def screenshot(self) -> bytes:
        return base64.b64decode((await self.call("Page.captureScreenshot", format="png"))["data"])


# The viewer's index.html shows its canvas once the wasm app runs and writes errors (no WebGL, a panic) to
# #center_text instead.
PAGE_STATE = """(() => {
  const canvas = document.getElementById('the_canvas_id');
  const text = document.getElementById('center_text');
  return {canvas: !!canvas && canvas.classList.contains('visible'),
          text: text && text.classList.contains('visible') ? text.innerText : ''};
})()"""


async def wait_until_rendered(tools: DevTools, url: str, args: argparse.Namespace) -> bytes:
    """Open the viewer, wait for its canvas, then for `settle` s without a change of the picture; the PNG."""
    timeout, settle = args.timeout, args.settle
    await tools.call("Page.enable")
    # --window-size includes the (invisible) browser frame; this makes the page itself exactly --size.
    await tools.call("Emulation.setDeviceMetricsOverride", width=args.width, height=args.height,
                     deviceScaleFactor=1, mobile=False)
    await tools.call("Page.navigate", url=url)
    deadline = time.monotonic() + timeout
    last, since, text = None, None, ""
    while time.monotonic() < deadline:
        await asyncio.sleep(1.0)
        state = await tools.evaluate(PAGE_STATE) or {}
        text = state.get("text", "")
        if "crashed" in text or "WebGL" in text or "not supported" in text:
            raise ScreenshotError(f"the Rerun viewer failed in Chromium: {text.strip()[:2000]}")
        if not state.get("canvas"):
            continue
        shot = await tools.screenshot()
        if shot != last:
            last, since = shot, time.monotonic()
        elif time.monotonic() - since >= settle:
            return shot
    raise ScreenshotError(f"the viewer did not settle within {timeout:.0f} s (page text: {text.strip()[:300]!r})")


async def capture(ws_url: str, url: str, args: argparse.Namespace) -> bytes:
    import aiohttp

    async with aiohttp.ClientSession() as session, session.ws_connect(ws_url, max_msg_size=0) as ws:
        return await wait_until_rendered(DevTools(ws), url, args)


def shrink_png(png: bytes, colors: int) -> bytes:
    """The screenshot with an adaptive palette of `colors` (no dithering: flat UI colours stay flat)."""
    if not colors:
        return png
    import io

    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    out = io.BytesIO()
    image.quantize(colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(out, "PNG", optimize=True)
    return out.getvalue()


def stop(proc: subprocess.Popen | None) -> None:
    """End a process we started and its children: `.venv/bin/rerun` is a Python launcher of the rerun_cli binary
    and Chromium forks renderers, so the whole process group (its own session, see Popen) is signalled."""
    if proc is None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue


def main(argv=None) -> int:
    args = parse_args(argv)
    work = None
    try:
        chromium = find_chromium(args.chromium)  # before the run: fail at once when there is no browser
        work = Path(tempfile.mkdtemp(prefix="rerun_shot_"))
        rrd = args.rrd or record_builtin_run(args.base, work)
        check_blueprint(rrd)
        server = browser = None
        with open(work / "server.log", "w") as slog, open(work / "chromium.log", "w") as blog:
            try:
                server, url = serve(rrd, slog)
                browser, ws_url = launch_chromium(chromium, args.width, args.height, work / "profile", blog)
                print("rendering", url, flush=True)
                png = asyncio.run(capture(ws_url, url, args))
            finally:
                stop(browser)
                stop(server)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        png = shrink_png(png, args.colors)
        args.out.write_bytes(png)
        print(f"wrote {args.out} ({len(png) / 1024:.0f} KiB) from {rrd}")
    except ScreenshotError as e:
        print(f"error: {e}" + (f" (logs in {work})" if work else ""), file=sys.stderr)
        return 1
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print("kept", work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
