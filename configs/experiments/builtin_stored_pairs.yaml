# lerobot-dfx sweep --experiment=configs/experiments/builtin_stored_pairs.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_stored_pairs --out=docs/results/builtin_stored_pairs --copy_runs=true
# Issue 13: the main job (DSRL-NA + DF-ExpEnse, configs/builtin/finetune.yaml, its current defaults, 24k env steps,
# evaluation every 4k over 100 episodes in both policy modes) with the noise critic's distillation pairs drawn
# fresh through the base at every distillation step (`fresh`, the paper's sampling, the default) against pairs
# stored per replay row (`stored`: 4 per row, made in the collection's own base call of the decision, so the
# distillation calls no base), on the same seeds.
name: builtin_stored_pairs
output_dir: outputs/sweeps/builtin_stored_pairs
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:
  fresh:
    algorithm: {distill_source: base}
  stored:
    algorithm: {distill_source: stored, pairs_per_row: 4}
seeds: [0, 1, 2]
common:
  total_env_steps: 24000
  eval_every: 4000
  eval_episodes: 100
