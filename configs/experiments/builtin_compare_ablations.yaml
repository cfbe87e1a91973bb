# lerobot-dfx sweep --experiment=configs/experiments/builtin_compare_ablations.yaml --jobs=2
# DF-ExpEnse's ablations on the built-in task, seeds 0-4 of builtin_compare.yaml (the same run folder, so each
# ablation pairs with dfexpense's runs of those seeds), the same budget and evaluation.
name: builtin_compare_ablations
output_dir: outputs/sweeps/builtin_compare
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense_nobcsr     # BC-SR off: 3 actor samples
  - dfexpense_isolated   # each agent normalizes over its own M candidates (no fleet)
  - dfexpense_mean       # v the mean over the heads, not the min
  - dfexpense_sample     # the executed candidate sampled from softmax(e / temperature), not the argmax
seeds: [0, 1, 2, 3, 4]
common:
  total_env_steps: 12000
  eval_every: 2000
  eval_episodes: 100
  eval_modes: [stochastic]
