# lerobot-dfx sweep --experiment=configs/experiments/builtin_ablations.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin --out=docs/results/builtin     (dfexpense comes from builtin_main)
# BC-SR and fleet-normalization ablations of DF-ExpEnse on the built-in task, same budget as builtin_main; 2 seeds
# (the CPU time we had), seeds 0 and 1 of the main comparison's.
name: builtin_ablations
output_dir: outputs/sweeps/builtin/ablations
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense_nobcsr     # BC-SR off: 3 actor samples
  - dfexpense_isolated   # each agent normalizes over its own candidates only
seeds: [0, 1]
common:
  total_env_steps: 8000
  eval_every: 2000
  eval_episodes: 100
