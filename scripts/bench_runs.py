"""Whole `lerobot-dfx finetune` runs for the run-level benchmarks (bench_overlap.py, bench_lift_run.py): one run in
this process, and where its time went."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_dfx.cli import main as cli

NOT_LOOP = ("eval", "checkpoint", "save")  # the phases outside the collect/learn loop


def run_finetune(flags: list[str], out: Path) -> dict:
    """`lerobot-dfx finetune <flags> --output_dir=<out>` in this process; its summary.json's wall time, updates and
    time breakdown, plus `loop_s`: the wall time less the evaluations, checkpoints and saves."""
    if cli(["finetune", *flags, f"--output_dir={out}"]) != 0:
        raise SystemExit(f"the run with {flags} failed")
    summary = json.loads((out / "summary.json").read_text())
    time_s = summary["time"]
    loop = summary["wall_s"] - sum(time_s.get(f"time_{p}_s", 0.0) for p in NOT_LOOP)
    return {"wall_s": summary["wall_s"], "loop_s": loop, "updates": summary["updates"],
            "final": summary["final_eval_success_rate"], **time_s}
