# lerobot-dfx sweep --experiment=configs/experiments/paper_robomimic.yaml --jobs=<GPUs or cores / 2>
# lerobot-dfx report --runs=outputs/sweeps/paper_robomimic --out=docs/results/paper_robomimic
# The paper's Figure 2 (RoboMimic row) and its ablations at the paper's sizes (configs/dsrl/*.yaml: width 2048,
# 20-30 gradient steps per decision round, 10 distillation steps, 100 eval episodes). GPU-sized: ~a GPU-day per
# run; NOT run here (2 CPU cores). Bases: the zoo's (docs/zoo.md) or your own, at outputs/bases/robomimic_<task>.
name: paper_robomimic
output_dir: outputs/sweeps/paper_robomimic
tasks:
  robomimic_lift: {config_path: configs/dsrl/lift.yaml, base.path: outputs/bases/robomimic_lift, device: cuda}
  robomimic_can: {config_path: configs/dsrl/can.yaml, base.path: outputs/bases/robomimic_can, device: cuda}
  robomimic_square: {config_path: configs/dsrl/square.yaml, base.path: outputs/bases/robomimic_square, device: cuda}
presets: [dfexpense, vanilla, maxq, e3b_state, plan2explore, dfexpense_nobcsr, maxq_bcsr, dfexpense_isolated,
          dfexpense_mean, dfexpense_sample]
seeds: [0, 1, 2]
