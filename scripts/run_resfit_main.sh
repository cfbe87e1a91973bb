#!/usr/bin/env bash
# ResFiT on the built-in task: dfexpense vs vanilla vs maxq, 3 seeds each, the default CPU ResFiT config
# (configs/resfit/builtin.yaml: 24k env steps, eval over 100 episodes every 4k, 50/50 demo mixing).
# Two runs at a time, one torch thread each (2 cores).
#   bash scripts/run_resfit_main.sh    (after the README's main job, so that the built-in base and demos exist)
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/results/builtin_resfit
mkdir -p "$out/logs"
run() {  # preset seed
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/lerobot-dfx finetune --config_path=configs/resfit/builtin.yaml \
    --preset="$1" --seed="$2" --output_dir="outputs/finetune/two_route_resfit_$1_s$2" --overwrite=true \
    > "$out/logs/$1_s$2.log" 2>&1
  mkdir -p "$out/runs/$1_s$2"
  cp "outputs/finetune/two_route_resfit_$1_s$2"/{metrics.csv,metrics.jsonl,run_config.json,summary.json} "$out/runs/$1_s$2/"
}
jobs=()
for seed in 0 1 2; do for preset in dfexpense vanilla maxq; do jobs+=("$preset $seed"); done; done
for ((i = 0; i < ${#jobs[@]}; i += 2)); do
  run ${jobs[i]} &
  if ((i + 1 < ${#jobs[@]})); then run ${jobs[i + 1]} & fi
  wait
done
.venv/bin/python scripts/summarize_runs.py "$out"/runs/* --out "$out/summary"
