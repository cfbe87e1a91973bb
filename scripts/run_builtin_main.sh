#!/usr/bin/env bash
# The main comparison on the built-in task: dfexpense vs vanilla DSRL, 3 seeds each, default CPU config
# (24k env steps, eval over 100 episodes every 4k). Two runs at a time, one torch thread each (2 cores).
#   bash scripts/run_builtin_main.sh    (after the README's main job, so that outputs/bases/two_route exists)
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/results/builtin_main
mkdir -p "$out/logs"
run() {  # preset seed
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/lerobot-dfx finetune --preset="$1" --seed="$2" \
    --output_dir="outputs/finetune/two_route_$1_s$2" --overwrite=true > "$out/logs/$1_s$2.log" 2>&1
  mkdir -p "$out/runs/$1_s$2"
  cp "outputs/finetune/two_route_$1_s$2"/{metrics.csv,metrics.jsonl,run_config.json,summary.json} "$out/runs/$1_s$2/"
}
for seed in 0 1 2; do
  run dfexpense "$seed" &
  run vanilla "$seed" &
  wait
done
.venv/bin/python scripts/summarize_runs.py "$out"/runs/* --out "$out/summary"
