#!/usr/bin/env bash
# Set up lerobot-dfx on a fresh machine: system libraries, Python 3.12 and the locked virtual environment (.venv).
# Idempotent; safe to run again. Needs Python 3.12 (pyenv's 3.12.x is picked up through .python-version).
set -euo pipefail
cd "$(dirname "$0")/.."

# System libraries: FFmpeg for torchcodec (LeRobot's video decoding) and OSMesa for offscreen MuJoCo frames.
need=()
command -v ffmpeg >/dev/null 2>&1 || need+=(ffmpeg)
ldconfig -p 2>/dev/null | grep -q libOSMesa || need+=(libosmesa6)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing ${need[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  else
    echo "setup: optional system packages missing (${need[*]}); install them for video decoding and camera frames" >&2
  fi
fi

# Python 3.12: the interpreter .python-version names (pyenv), else any python3.12 on PATH.
PY=""
if command -v pyenv >/dev/null 2>&1 && pyenv prefix "$(cat .python-version)" >/dev/null 2>&1; then
  PY="$(pyenv prefix "$(cat .python-version)")/bin/python3.12"
elif command -v python3.12 >/dev/null 2>&1; then
  PY="$(command -v python3.12)"
fi
if [ -z "$PY" ]; then
  echo "setup: Python 3.12 is required (LeRobot 0.6.1 needs it); install it with pyenv or your package manager" >&2
  exit 1
fi

# uv installs exactly what uv.lock pins (robosuite without mink, see pyproject's override-dependencies).
# --compile-bytecode: uv writes no .pyc by default, and where PYTHONDONTWRITEBYTECODE is set (as on our machines)
# no process writes them either, so every process compiled LeRobot's, diffusers' and robosuite's modules at import
# (their import: 31 s -> 14 s with the .pyc, docs/benchmarks.md). Once per install (~70 s), ~2 s on a re-run.
"$PY" -m pip install -q --disable-pip-version-check "uv>=0.5" 2>/dev/null || "$PY" -m pip install -q "uv>=0.5"
UV_PYTHON_DOWNLOADS=never "$PY" -m uv sync --frozen --extra test --extra tracking --python "$PY" --compile-bytecode
echo "setup: done; the environment is .venv (activate with: source .venv/bin/activate)"
