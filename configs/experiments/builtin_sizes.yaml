# lerobot-dfx sweep --experiment=configs/experiments/builtin_sizes.yaml --jobs=2
# DF-ExpEnse's component sizes on the built-in task (the paper's Figure 4 on Can): ensemble size K, candidates M,
# fleet size N, each varied alone around the defaults (K=10, M=3, N=4: dfexpense's own runs of
# builtin_compare.yaml, in the same run folder), seeds 0-4, the budget and evaluation of builtin_compare.yaml.
# N counts the fleet's agents; the budget counts the fleet's env steps, so a fleet of 1 makes as many env steps
# as one of 8 (each of its agents 8x as many).
name: builtin_sizes
output_dir: outputs/sweeps/builtin_compare
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets: [dfexpense]
seeds: [0, 1, 2, 3, 4]
variants:
  K2: {algorithm.ensemble_size: 2}
  K5: {algorithm.ensemble_size: 5}
  M5: {exploration.m: 5}
  M7: {exploration.m: 7}
  N1: {n_envs: 1}
  N2: {n_envs: 2}
  N8: {n_envs: 8}
common:
  total_env_steps: 12000
  eval_every: 2000
  eval_episodes: 100
  eval_modes: [stochastic]
