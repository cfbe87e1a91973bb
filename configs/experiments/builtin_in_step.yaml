# lerobot-dfx sweep --experiment=configs/experiments/builtin_in_step.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_in_step --out=docs/results/builtin_in_step --copy_runs=true
# Issue 13: the main job (DSRL-NA + DF-ExpEnse, configs/builtin/finetune.yaml's defaults, 24k env steps, evaluation
# every 4k over 100 episodes in both policy modes) with the fleet kept in step (the default since: an agent whose
# episode ended mid-chunk waits for the others' chunks, the fleet decides together) and out of step (each agent
# decides when its chunk ends; fleet normalization scores every agent whenever any decides), on the same seeds,
# and in step with 22 a' remade per base call instead of 8 (the default since).
name: builtin_in_step
output_dir: outputs/sweeps/builtin_in_step
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:  # refresh_rows pinned: its default became 22 after this experiment
  in_step:
    fleet_in_step: true
    algorithm: {refresh_rows: 8}
  out_of_step:
    fleet_in_step: false
    algorithm: {refresh_rows: 8}
  in_step_r22:  # the a' remade at the out-of-step rate per decision row: 8 per call x 2.75 rows per call
    fleet_in_step: true
    algorithm: {refresh_rows: 22}
seeds: [0, 1, 2, 3, 4]
common:
  total_env_steps: 24000
  eval_every: 4000
  eval_episodes: 100
