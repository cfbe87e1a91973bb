# lerobot-dfx sweep --experiment=configs/experiments/paper_component_sizes.yaml
# The paper's component-size study on Can (its Figure 4): ensemble size K, candidates M, fleet size N, each varied
# alone around DF-ExpEnse's defaults (K=10, M=3, N=4). GPU-sized (configs/dsrl/can.yaml); NOT run here. For a
# CPU-sized version on the built-in task replace the task block with `two_route: {}` and drop config_path.
name: paper_component_sizes
output_dir: outputs/sweeps/paper_component_sizes
tasks:
  robomimic_can: {config_path: configs/dsrl/can.yaml, base.path: outputs/bases/robomimic_can, device: cuda}
presets: [dfexpense]
seeds: [0, 1, 2]
variants:
  K2: {algorithm.ensemble_size: 2}
  K5: {algorithm.ensemble_size: 5}
  K10: {algorithm.ensemble_size: 10}
  M3: {exploration.m: 3}
  M5: {exploration.m: 5}
  M7: {exploration.m: 7}
  N1: {n_envs: 1}
  N2: {n_envs: 2}
  N4: {n_envs: 4}
  N8: {n_envs: 8}
  N16: {n_envs: 16}
